"""egoga.estimator.Estimator: one stream frame by frame gives what `egoga run` gives on the same frames;
its refusals."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

from conftest import block_ahead
from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.errors import ConfigError, FrameError, UsageError
from egoga.estimator import Estimator
from egoga.pipeline import OdometryPipeline


def _same_as_the_pipeline(ds, tmp_path, overrides=None):
    """The pipeline's run of ``ds`` and an Estimator fed its frames one by one, over one LUT file."""
    cfg = config_mod.load_config(None, {"device": "cpu", **(overrides or {})}, base=ds.config_defaults)
    pipe = OdometryPipeline(ds, cfg)
    lut = pipe.build_lut()
    path = tmp_path / "lut.csv"
    lut.save(path)
    cfg = config_mod.merge(cfg, {"lut": {"path": str(path)}})
    run = OdometryPipeline(ds, cfg).run()
    est = Estimator(ds.camera, config=cfg)
    steps = [est.step(ds[i].image, ds[i].timestamp) for i in range(len(ds))]
    return run, est, steps


def test_a_stream_gives_the_pipelines_poses(tmp_path):
    """The built-in road, 25 frames: every pose and flag of the stream equals the pipeline's (the same
    front end, grey-level matching and core, one frame at a time instead of a chunk). The road's own
    rotation gate (0.01 deg) hands none of its pairs to the search, so a wider one (0.05) makes the
    image's rotation reach it here."""
    ds = open_dataset("synthetic", max_frames=25)
    run, est, steps = _same_as_the_pipeline(ds, tmp_path, {"rotation": {"max_sigma_deg": 0.05}})
    np.testing.assert_array_equal(np.array([r.pose for r in steps]), run.poses)
    from egoga.pipeline import flag_names

    assert [flag_names(r.flags) for r in steps] == [list(f["flags"]) for f in run.per_frame]
    assert sum("rotation_prior" in flag_names(r.flags) for r in steps) >= 20
    assert est.pose == tuple(run.poses[-1])
    # reset: a new trajectory from the origin, the same as a fresh estimator's
    est.reset()
    again = [est.step(ds[i].image, ds[i].timestamp) for i in range(5)]
    np.testing.assert_array_equal(np.array([r.pose for r in again]), run.poses[:5])


def test_a_stream_with_a_scene_mask_array_gives_the_pipelines_poses_with_its_file(tmp_path):
    """A CameraSpec's scene_mask given as an array (a bool mask: False on a bonnet) streams the poses of the
    pipeline run with the same mask as a PNG in its config, and they differ from the unmasked stream's."""
    import dataclasses

    import cv2

    ds = open_dataset("synthetic", max_frames=15)
    h, w = ds.camera.height_px, ds.camera.width
    keep = np.ones((h, w), bool)
    keep[-28:, 120:500] = False
    cv2.imwrite(str(tmp_path / "mask.png"), np.where(keep, 255, 0).astype(np.uint8))
    run, _, _ = _same_as_the_pipeline(ds, tmp_path, {"camera": {"scene_mask": str(tmp_path / "mask.png")}})
    cfg = config_mod.load_config(None, {"device": "cpu", "lut": {"path": str(tmp_path / "lut.csv")}},
                                 base=ds.config_defaults)
    poses = {}
    for name, camera in (("array", dataclasses.replace(ds.camera, scene_mask=keep)), ("none", ds.camera)):
        est = Estimator(camera, config=cfg)
        poses[name] = np.array([est.step(ds[i].image, ds[i].timestamp).pose for i in range(len(ds))])
    np.testing.assert_array_equal(poses["array"], run.poses)
    assert not np.array_equal(poses["none"], run.poses)


@pytest.mark.parametrize("block", [False, True], ids=["clean", "block_ahead"])
def test_a_kitti_stream_gives_the_pipelines_poses(kitti_root, tmp_path, block):
    """The shared 06, 21 frames, a projecting camera (rotation prior with the road distance, the speed
    gate): every pose and flag of the stream equals the pipeline's. On clean 06 the search finds each
    pair's length without the distance (the poses are the same with rotation.road_distance off), so
    the block-ahead case is the one where the distance must reach the core: there, without it, the
    search reads -0.14 to 0.13 m a pair (measured) instead of 1.17-1.36 m."""
    from egoga.pipeline import flag_names

    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=21)
    if block:
        ds = block_ahead(ds, open_dataset("kitti", root=ds.root, sequence="06"))
    run, est, steps = _same_as_the_pipeline(ds, tmp_path)
    assert est._prior_options[2] is True and run.summary["road_distance"] is True
    np.testing.assert_array_equal(np.array([r.pose for r in steps]), run.poses)
    assert [flag_names(r.flags) for r in steps] == [list(f["flags"]) for f in run.per_frame]
    if block:
        # the gate took the distance over the lure (pairs 1-4 fall back on it, measured) and every pair
        # moves a car's length at 12 m/s: at least 1.0 m against the lure's |dx| <= 0.14 m
        assert any("implausible" in f["flags"] for f in run.per_frame[1:])
        assert run.motions[:, 0].min() > 1.0, run.motions[:, 0]


def test_the_entry_points_are_egogas_own_and_load_on_first_use():
    import subprocess
    import sys

    code = ("import sys, egoga; assert 'egoga.pipeline' not in sys.modules; "
            "from egoga import Estimator, CameraSpec, OdometryPipeline, open_dataset; "
            "import egoga.estimator, egoga.datasets, egoga.pipeline; "
            "assert Estimator is egoga.estimator.Estimator and CameraSpec is egoga.datasets.CameraSpec; "
            "assert OdometryPipeline is egoga.pipeline.OdometryPipeline; "
            "assert open_dataset is egoga.datasets.open_dataset; "
            "assert set(egoga.__all__) <= set(dir(egoga))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    import egoga

    with pytest.raises(AttributeError, match="no attribute 'Estimater'"):
        egoga.Estimater  # noqa: B018


def test_bad_frames_and_arguments():
    ds = open_dataset("synthetic", max_frames=3)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(ds.camera, config={"device": "cpu"})
    assert est.lut is not None and len(est.lut.motions) > 0
    est.step(ds[0].image, 0.0)
    with pytest.raises(FrameError, match=r"float32 \(width x height\), the camera expects \d+x\d+ uint8 grey"):
        est.step(ds[1].image.astype(np.float32), 0.1)
    with pytest.raises(FrameError, match=r"uint8 \(width x height\), the camera expects \d+x\d+ uint8 grey"):
        est.step(ds[1].image[:-1], 0.1)
    with pytest.raises(FrameError):  # not later than the previous frame: nothing registered
        est.step(ds[1].image, 0.0)
    assert est.odometry.frames == 1
    r = est.step(ds[1].image, 0.1)
    assert r.index == 1 and len(r.motion) == 3 and all(math.isfinite(v) for v in r.motion)
    with pytest.raises(ConfigError):
        Estimator("not a camera")
    with pytest.raises(ConfigError):
        Estimator(ds.camera, config=3)
    with pytest.raises(ConfigError):
        Estimator(ds.camera, config={"device": "tpu"})


def test_one_thread_at_a_time():
    """A step that enters while another thread is inside one is refused (UsageError), and the stream
    goes on as if it had not been made."""
    import threading

    ds = open_dataset("synthetic", max_frames=3)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(ds.camera, config={"device": "cpu"})
    est.step(ds[0].image, 0.0)
    assert est._busy.acquire(blocking=False)  # as another thread inside step() holds it
    try:
        with pytest.raises(UsageError, match="one thread at a time"):
            est.step(ds[1].image, 0.1)
    finally:
        est._busy.release()
    assert est.odometry.frames == 1
    out = []
    t = threading.Thread(target=lambda: out.append(est.step(ds[1].image, 0.1)))
    t.start()
    t.join()
    assert out[0].index == 1 and est.odometry.frames == 2


class _HashRotation:
    """A front end for push's tests: nothing where either frame has no texture on the road (grey-level std
    of its lowest third under 2),
    else a yaw that a hash of the second frame's pixels gives (deterministic; no rotation of the road's),
    scaled by the pairs it spans, so that a span's share differs from a pair's own and from the constant
    velocity."""

    road_height = None

    def __init__(self):
        self.pairs_measured = 0  # calls for one pair's own rotation (max_pairs 1), not a span's

    def precise_estimate(self, a, b, max_pairs=1):
        from egoga.rotation import RotationEstimate

        self.pairs_measured += max_pairs == 1
        if any(im[2 * len(im) // 3:].std() < 2 for im in (a, b)):  # blank, or washed out on the road
            return None
        turn = 1e-3 * max_pairs * ((int(b[::5, ::5].astype(np.int64).sum()) % 1000) / 1000 - 0.5)
        return RotationEstimate(turn, 0.0, 0.0, 100, "essential", (1e-5, 1e-5, 1e-5))

    def estimate_pairs(self, pairs, pool):
        return [None if a is None else self.precise_estimate(a, b) for a, b in pairs]


def _pushed(est, ds, counts=None):
    out = []
    for i in range(len(ds)):
        got = est.push(ds[i].image, ds[i].timestamp)
        if counts is not None:
            counts.append(len(got))
        out += got
    return out + est.flush()


@pytest.mark.parametrize("sky", [False, True], ids=["white", "white-on-the-road"])
def test_push_gives_the_pipelines_poses_over_stretches_without_texture(tmp_path, monkeypatch, sky):
    """The built-in road, 40 frames, white frames 0 (no frame before it), 6-7 (spanned: three pairs), 14-17
    (four frames, five pairs: span_pairs, the most), 24-28 (five frames, over it: held until the fifth, then
    let through) and 38-39 (to the end: flush), with a stub front end (_HashRotation), since the road's own
    does not measure a span. push holds each spanned stretch until the frame after it and then gives the
    stretch and that frame; its poses and flags are the pipeline's (chunk 7: stretches across a chunk's
    end); step's are not. `sky`: the white frames keep texture above the rows the BEV reads (a dark corner
    of a frame the sun washes out), which lifts the whole image's std to about 60 grey levels while its BEV
    stays blank: the same stretches, found by the BEV's std as the core's textureless test finds them."""
    from egoga import _core, disturb
    from egoga.pipeline import flag_names

    fronts: list[_HashRotation] = []
    monkeypatch.setattr(OdometryPipeline, "make_rotation", lambda self: fronts.append(_HashRotation()) or fronts[-1])
    white = {0, 6, 7, 14, 15, 16, 17, 24, 25, 26, 27, 28, 38, 39}

    class White(disturb.Dataset):
        def __init__(self, src):
            self.src, self.camera, self.timestamps = src, src.camera, src.timestamps
            self.name, self.sequence = src.name, src.sequence

        def __len__(self):
            return len(self.src)

        def __getitem__(self, i):
            f = self.src[i]
            if i in white:
                im = np.full_like(f.image, 255)
                if sky:  # seeded noise in the rows above the BEV's footprint
                    im[:v0] = np.random.default_rng(i).integers(0, 200, im[:v0].shape, dtype=np.uint8)
                f.image = im
            return f

    src = open_dataset("synthetic", max_frames=40)
    cfg = config_mod.load_config(None, {"device": "cpu"}, base=src.config_defaults)
    core = config_mod.core_config(cfg, src.camera)
    v0 = _core.bev_footprint(core.camera, core.bev)[1]
    ds = White(src)
    assert (_core.grey_moments(ds[6].image)[1] > 30) == sky  # a whole-image test would miss the stretch
    lut = OdometryPipeline(src, cfg).build_lut()
    lut.save(tmp_path / "lut.csv")
    cfg = config_mod.merge(cfg, {"lut": {"path": str(tmp_path / "lut.csv")}})
    run = OdometryPipeline(ds, cfg, chunk=7).run()
    assert [k for k, f in enumerate(run.per_frame) if f["rotation_span"] > 1] == [6, 7, 8, 14, 15, 16, 17, 18]
    est = Estimator(src.camera, config=cfg)
    counts: list[int] = []
    pushed = _pushed(est, ds, counts)
    held = [k for k, c in enumerate(counts) if c == 0]
    # 24-27 are held until the fifth white frame shows the stretch too long, then let through with it
    assert held == [6, 7, 14, 15, 16, 17, 24, 25, 26, 27, 38, 39], counts
    assert (counts[8], counts[18], counts[28]) == (3, 5, 5)
    assert [r.index for r in pushed] == list(range(40))
    np.testing.assert_array_equal(np.array([r.pose for r in pushed]), run.poses)
    assert [flag_names(r.flags) for r in pushed] == [list(f["flags"]) for f in run.per_frame]
    # each pair once (a stretch's first frame was measured twice); no pair of a white frame is handed to the
    # front end, but a frame textured in its sky has texture for it
    handed = 39 if sky else sum(k not in white and k - 1 not in white for k in range(1, 40))
    assert fronts[-1].pairs_measured == handed == (39 if sky else 22)
    stepped = Estimator(src.camera, config=cfg)
    steps = np.array([stepped.step(ds[i].image, ds[i].timestamp).pose for i in range(40)])
    np.testing.assert_array_equal(steps[:6], run.poses[:6])
    assert np.abs(steps[6:, 2] - run.poses[6:, 2]).max() > 1e-4  # the spans' turns, which step cannot measure
    # span_pairs 0: push is step
    off = config_mod.merge(cfg, {"rotation": {"span_pairs": 0}})
    np.testing.assert_array_equal(np.array([r.pose for r in _pushed(Estimator(src.camera, config=off), ds)]), steps)


def test_push_refuses_what_it_cannot_hold(tmp_path, monkeypatch):
    """While push holds a stretch: a timestamp not later than the last pushed frame's, or not finite, is
    refused (FrameError) with nothing held or registered; step is refused (UsageError); a held frame is a
    copy (the caller's buffer may be reused); reset forgets the stretch."""
    monkeypatch.setattr(OdometryPipeline, "make_rotation", lambda self: _HashRotation())
    ds = open_dataset("synthetic", max_frames=6)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(ds.camera, config={"device": "cpu"})
    white = np.full_like(ds[0].image, 255)
    assert len(est.push(ds[0].image, 0.0)) == 1
    buf = white.copy()
    assert est.push(buf, 0.1) == []
    buf[:] = ds[1].image  # the caller's buffer, reused: what is held is the white frame
    for bad in (0.1, 0.05, math.nan, math.inf):
        with pytest.raises(FrameError, match="timestamp"):
            est.push(white, bad)
    with pytest.raises(UsageError, match="holds 1 frames"):
        est.step(ds[2].image, 0.2)
    assert len(est._held) == 1 and est.odometry.frames == 1
    got = est.push(ds[2].image, 0.2)
    from egoga.pipeline import flag_names

    assert [r.index for r in got] == [1, 2] and "textureless" in flag_names(got[0].flags)  # the white frame
    assert est.push(white, 0.3) == []
    est.reset()
    assert est.flush() == [] and est.odometry.frames == 0
    assert [r.index for r in est.push(ds[0].image, 0.0)] == [0]


def test_a_reused_buffer_gives_the_poses_of_fresh_frames():
    """A camera driver that fills one buffer for every frame: the front end's previous frame is the
    estimator's own copy, so the poses are those of fresh arrays (with the caller's buffer kept, every
    pair would be the frame against itself)."""
    ds = open_dataset("synthetic", max_frames=8)
    cfg = {"device": "cpu", "rotation": {"max_sigma_deg": 0.05}}
    with pytest.warns(UserWarning, match="built-in road motions"):
        fresh, reused = Estimator(ds.camera, config=cfg), Estimator(ds.camera, config=cfg)
    buf = np.empty_like(ds[0].image)
    a, b = [], []
    for i in range(len(ds)):
        a.append(fresh.step(ds[i].image.copy(), ds[i].timestamp).pose)
        buf[:] = ds[i].image
        b.append(reused.step(buf, ds[i].timestamp).pose)
    np.testing.assert_array_equal(np.array(b), np.array(a))
    assert np.abs(np.array(a)[-1, :2]).max() > 1.0


def test_a_streams_frame_has_its_texture_measured_once(monkeypatch):
    """The front end's texture test (rotation.coarse_texture_std, 0.24 ms a KITTI frame) was made twice on every
    streamed frame: once as the pair's second frame, and again as the next pair's first. The stream now keeps the
    result with the frame, as the pipeline does over a chunk's: one test a frame, and the same poses."""
    import egoga.rotation as rotation

    ds = open_dataset("synthetic", max_frames=8)
    cfg = {"device": "cpu", "rotation": {"max_sigma_deg": 0.05}}
    calls = []
    real = rotation.coarse_texture_std

    def counted(image, scene=None):
        calls.append(1)
        return real(image, scene)

    with pytest.warns(UserWarning, match="built-in road motions"):
        plain, est = Estimator(ds.camera, config=cfg), Estimator(ds.camera, config=cfg)
    expected = [plain.step(ds[i].image, ds[i].timestamp).pose for i in range(len(ds))]
    monkeypatch.setattr(rotation, "coarse_texture_std", counted)
    got = [est.step(ds[i].image, ds[i].timestamp).pose for i in range(len(ds))]
    assert len(calls) == len(ds), len(calls)  # was 2 * 8 - 1
    np.testing.assert_array_equal(np.array(got), np.array(expected))


@pytest.mark.parametrize("noise", [0.0, 3.0], ids=["white", "noise"])
def test_a_kitti_stream_pushed_spans_a_washed_out_stretch_as_the_pipeline_does(kitti_root, tmp_path, noise):
    """07's first 42 frames with frames 18-19 and 38-39 washed out (`washout_every` 20, 2 frames; white, or
    246 +- 3 grey levels of noise alone), the image front end itself: push holds each stretch until frame
    20 / 40 arrives, and gives the pipeline's poses and flags on every frame, the two spans' turns
    included; step falls back on the constant velocity there, through 38-40's junction turn: its yaw at
    frame 41 is 1.43 deg off the truth's, push's 0.006 deg (measured, white)."""
    from egoga.pipeline import flag_names

    src = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=42)
    washout = {"washout_every": 20, "washout_frames": 2, "washout_noise": noise}
    cfg = config_mod.load_config(None, {"device": "cpu"})
    OdometryPipeline(src, cfg).build_lut().save(tmp_path / "lut.csv")
    cfg = config_mod.merge(cfg, {"lut": {"path": str(tmp_path / "lut.csv")}})
    pipe = OdometryPipeline(src, config_mod.merge(cfg, {"disturb": washout}))
    ds = pipe.dataset  # the washed-out frames, as the pipeline sees them
    run = pipe.run()
    assert run.summary["rotation_spanned_pairs"] == 6
    counts: list[int] = []
    pushed = _pushed(Estimator(src.camera, config=cfg), ds, counts)
    assert [k for k, c in enumerate(counts) if c != 1] == [18, 19, 20, 38, 39, 40] and counts[20] == counts[40] == 3
    np.testing.assert_array_equal(np.array([r.pose for r in pushed]), run.poses)
    assert [flag_names(r.flags) for r in pushed] == [list(f["flags"]) for f in run.per_frame]
    stepped = Estimator(src.camera, config=cfg)
    steps = np.array([stepped.step(ds[i].image, ds[i].timestamp).pose for i in range(len(ds))])
    np.testing.assert_array_equal(steps[:18], run.poses[:18])
    yaw_error = lambda poses: abs(math.degrees(poses[41, 2] - run.gt_poses[41, 2]))  # noqa: E731
    assert yaw_error(run.poses) < 0.2 and yaw_error(steps) > 0.7, (yaw_error(run.poses), yaw_error(steps))


def test_for_dataset_takes_the_datasets_config_defaults(tmp_path):
    """The indoor floor camera's search settings (its dataset's config_defaults: millimetre spreads) are
    what `egoga run` layers under a config; Estimator.for_dataset takes them with the camera, and gives
    the pipeline's poses. With the camera alone (the road defaults) the stream drifts: measured 0.16 m
    sideways by frame 59 of this loop, against the pipeline's 0.3 mm."""
    ds = open_dataset("indoor", sequence="loop-gravel-1", max_frames=20)
    cfg = config_mod.load_config(None, {"device": "cpu"}, base=ds.config_defaults)
    OdometryPipeline(ds, cfg).build_lut().save(tmp_path / "lut.csv")
    run = OdometryPipeline(ds, {"device": "cpu", "lut": {"path": str(tmp_path / "lut.csv")}}).run()
    est = Estimator.for_dataset(ds, config={"device": "cpu"}, lut=tmp_path / "lut.csv")
    assert est.config["ga"]["prior_seeds"] == ds.config_defaults["ga"]["prior_seeds"]
    np.testing.assert_array_equal(np.array([est.step(ds[i].image, ds[i].timestamp).pose for i in range(20)]),
                                  run.poses)
    bare = Estimator(ds.camera, config={"device": "cpu"}, lut=tmp_path / "lut.csv")
    assert bare.config["ga"]["prior_seeds"] != ds.config_defaults["ga"]["prior_seeds"]
    with pytest.raises(ConfigError, match="must be an egoga dataset"):
        Estimator.for_dataset(ds.camera)
    with pytest.raises(ConfigError, match="defaults must be a dict"):
        Estimator(ds.camera, defaults=[1])


@pytest.mark.parametrize("where", ["span", "register"])
def test_push_interrupted_goes_on_where_it_stopped(tmp_path, monkeypatch, where):
    """A Ctrl-C inside push while it releases a stretch: in the span's measurement (before anything
    changed: the stretch stays held, and the same frame pushed again releases it), or between two of the
    stretch's frames registering (those the core took are returned by the next call, the rest registered
    then). Either way every frame comes out once, in order, with the poses of an uninterrupted stream."""
    from egoga import pipeline

    monkeypatch.setattr(OdometryPipeline, "make_rotation", lambda self: _HashRotation())
    src = open_dataset("synthetic", max_frames=12)
    white = np.full_like(src[0].image, 255)
    frames = [(white if k in (4, 5) else src[k].image, src.timestamps[k]) for k in range(12)]
    cfg = {"device": "cpu", "ga": {"seed": 0}}
    with pytest.warns(UserWarning, match="built-in road motions"):
        ref_est, est = Estimator(src.camera, config=cfg), Estimator(src.camera, config=cfg)
    ref = [r.pose for im, t in frames for r in ref_est.push(im, t)] + [r.pose for r in ref_est.flush()]
    out = [r for im, t in frames[:6] for r in est.push(im, t)]
    assert len(out) == 4 and len(est._held) == 2
    if where == "span":
        real = pipeline.span_shares

        def interrupted(*a, **k):
            raise KeyboardInterrupt

        monkeypatch.setattr(pipeline, "span_shares", interrupted)
        with pytest.raises(KeyboardInterrupt):
            est.push(*frames[6])
        assert len(est._held) == 2 and est.odometry.frames == 4
        monkeypatch.setattr(pipeline, "span_shares", real)
        out += est.push(*frames[6])  # the same frame again: it releases the stretch now
    else:
        real, calls = Estimator._step, []

        def second_interrupted(self, *a, **k):
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real(self, *a, **k)

        monkeypatch.setattr(Estimator, "_step", second_interrupted)
        with pytest.raises(KeyboardInterrupt):
            est.push(*frames[6])
        # frame 4 registered (its result waits), 5 and 6 pending with their shares
        assert est.odometry.frames == 5 and len(est._pending) == 2 and len(est._ready) == 1
        monkeypatch.setattr(Estimator, "_step", real)
        with pytest.raises(UsageError, match="holds 3 frames"):
            est.step(*frames[7])
        with pytest.raises(FrameError, match="not later"):  # frame 6 was taken: pushing it again is refused
            est.push(*frames[6])
        assert est.odometry.frames == 5
    for im, t in frames[7:]:
        out += est.push(im, t)
    out += est.flush()
    assert [r.index for r in out] == list(range(12))
    np.testing.assert_array_equal(np.array([r.pose for r in out]), np.array(ref))


def test_a_timestamp_is_a_number_of_seconds():
    ds = open_dataset("synthetic", max_frames=3)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(ds.camera, config={"device": "cpu"})
    for bad in ("0.1", True, None, np.array([0.3]), math.nan):
        for call in (est.step, est.push):
            with pytest.raises(FrameError, match="timestamp"):
                call(ds[0].image, bad)
    assert est.odometry.frames == 0
    assert est.step(ds[0].image, np.float32(0.0)).index == 0 and est.push(ds[1].image, np.int64(1))[0].index == 1


def test_timestamps_in_another_unit_are_named():
    """A stream stamped in milliseconds (100 for 0.1 s) or in a unit larger than seconds: every speed, the
    speed gate and the LUT's scaling to the interval in the wrong unit, with no error. Its first interval
    is named in a warning."""
    ds = open_dataset("synthetic", max_frames=3)
    for t1, unit in ((100.0, "milliseconds or nanoseconds"), (1e-5, "a unit larger than seconds")):
        with pytest.warns(UserWarning, match="built-in road motions"):
            est = Estimator(ds.camera, config={"device": "cpu"})
        est.step(ds[0].image, 0.0)
        with pytest.warns(UserWarning, match=rf"<stream>: frames {t1:g} s apart, outside the 0.0001-10 s .*{unit}"):
            est.step(ds[1].image, t1)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            est.step(ds[2].image, 2 * t1)  # once, at the stream's first interval


def test_a_stream_names_a_pitch_its_frames_disagree_with(monkeypatch):
    """A stream's camera with a pitch far off the frames' own direction of travel (0.3 rad for the synthetic
    road's 0.02: a pitch in degrees, or CameraSpec's default 0 for a camera that looks down) ran on, every
    motion wrong. After PITCH_PAIRS measured pairs (15 here) it is named in a warning, once; the frames' pitch
    is ``frames_pitch``. A pitch that agrees passes quietly. (Measured pairs: the road default's max_sigma,
    which the synthetic camera narrows.)"""
    from dataclasses import replace

    monkeypatch.setattr(Estimator, "PITCH_PAIRS", 15)
    ds = open_dataset("synthetic", max_frames=17)
    for pitch, warned in ((0.3, True), (0.02, False)):
        cam = replace(ds.camera, pitch=pitch, max_sigma_deg=None)
        with pytest.warns(UserWarning, match="built-in road motions"):
            est = Estimator(cam, config={"device": "cpu"})
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            for k in range(17):
                est.step(ds[k].image, ds.timestamps[k])
        named = [w for w in seen if "direction of travel" in str(w.message)]
        assert len(named) == (1 if warned else 0), [str(w.message) for w in seen]
        assert est.frames_pitch == pytest.approx(0.02, abs=0.006)
        if warned:
            assert re.search(r"<stream>: the camera's pitch is 0\.3 rad, but its frames' own direction of travel over "
                             r"15 pairs puts it at 0\.0\d+ rad \(-0\.2\d+\): check CameraSpec\.pitch",
                             str(named[0].message))


def test_a_frame_the_core_refuses_adds_nothing_to_the_frames_pitch():
    """A frame the core refuses (its timestamp not later than the previous frame's) has been measured by the
    front end already; its direction of travel must not count among the stream's pitch pairs, as nothing else
    of it does."""
    from dataclasses import replace

    ds = open_dataset("synthetic", max_frames=8)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(replace(ds.camera, max_sigma_deg=None), config={"device": "cpu"})
    for k in range(6):
        est.step(ds[k].image, ds.timestamps[k])
    counted = list(est._travel)
    assert len(counted) >= 3  # the synthetic road's pairs measure their direction of travel
    with pytest.raises(FrameError, match="not later"):
        est.step(ds[6].image, ds.timestamps[5])
    assert est._travel == counted and est.odometry.frames == 6
    est.step(ds[6].image, ds.timestamps[6])  # the same frame, in time: it counts once
    assert len(est._travel) == len(counted) + 1


class _InterruptedAfter:
    """The estimator's core, with a KeyboardInterrupt raised as register_frame returns on call `at`
    (after the core took the frame: where a Ctrl-C during the call lands in Python)."""

    def __init__(self, odometry, at):
        self.odometry, self.at, self.calls = odometry, at, 0

    def __getattr__(self, name):
        return getattr(self.odometry, name)

    def register_frame(self, *a, **k):
        self.calls += 1
        r = self.odometry.register_frame(*a, **k)
        if self.calls == self.at:
            raise KeyboardInterrupt
        return r


@pytest.mark.parametrize("call", ["step", "push", "drain"])
def test_a_ctrl_c_as_the_core_returns_leaves_the_stream_in_step_and_loses_no_result(monkeypatch, call):
    """A Ctrl-C raised as the core's register_frame returns, after it took the frame (frame 3; with
    "drain", frame 5 of a released stretch): the stream goes on in step with the core. The front end's
    previous frame is the frame the core took (else the next pair's measured turn spans two pairs), a
    released stretch does not register it again (else every later call is refused, not later than the
    previous frame), and the frames after it come out with the poses of an uninterrupted stream. push gives
    the interrupted frame's result with the next call's; after step, ``last_result`` holds it."""
    monkeypatch.setattr(OdometryPipeline, "make_rotation", lambda self: _HashRotation())
    src = open_dataset("synthetic", max_frames=10)
    white = np.full_like(src[0].image, 255)
    frames = [(white if call == "drain" and k in (4, 5) else src[k].image, src.timestamps[k]) for k in range(10)]
    cfg = {"device": "cpu", "ga": {"seed": 0}}
    with pytest.warns(UserWarning, match="built-in road motions"):
        ref_est, est = Estimator(src.camera, config=cfg), Estimator(src.camera, config=cfg)
    feed = (lambda e, im, t: [e.step(im, t)]) if call == "step" else (lambda e, im, t: e.push(im, t))
    ref = [r for im, t in frames for r in feed(ref_est, im, t)]
    est.odometry = _InterruptedAfter(est.odometry, 6 if call == "drain" else 4)
    assert est.last_result is None
    out, interrupted = [], 0
    for im, t in frames:
        try:
            out += feed(est, im, t)
        except KeyboardInterrupt:
            interrupted += 1
            if call == "step":
                out.append(est.last_result)
    out += est.flush() if call != "step" else []
    assert interrupted == 1 and est.odometry.frames == 10
    assert [r.index for r in out] == list(range(10))
    np.testing.assert_array_equal(np.array([r.pose for r in out]), np.array([r.pose for r in ref]))
    assert [r.flags for r in out] == [r.flags for r in ref] and est.last_result.index == 9
    est.reset()
    assert est.last_result is None
