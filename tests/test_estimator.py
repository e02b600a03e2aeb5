"""egoga.estimator.Estimator: one stream frame by frame gives what `egoga run` gives on the same frames;
its refusals."""

from __future__ import annotations

import math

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


def test_bad_frames_and_arguments():
    ds = open_dataset("synthetic", max_frames=3)
    with pytest.warns(UserWarning, match="built-in road motions"):
        est = Estimator(ds.camera, config={"device": "cpu"})
    assert est.lut is not None and len(est.lut.motions) > 0
    est.step(ds[0].image, 0.0)
    with pytest.raises(FrameError, match="uint8 grey of shape"):
        est.step(ds[1].image.astype(np.float32), 0.1)
    with pytest.raises(FrameError, match="uint8 grey of shape"):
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
