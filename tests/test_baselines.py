"""The baselines of the comparison table (egoga.baselines): shape, sign, accuracy on exact ground truth,
fallback on bad frames, and a few real KITTI frames.

Tolerances are set from measurements on the 20-frame synthetic sequence (seed 0; 1 m/frame, yaw up to
1.1 deg/frame), with margin, and the reason for each is stated next to it.
"""

from __future__ import annotations

import numpy as np
import pytest

from egoga import config as config_mod
from egoga import trajectory
from egoga.baselines import BASELINES, BaselineResult
from egoga.baselines._common import BevGrid, motion_from_pixel_warp, pixel_warp_from_motion
from egoga.datasets import SyntheticDataset, open_dataset
from egoga.datasets.base import CameraSpec, Dataset, Frame
from egoga.datasets.synthetic import road_texture
from egoga.errors import FrameError

NAMES = ("orb_vo", "ecc_bev", "phase_bev")


@pytest.fixture(scope="module")
def cfg():
    return config_mod.load_config(None)


@pytest.fixture(scope="module")
def synthetic():
    return _cached(SyntheticDataset(frames=20))


@pytest.fixture(scope="module")
def synthetic_results(synthetic, cfg):
    return {name: BASELINES[name](synthetic, cfg).run() for name in NAMES}


class _Cached(Dataset):
    """A dataset's frames decoded once (the tests run several estimators over the same frames)."""

    def __init__(self, ds: Dataset, frames: list[Frame]):
        self.name, self.sequence, self.camera = ds.name, ds.sequence, ds.camera
        self.timestamps = ds.timestamps
        self.gt_vehicle_poses = getattr(ds, "gt_vehicle_poses", None)
        self.gt_T_world_cam = getattr(ds, "gt_T_world_cam", None)
        self.frames = frames

    def __getitem__(self, index: int) -> Frame:
        return self.frames[index]


def _cached(ds: Dataset) -> _Cached:
    return _Cached(ds, [ds[i] for i in range(len(ds))])


def _with_motions(motions) -> _Cached:
    """The synthetic road driven along given motions (exact ground truth)."""
    m = np.asarray(motions, dtype=float)
    ds = SyntheticDataset(frames=len(m) + 1)
    ds.motions = m
    ds.gt_vehicle_poses = trajectory.compose_motions(m)
    return _cached(ds)


class FloorDataset(Dataset):
    """A camera 1 m above a textured floor looking straight down (``bev_mode = image``): the image is the
    BEV, one pixel = 1 m / fx, image up = forward, the principal point = the vehicle origin."""

    name = "floor"
    sequence = "floor"

    def __init__(self, motions, size=(320, 240), fx=80.0):
        w, h = size
        self.camera = CameraSpec(width=w, height_px=h, fx=fx, fy=fx, cx=w / 2 - 0.5, cy=h / 2 - 0.5, height=1.0,
                                 pitch=0.0, bev_mode="image")
        self.motions = np.asarray(motions, dtype=float)
        self.gt_vehicle_poses = trajectory.compose_motions(self.motions)
        self.timestamps = np.arange(len(self.motions) + 1) * 0.1
        res = 1.0 / fx
        v, u = np.mgrid[0:h, 0:w].astype(float)
        self._xy = ((self.camera.cy - v) * res, (self.camera.cx - u) * res)

    def __getitem__(self, index: int) -> Frame:
        x0, y0, th = self.gt_vehicle_poses[index]
        x, y = self._xy
        X = x0 + np.cos(th) * x - np.sin(th) * y
        Y = y0 + np.sin(th) * x + np.cos(th) * y
        img = road_texture(4.0 * X, 4.0 * Y, seed=3)  # floor texture 4x finer than the road's
        return Frame(np.clip(np.rint(img), 0, 255).astype(np.uint8), float(self.timestamps[index]), f"<floor {index}>")


def _check_result(res: BaselineResult, n: int, name: str) -> None:
    assert isinstance(res, BaselineResult)
    assert res.name == name and res.description
    assert res.motions.shape == (n - 1, 3) and res.motions.dtype == np.float64
    assert res.poses.shape == (n, 3)
    assert np.all(np.isfinite(res.poses)) and np.all(np.isfinite(res.motions))
    np.testing.assert_array_equal(res.poses[0], 0.0)
    np.testing.assert_allclose(res.poses, trajectory.compose_motions(res.motions))
    assert len(res.flags) == n - 1 and all(isinstance(f, list) for f in res.flags)
    assert res.seconds > 0 and res.pairs_per_s == pytest.approx((n - 1) / res.seconds)


def test_registry():
    assert tuple(BASELINES) == NAMES
    assert all(cls.name == name for name, cls in BASELINES.items())


def test_pixel_warp_round_trip_and_rotation_centre():
    g = BevGrid(res=0.1, x_max=25.0, y_max=4.0, rows=200, cols=80)
    m = np.array([1.2, -0.3, 0.02])
    W = pixel_warp_from_motion(m, g)
    np.testing.assert_allclose(motion_from_pixel_warp(W, g), m, atol=1e-12)
    # The rotation is about the vehicle origin, cell (r, c) = (x_max / res - 1/2, y_max / res - 1/2) =
    # (249.5, 39.5), off the grid: a pure rotation maps that point to itself.
    W_rot = pixel_warp_from_motion((0.0, 0.0, 0.3), g)
    origin = np.array([39.5, 249.5])  # (u, v)
    np.testing.assert_allclose(W_rot[:, :2] @ origin + W_rot[:, 2], origin, atol=1e-9)
    # A forward motion moves a road point towards the car: a larger row index in frame k+1's BEV.
    W_fwd = pixel_warp_from_motion((1.0, 0.0, 0.0), g)
    np.testing.assert_allclose(W_fwd[:, 2], [0.0, 10.0], atol=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_one_pose_per_frame_synthetic(name, synthetic, synthetic_results):
    _check_result(synthetic_results[name], len(synthetic), name)


@pytest.mark.parametrize("name", NAMES)
def test_accuracy_synthetic(name, synthetic, synthetic_results):
    res = synthetic_results[name]
    gt = trajectory.relative_motions(synthetic.gt_vehicle_poses)
    ok = np.array(["fallback" not in f for f in res.flags])
    err = res.motions - gt
    yaw_deg = np.degrees(np.abs(err[:, 2]))
    if name == "ecc_bev":
        # Measured: |dx| <= 7 mm, |dy| <= 9 mm, |dtheta| <= 0.05 deg. ECC is continuous (sub-cell) and
        # the BEV is exact up to sensor noise: 2 cm (a fifth of a 0.1 m cell) and 0.15 deg.
        assert ok.all()
        assert np.abs(err[:, :2]).max() < 0.02 and yaw_deg.max() < 0.15
    elif name == "phase_bev":
        # Measured: |dx| <= 11 mm, |dy| <= 36 mm, |dtheta| <= 0.16 deg (mean 0.05). The shift has a sub-cell
        # centroid (not exact on a window that is not periodic): 3 cm forward. The rotation comes from
        # 1-deg polar bins refined by a parabola: 0.3 deg; a yaw error taken about the grid centre, 15 m
        # ahead of the vehicle origin, moves dy by 15 m x angle: 8 cm.
        assert ok.all()
        assert np.abs(err[:, 0]).max() < 0.03 and np.abs(err[:, 1]).max() < 0.08
        assert yaw_deg.max() < 0.3 and yaw_deg.mean() < 0.1
    else:
        # Measured: scale 0.97-1.09 (median 1.03), yaw mean 0.17 deg, max 0.47 deg. Monocular five-point
        # on a half-size 620x188 image of smooth texture with scale from triangulated road points: each
        # pair's scale within 15 %, their median within 5 %, yaw within 1 deg per pair.
        assert ok.all()
        scale = res.motions[:, 0] / gt[:, 0]
        assert np.all(np.abs(scale - 1.0) < 0.15) and abs(np.median(scale) - 1.0) < 0.05
        assert yaw_deg.max() < 1.0 and yaw_deg.mean() < 0.35


@pytest.fixture(scope="module")
def straight_and_left():
    turn = np.radians(2.0)  # a chord of a 2 deg arc per frame
    return (_with_motions(np.tile([1.0, 0.0, 0.0], (4, 1))),
            _with_motions(np.tile([np.cos(turn / 2), np.sin(turn / 2), turn], (4, 1))))


@pytest.mark.parametrize("name", NAMES)
def test_sign_forward_and_left_turn(name, cfg, straight_and_left):
    """Pure forward motion gives dx > 0 and no turn; a left turn (2 deg per frame) gives dtheta > 0."""
    straight, left = (BASELINES[name](ds, cfg).run() for ds in straight_and_left)
    for res in (straight, left):
        assert not any("fallback" in f for f in res.flags)
        assert np.all(res.motions[:, 0] > 0.8) and np.all(res.motions[:, 0] < 1.2)
    assert np.all(np.abs(np.degrees(straight.motions[:, 2])) < 1.0)
    assert np.all(left.motions[:, 2] > np.radians(1.0))  # and not its mirror image
    assert left.poses[-1, 1] > 0.05  # the car ends up to the left


@pytest.fixture(scope="module")
def with_black_frame():
    return _cached(SyntheticDataset(frames=6, black_frames=(3,)))


@pytest.mark.parametrize("name", NAMES)
def test_black_frame_falls_back(name, cfg, with_black_frame):
    res = BASELINES[name](with_black_frame, cfg).run()
    _check_result(res, 6, name)
    # Pairs (2, 3) and (3, 4) involve the black frame: flagged, and they keep the previous motion.
    for k in (2, 3):
        assert "fallback" in res.flags[k]
        np.testing.assert_allclose(res.motions[k], res.motions[1])
    assert not any("fallback" in res.flags[k] for k in (0, 1, 4))
    assert 0.8 < res.motions[4, 0] < 1.3  # it recovers after the black frame


@pytest.mark.parametrize("name", NAMES)
def test_a_card_named_for_egoga_leaves_the_baselines_on_the_cpu(name, synthetic, synthetic_results):
    """`egoga experiment kitti --device cuda:N` runs the baselines beside egoga: they took the named card with the
    CPU backend they force, which the core refuses (a cuda_device with device cpu), and the table stopped."""
    named = config_mod.load_config(None, {"device": "cuda:1"})
    r = BASELINES[name](synthetic, named).run()
    np.testing.assert_array_equal(r.poses, synthetic_results[name].poses)


@pytest.mark.parametrize("name", NAMES)
def test_frame_of_another_size_names_the_file(name, cfg):
    ds = _cached(SyntheticDataset(frames=3))
    bad = ds.frames[1]
    ds.frames[1] = Frame(bad.image[:-2], bad.timestamp, "frames/000001.png")
    with pytest.raises(FrameError, match="000001.png"):
        BASELINES[name](ds, cfg).run()


@pytest.mark.parametrize("name", NAMES)
def test_image_mode_floor(name, cfg):
    """A camera looking down at a floor: the image is the BEV (1.25 cm pixels); 10 cm/frame forward,
    2 cm/frame left, 1.5 deg/frame left turn."""
    motions = np.tile([0.10, 0.02, np.radians(1.5)], (4, 1))
    ds = FloorDataset(motions)
    res = BASELINES[name](ds, cfg).run()
    _check_result(res, len(ds), name)
    assert not any("fallback" in f for f in res.flags)
    err = res.motions - motions
    # Measured: ECC and phase correlation below 1 mm and 0.02 deg, ORB below 6 mm and 0.1 deg (integer-ish
    # keypoints on 1.25 cm pixels): 1 cm and 0.3 deg.
    assert np.abs(err[:, :2]).max() < 0.01
    assert np.degrees(np.abs(err[:, 2])).max() < 0.3


@pytest.mark.parametrize("name", NAMES)
def test_kitti_few_frames(name, kitti_root, cfg):
    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=8)
    res = BASELINES[name](ds, cfg).run()
    _check_result(res, len(ds), name)
    # 06 starts straight at ~1.2 m/frame: every method must see a forward motion of about that size.
    T_vc = config_mod.T_vehicle_camera(config_mod.resolve_camera(cfg, ds.camera))
    gt = trajectory.kitti_to_vehicle_motions(ds.gt_T_world_cam, T_vc)
    assert np.all(np.abs(res.motions[:, 0] - gt[:, 0]) < 0.5 * gt[:, 0])


def test_disturbed_frames_as_the_pipeline(synthetic):
    """With the config's ``disturb`` section on, a baseline sees the pipeline's frames (here every 4th dropped)."""
    from egoga import disturb

    cfg = config_mod.load_config(None, {"disturb": {"noise_sigma": 2.0, "drop_every": 4}})
    est = BASELINES["ecc_bev"](synthetic, cfg)
    n = len(disturb.DisturbedDataset(synthetic, cfg["disturb"]))
    assert isinstance(est.dataset, disturb.DisturbedDataset) and n < len(synthetic)
    _check_result(est.run(), n, "ecc_bev")
