"""The image rotation front end (egoga.rotation): known rotations of a rendered 3-D scene, signs,
pure rotations, refusals, and the shared KITTI frames."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from egoga.rotation import GENES, ImageRotation, RotationEstimate, vehicle_rotation_angles

W, H, F = 640, 240, 400.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
#: A level forward camera: camera x right, y down, z forward in vehicle x forward, y left, z up.
R_VC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAM_HEIGHT = 1.6


def _rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _vehicle_R(yaw, pitch, roll):
    return _rot("z", yaw) @ _rot("y", pitch) @ _rot("x", roll)


def _noise(rng_table, a, b, cell):
    """Two-octave value noise of plane coordinates (a, b) [m], bilinear on a random table."""
    out = np.zeros_like(a)
    for octave, weight in ((1.0, 0.65), (0.37, 0.35)):
        u, v = a / (cell * octave), b / (cell * octave)
        u0, v0 = np.floor(u), np.floor(v)
        fu, fv = u - u0, v - v0
        n = rng_table.shape[0]
        i0, j0 = u0.astype(np.int64) % n, v0.astype(np.int64) % n
        i1, j1 = (i0 + 1) % n, (j0 + 1) % n
        t = rng_table
        top = t[i0, j0] + fu * (t[i1, j0] - t[i0, j0])
        bot = t[i0, j1] + fu * (t[i1, j1] - t[i0, j1])
        out += weight * (top + fv * (bot - top))
    return out


def _render(T_c1_c, table, ss=2):
    """8-bit view of a street (road, two house fronts, a far wall) from camera pose T_c1_c (frame-1
    camera coordinates: x right, y down, z forward; the road is y = CAM_HEIGHT); ss x ss samples
    per pixel, averaged (no aliasing of the far texture)."""
    uu, vv = np.meshgrid((np.arange(W * ss) + 0.5) / ss, (np.arange(H * ss) + 0.5) / ss)
    d = np.stack([(uu - K[0, 2]) / F, (vv - K[1, 2]) / F, np.ones_like(uu)], -1) @ T_c1_c[:3, :3].T
    o = T_c1_c[:3, 3]
    best = np.full(uu.shape, np.inf)
    img = np.zeros(uu.shape)
    # (axis, offset, in-plane axes, texture cell [m]): road, right and left facades, far wall
    for axis, off, (ia, ib), cell in ((1, CAM_HEIGHT, (0, 2), 0.08), (0, 7.0, (1, 2), 0.15), (0, -8.0, (1, 2), 0.15),
                                      (2, 60.0, (0, 1), 0.6)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (off - o[axis]) / d[..., axis]
        hit = (t > 0.1) & (t < best)
        p = o + t[..., None] * d
        val = _noise(table, p[..., ia] + 31.0 * axis, p[..., ib], cell)
        best = np.where(hit, t, best)
        img = np.where(hit, val, img)
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _table(seed):
    return np.random.default_rng(seed).uniform(20, 235, (256, 256))


@functools.lru_cache(maxsize=4)
def _first(seed=0):
    return _render(np.eye(4), _table(seed))


def _pair(yaw, pitch, roll, forward, seed=0):
    """Two frames of the street, the second after a vehicle motion (translation along x, then the rotation)."""
    table = _table(seed)
    T_v = np.eye(4)
    T_v[:3, :3] = _vehicle_R(yaw, pitch, roll)
    T_v[:3, 3] = [forward, 0.0, 0.0]
    T_vc = np.eye(4)
    T_vc[:3, :3] = R_VC
    T_vc[:3, 3] = [0.0, 0.0, CAM_HEIGHT]
    T_c1_c2 = np.linalg.inv(T_vc) @ T_v @ T_vc
    return _first(seed), _render(T_c1_c2, table)


def _front_end(**kw):
    return ImageRotation(K, R_VC, **kw)


def test_vehicle_rotation_angles_invert_the_composition():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.3, 0.3, 3)
        np.testing.assert_allclose(vehicle_rotation_angles(_vehicle_R(*a)), a, atol=1e-12)


@pytest.mark.parametrize("yaw,pitch,roll", [(0.035, 0.004, -0.003), (-0.02, -0.003, 0.005)])
def test_rotation_of_a_street_is_recovered_with_its_signs(yaw, pitch, roll):
    """Forward 1 m with a turn, nose-down pitch and a roll: each angle with its sign (left turn
    positive, pitch down positive, roll left side up) to 0.05 deg. Measured on this scene: 0.007-0.033
    deg (about 470 tracks); a sign or axis mix-up would be off by 0.3-4 deg."""
    a, b = _pair(yaw, pitch, roll, forward=1.0)
    est = _front_end().estimate(a, b)
    assert isinstance(est, RotationEstimate) and est.model == "essential"
    err = np.degrees(np.abs(np.array([est.dtheta, est.dpitch, est.droll]) - [yaw, pitch, roll]))
    assert err.max() < 0.05, err
    assert est.inliers > 200
    # the first-order sigmas: finite, below the pipeline's gate (0.01 deg), yaw the worst-pinned
    sd = np.degrees(est.sigma)
    assert np.all(np.isfinite(sd)) and sd[0] < 0.01 and est.precise(math.radians(0.01))
    assert est.as_prior() == (est.dtheta, est.dpitch, est.droll)
    only_yaw = est.as_prior(("dtheta",))
    assert only_yaw[0] == est.dtheta and math.isnan(only_yaw[1]) and math.isnan(only_yaw[2])


def test_a_turn_beyond_the_pyramid_is_tracked_on_the_second_try():
    """A turn of 0.12 rad in one pair moves the far field by about 50 px and the facades by more: the
    default pyramid (3 levels, 11 px window) loses most tracks (no estimate), and the second try over
    two more levels finds the turn. Measured: 0.004 deg off with 245 inliers (sigma 0.005 deg). A pair
    the first try holds keeps the first try's estimate, and so does one that is only imprecise (its
    tracks held: a deeper pyramid would not mend it)."""
    fe = _front_end()
    a, b = _pair(0.12, 0.0, 0.0, forward=1.0)
    first, kept, _ = fe._estimate_at(a, b, fe.levels)
    assert (first is None or not first.precise(fe.max_sigma)) and kept < fe.RETRY_BELOW, kept
    est = fe.estimate(a, b)
    assert est is not None and est.precise(fe.max_sigma)
    assert abs(math.degrees(est.dtheta - 0.12)) < 0.05
    # a pair the first try estimates precisely: that estimate, untouched by the second try
    a, b = _pair(0.035, 0.004, -0.003, forward=1.0)
    first, kept, _ = fe._estimate_at(a, b, fe.levels)
    assert first.precise(fe.max_sigma) and fe.estimate(a, b) == first
    # a gate no estimate passes: imprecise, but with its tracks kept there is no second try
    strict = _front_end(max_sigma=1e-9)
    assert kept >= strict.RETRY_BELOW and strict.estimate(a, b) == first
    # with the deepest pyramid configured there is no deeper one to try
    deep = _front_end(levels=6)
    a, b = _pair(0.12, 0.0, 0.0, forward=1.0)
    assert deep.estimate(a, b) == deep._estimate_at(a, b, 6)[0]


def test_a_standing_camera_that_turns_is_a_pure_rotation():
    a, b = _pair(0.02, 0.0, 0.0, forward=0.0)
    est = _front_end().estimate(a, b)
    assert est is not None and est.model == "rotation"
    # measured 0.003 / 0.018 / 0.005 deg: the homography of about 850 tracks
    assert abs(math.degrees(est.dtheta) - math.degrees(0.02)) < 0.03
    assert abs(est.dpitch) < math.radians(0.03) and abs(est.droll) < math.radians(0.03)
    # identical frames: the identity, as a pure rotation
    same = _front_end().estimate(a, a.copy())
    assert same.model == "rotation" and max(abs(v) for v in same.as_prior()) < 1e-9


def test_no_estimate_without_texture_or_from_unrelated_frames():
    fe = _front_end()
    black = np.zeros((H, W), np.uint8)
    assert fe.estimate(black, black) is None
    a, b = _first(1), _first(2)  # two streets altogether
    est = fe.estimate(a, b)
    assert est is None or not est.precise(math.radians(0.01))
    tiny = np.random.default_rng(3).integers(0, 255, (6, 9), dtype=np.uint8)  # smaller than the LK window
    assert fe.estimate(tiny, tiny) is None


def test_road_distance_on_the_synthetic_road():
    """The rendered road is exactly the plane at the camera's height: each pair's road distance (the tracks
    that start 5-25 m ahead, triangulated and fitted to a plane) is its translation's length within 6 %
    (measured: 1.027-1.111 m for 1.072-1.081 m), and the estimate carries it into the core's prior as the
    fifth entry; a pure rotation (a standing camera) has none, and without a camera height none is
    computed."""
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=8)
    cam = config_mod.resolve_camera(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    T_vc = config_mod.T_vehicle_camera(cam)
    fe = ImageRotation.for_camera(cam, T_vc, road_distance=True)
    for k in range(7):
        e = fe.estimate(ds[k].image, ds[k + 1].image)
        truth = float(np.hypot(*ds.motions[k][:2]))
        assert e is not None and e.model == "essential"
        assert abs(e.distance / truth - 1.0) < 0.06, (k, e.distance, truth)
        prior = e.as_prior(GENES, standstill=True, distance=True)
        assert len(prior) == 5 and prior[3] is False and prior[4] == e.distance
    # the same pairs played backwards (a car reversing): the distance is negative, as the motion
    for k in range(7):
        e = fe.estimate(ds[k + 1].image, ds[k].image)
        truth = float(np.hypot(*ds.motions[k][:2]))
        assert e is not None and abs(-e.distance / truth - 1.0) < 0.06, (k, e.distance, truth)
    still = fe.estimate(ds[3].image, ds[3].image)
    assert still.model == "rotation" and math.isnan(still.distance)
    assert still.as_prior(GENES, standstill=True, distance=True)[3:4] == (True,)
    assert math.isnan(ImageRotation.for_camera(cam, T_vc).estimate(ds[0].image, ds[1].image).distance)
    # a camera that looks up: the road ahead is behind it, so no mask and no distance, never a bad one
    up = ImageRotation(fe.K, vehicle_rotation_matrix_pitch(-1.2) @ fe.R_vc, road_height=1.5)
    assert up.road_mask(ds[0].image.shape).sum() == 0
    q = np.random.default_rng(0).uniform(0, 100, (50, 2))
    assert math.isnan(up.road_distance(q, q + 1.0, np.eye(3), np.array([0.0, 0.0, -1.0]), ds[0].image.shape))


def test_road_homography_maps_the_road_through_the_motion():
    """The plane's homography that prewarped_road_distance warps with, for a motion with every gene
    (x_k+1 = R x_k + s t): the image of a road point in frame k+1 is H applied to its image in frame k,
    to rounding."""
    fe = _front_end(road_height=CAM_HEIGHT)
    T_v = np.eye(4)
    T_v[:3, :3] = _vehicle_R(0.05, 0.01, -0.02)
    T_v[:3, 3] = [2.5, 0.3, 0.0]
    T_vc = np.eye(4)
    T_vc[:3, :3] = R_VC
    T_vc[:3, 3] = [0.0, 0.0, CAM_HEIGHT]
    T12 = np.linalg.inv(T_vc) @ T_v @ T_vc  # camera k+1 in camera k
    R = T12[:3, :3].T
    st = -R @ T12[:3, 3]
    s = float(np.linalg.norm(st))
    H = fe._road_homography(R, st / s, s)
    X = np.array([[x, CAM_HEIGHT, z] for x in (-3.0, 0.0, 2.0) for z in (5.0, 10.0, 20.0)])  # on the road

    def image(P):
        p = P @ K.T
        return p[:, :2] / p[:, 2:]

    p0 = image(X)
    ph = np.hstack([p0, np.ones((len(p0), 1))]) @ H.T
    assert np.abs(ph[:, :2] / ph[:, 2:] - image(X @ R.T + st)).max() < 1e-9


@pytest.mark.parametrize("forward", [2.0, 3.0])
@pytest.mark.parametrize("yaw", [0.0, 0.03])
def test_a_long_step_keeps_its_road_distance_through_the_prewarp(forward, yaw):
    """2-3 m a pair on the rendered street (a car at 2.5 Hz): the road 5-25 m ahead moves and stretches
    too far for the plain tracks, which leave no road distance (the premise, asserted); tracked again on
    the second frame warped by the road's homography, the distance is the translation within 5 %, and
    negative when the pair is played backwards. Measured: 2.01-2.02 m for 2 m and 2.90-2.95 m for 3 m
    (backwards -1.99 and -2.97); the plain tracks' distance on this road reads up to 4 % off at 1 m a
    pair (test_road_distance_on_the_synthetic_road), and the road's far rows blur more at 3 m. At 1 m a
    pair the plain tracks hold it and the estimate keeps theirs."""
    fe = _front_end(road_height=CAM_HEIGHT)
    a, b = _pair(yaw, 0.0, 0.0, forward)
    q0, q1, _ = fe._tracks(a, b, fe.levels)
    R, _, model, _, t = fe.camera_rotation(q0, q1)
    assert model == "essential" and math.isnan(fe.road_distance(q0, q1, R, t, a.shape))
    e = fe.estimate(a, b)
    assert e is not None and abs(e.distance / forward - 1.0) < 0.05, e.distance
    back = fe.estimate(b, a)
    assert back is not None and abs(-back.distance / forward - 1.0) < 0.05, back.distance
    a, b = _pair(yaw, 0.0, 0.0, 1.0)
    q0, q1, _ = fe._tracks(a, b, fe.levels)
    R, _, _, _, t = fe.camera_rotation(q0, q1)
    plain = fe.road_distance(q0, q1, R, t, a.shape)
    assert abs(plain - 1.0) < 0.02 and fe.estimate(a, b).distance == plain
    # the prewarp is spent once on the estimate kept, and never on one the precision gate refuses
    a, b = _pair(yaw, 0.0, 0.0, forward)
    calls = []
    strict = _front_end(road_height=CAM_HEIGHT, max_sigma=1e-9)
    real = strict.prewarped_road_distance
    strict.prewarped_road_distance = lambda *args: calls.append(1) or real(*args)
    assert strict.precise_estimate(a, b) is None and calls == []
    assert math.isfinite(strict.estimate(a, b).distance) and calls == [1]
    # a featureless frame: no corners on the road, no distance
    flat = np.full_like(a, 128)
    assert math.isnan(fe.prewarped_road_distance(flat, flat, R, t))


def vehicle_rotation_matrix_pitch(a: float) -> np.ndarray:
    """Ry(a) in the vehicle frame (positive tilts x down)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_bad_options_are_config_errors():
    from egoga.errors import ConfigError

    for kw in ({"features": 4}, {"ransac_px": 0.0}, {"pure_inliers": 1.5}, {"max_angle": math.nan}):
        with pytest.raises(ConfigError):
            _front_end(**kw)
    assert GENES == ("dtheta", "dpitch", "droll")


def test_kitti_rotations_match_ground_truth(kitti_root):
    """The shared KITTI 06 frames: per-pair yaw, pitch and roll changes against the ground truth's."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.trajectory import to_homogeneous

    ds = open_dataset("kitti", root=kitti_root, sequence="06")
    cfg = config_mod.load_config(None, {"device": "cpu"})
    cam = config_mod.resolve_camera(cfg, ds.camera)
    T_vc = config_mod.T_vehicle_camera(cam)
    fe = ImageRotation.for_camera(cam, T_vc)
    G = to_homogeneous(ds.gt_T_world_cam)
    errs, precise = [], 0
    for k in range(len(ds) - 1):
        est = fe.estimate(ds[k].image, ds[k + 1].image)
        assert est is not None
        precise += est.precise(math.radians(0.01))
        T = T_vc @ np.linalg.inv(G[k]) @ G[k + 1] @ np.linalg.inv(T_vc)
        errs.append(np.array(est.as_prior()) - vehicle_rotation_angles(T[:3, :3]))
    e = np.degrees(np.abs(errs))
    # Measured: 0.026 / 0.016 / 0.020 deg mean on the 50 pairs of 06 (docs/PERFORMANCE.md).
    assert e.mean(axis=0).max() < 0.05, e.mean(axis=0)
    assert precise == len(ds) - 1


def test_kitti_turns_at_a_low_frame_rate_keep_their_rotation(kitti_root):
    """The shared KITTI 07 frames taken every fourth (2.5 Hz): in its two turns the image moves up to
    180 px a pair and the default pyramid tracks no rotation for 11 of the 39 pairs; the second try
    estimates all but one of them. Measured: 28 of 39 pairs on the first try, 38 with the second;
    mean yaw error 0.031 deg (largest 0.13) against the ground truth, whose 7-12 ms lag is worth up
    to 0.3 deg a pair in these turns (30 deg/s)."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.trajectory import to_homogeneous

    ds = open_dataset("kitti", root=kitti_root, sequence="07")
    cfg = config_mod.load_config(None, {"device": "cpu"})
    cam = config_mod.resolve_camera(cfg, ds.camera)
    T_vc = config_mod.T_vehicle_camera(cam)
    fe = ImageRotation.for_camera(cam, T_vc, max_sigma=math.radians(config_mod.max_sigma_deg(cfg, cam)))
    G = to_homogeneous(ds.gt_T_world_cam)
    idx = list(range(0, len(ds), 4))
    first = estimated = 0
    errs = []
    for k0, k1 in zip(idx, idx[1:]):
        a, b = ds[k0].image, ds[k1].image
        e0, _, _ = fe._estimate_at(a, b, fe.levels)
        first += e0 is not None and e0.precise(fe.max_sigma)
        est = fe.estimate(a, b)
        if est is None or not est.precise(fe.max_sigma):
            continue
        estimated += 1
        T = T_vc @ np.linalg.inv(G[k0]) @ G[k1] @ np.linalg.inv(T_vc)
        errs.append(abs(est.dtheta - vehicle_rotation_angles(T[:3, :3])[0]))
    pairs = len(idx) - 1
    assert first <= pairs - 8, (first, pairs)  # the premise: the default pyramid loses the turns
    assert estimated >= pairs - 2, (estimated, pairs)
    assert math.degrees(float(np.mean(errs))) < 0.1, np.degrees(errs)


@pytest.mark.parametrize("sequence, least", [("07", 20), ("00", 30)])
def test_kitti_at_a_low_frame_rate_keeps_its_road_distance(kitti_root, sequence, least):
    """The shared frames every fourth (2.5 Hz, up to 4 m a pair): the plain tracks give a road distance
    on 4 of 07's and 7 of 00's 39 pairs; with the prewarp 26 and 34, median 0.967 and 0.980 of the
    ground truth's translation, 17 and 28 of them within 10 % (at the heights of the table of 2026-12-25;
    with the table before it, 0.4 % higher on 07, 25 and 34 pairs, 19 and 28 within 10 %)."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset

    ds = open_dataset("kitti", root=kitti_root, sequence=sequence)
    cfg = config_mod.load_config(None, {"device": "cpu"})
    cam = config_mod.resolve_camera(cfg, ds.camera)
    fe = ImageRotation.for_camera(cam, config_mod.T_vehicle_camera(cam), road_distance=True)
    P = np.asarray(ds.gt_T_world_cam)[:, :3, 3]
    idx = list(range(0, len(ds), 4))
    plain = 0
    ratios = []
    for k0, k1 in zip(idx, idx[1:]):
        a, b = ds[k0].image, ds[k1].image
        q0, q1, _ = fe._tracks(a, b, fe.levels)
        found = fe.camera_rotation(q0, q1)
        if found is not None and found[4] is not None:
            plain += math.isfinite(fe.road_distance(q0, q1, found[0], found[4], a.shape))
        e = fe.estimate(a, b)
        if e is not None and math.isfinite(e.distance):
            ratios.append(e.distance / float(np.linalg.norm(P[k1] - P[k0])))
    r = np.array(ratios)
    assert plain <= 8, plain  # the premise: the plain tracks lose the road ahead
    assert len(r) >= least, len(r)
    assert 0.95 < float(np.median(r)) < 1.03, np.median(r)
    assert (np.abs(r - 1.0) < 0.1).mean() >= 0.6, r


def _drive(pitch, n=12, seed=0):
    """n frames of the street from a camera pitched down by ``pitch`` [rad], driving 0.9 m a frame
    along the road (ss=1: direction_of_travel_pitch needs the tracks, not alias-free texture)."""
    table = _table(seed)
    frames = []
    for k in range(n):
        T = np.eye(4)
        T[:3, :3] = _rot("x", -pitch)  # its optical axis (0, sin pitch, cos pitch) of the level camera
        T[:3, 3] = [0.0, 0.0, 0.9 * k]
        frames.append(_render(T, table, ss=1))
    return frames


@pytest.mark.parametrize("pitch", [0.0, 0.045])
def test_direction_of_travel_pitch_reads_the_mounting(pitch):
    """A camera driving straight along the road: the median elevation of its motion direction is its
    pitch. Measured 0.0017 and 0.0016 rad high (11 pairs each); the 0.004 bound is a third of the KITTI
    check's tolerance (KITTI_PITCH_CHECK_TOL), and a sign error would read -pitch."""
    from egoga.rotation import direction_of_travel_pitch

    est = direction_of_travel_pitch(_drive(pitch), K)
    assert est is not None and est[1] == 11
    assert abs(est[0] - pitch) < 0.004, est


def test_direction_of_travel_pitch_needs_motion_and_pairs():
    from egoga.rotation import direction_of_travel_pitch

    frames = _drive(0.02)
    assert direction_of_travel_pitch([frames[0]] * 12, K) is None  # a standing car: no flow
    assert direction_of_travel_pitch(frames[:6], K) is None  # 5 pairs, under min_pairs
    est = direction_of_travel_pitch(frames[:6], K, min_pairs=5)
    assert est is not None and est[1] == 5 and abs(est[0] - 0.02) < 0.004
    assert direction_of_travel_pitch(frames, K, max_pairs=4, min_pairs=4)[1] == 4  # reads no further
