"""OdometryPipeline: the textureless fallback, the files it writes and their round trips, all-or-nothing
output. Runs on the synthetic sequence (no data needed), CPU backend."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from egoga import config as config_mod
from egoga import formats, trajectory
from egoga.datasets import SyntheticDataset
from egoga.errors import ConfigError, DataError
from egoga.pipeline import OdometryPipeline

FRAMES = 8
BLACK = 4  # frame 4 is all black: pairs 3->4 and 4->5 (records 4 and 5) have nothing to register


@pytest.fixture(scope="module")
def black_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("black") / "out"
    ds = SyntheticDataset(frames=FRAMES, black_frames=[BLACK])
    pipe = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"}), out_dir=out)
    return ds, pipe, pipe.run(), out


def test_textureless_frame_falls_back_to_the_prior(black_run):
    ds, _, r, _ = black_run
    assert r.frames == FRAMES and r.poses.shape == (FRAMES, 3) and np.all(np.isfinite(r.poses))
    assert [f["frame"] for f in r.per_frame] == list(range(FRAMES))
    flags = [f["flags"] for f in r.per_frame]
    assert flags[0] == ["first"]
    for k in (BLACK, BLACK + 1):
        assert "textureless" in flags[k] and "fallback" in flags[k], flags
    assert all(flags[k] == [] for k in range(1, FRAMES) if k not in (BLACK, BLACK + 1)), flags
    assert r.per_frame[BLACK]["texture_std"] == 0.0
    # the fallback is the constant-velocity prior: the last good motion (record 3), exactly
    good = r.motions[BLACK - 2]  # record 3 = motion 3 -> pair index 2
    np.testing.assert_array_equal(r.motions[BLACK - 1], good)
    np.testing.assert_array_equal(r.motions[BLACK], good)
    assert np.isnan(r.per_frame[BLACK]["cost"]) and r.per_frame[BLACK]["evaluations"] == 0
    s = r.summary["flagged_pairs"]
    assert s == {"textureless": 2, "no_overlap": 0, "low_confidence": 0, "implausible": 0, "fallback": 2}
    # the prior is close to the truth (speed changes slowly), and the search recovers after the black
    # frame: every registered pair within one 0.1 m BEV cell and 0.22 deg (see test_synthetic.py)
    err = np.abs(r.motions - ds.motions)
    registered = [k for k in range(FRAMES - 1) if k not in (BLACK - 1, BLACK)]
    assert err[registered, :2].max() < 0.1 and np.degrees(err[registered, 2]).max() < 0.22
    assert err[:, 0].max() < 0.1  # the constant-velocity guess: speed changes < 1 m/s over 0.2 s
    # the pose chain goes on through the fallback pairs
    np.testing.assert_allclose(trajectory.compose_motions(r.motions), r.poses, atol=1e-6)


def test_frames_csv_carries_the_flags(black_run):
    _, _, r, out = black_run
    lines = (out / f"{r.sequence}_frames.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    assert len(rows) == FRAMES
    assert [int(row["frame"]) for row in rows] == list(range(FRAMES))
    assert rows[0]["flags"] == "first"
    for k in (BLACK, BLACK + 1):
        assert set(rows[k]["flags"].split("|")) == {"textureless", "fallback"}
    assert all(rows[k]["flags"] == "" for k in (1, 2, 3, 6, 7))
    for k in range(FRAMES):  # numbers written with repr: exact
        assert float(rows[k]["dx"]) == r.per_frame[k]["dx"]
    # ground truth is written beside the estimate (none for frame 0)
    assert rows[0]["gt_dx"] == ""
    gt_dx = trajectory.relative_motions(r.gt_poses)[:, 0]
    np.testing.assert_allclose([float(row["gt_dx"]) for row in rows[1:]], gt_dx, atol=1e-12)


def test_output_files_round_trip(black_run):
    _, pipe, r, out = black_run
    seq = r.sequence
    expected = [f"{seq}_frames.csv", f"{seq}_poses.csv", f"{seq}_poses_kitti.txt", f"{seq}_poses_tum.txt",
                "config.json", "summary.json"]
    assert sorted(r.files) == sorted(p.name for p in out.iterdir()) == sorted(expected)
    assert r.out_dir == out

    # KITTI: one line of 12 numbers per input frame, the first the identity, exactly what was estimated
    kitti_lines = (out / f"{seq}_poses_kitti.txt").read_text().splitlines()
    assert len(kitti_lines) == FRAMES and all(len(line.split()) == 12 for line in kitti_lines)
    T = formats.read_kitti_poses(out / f"{seq}_poses_kitti.txt")
    assert np.array_equal(T[0], np.eye(4)[:3])
    assert np.array_equal(T, r.T_cam0_cam)  # repr round trip

    # TUM: same timestamps and poses (quaternion <-> matrix: a few ulps)
    t_tum, T_tum = formats.read_tum(out / f"{seq}_poses_tum.txt")
    assert np.array_equal(t_tum, r.timestamps)
    np.testing.assert_allclose(T_tum, T, atol=1e-12)

    # CSV: the vehicle poses, exactly
    frames, t_csv, poses = formats.read_csv(out / f"{seq}_poses.csv")
    assert list(frames) == list(range(FRAMES)) and np.array_equal(t_csv, r.timestamps)
    assert np.array_equal(poses, r.poses)

    # the camera poses are the CSV's planar motions lifted by the measured attitude changes, through
    # the run's mounting (a pitched mounting: conjugation by T_vehicle_camera, rounding ~1e-15 per op)
    T_vc = config_mod.T_vehicle_camera(pipe.camera)
    assert pipe.camera.pitch == pytest.approx(0.02)  # the synthetic camera is pitched: a real test
    lifted = trajectory.lift_to_kitti(trajectory.relative_motions(poses), [f["dpitch"] for f in r.per_frame[1:]],
                                      [f["droll"] for f in r.per_frame[1:]], T_vc,
                                      roll_leak_per_m=pipe.config["output"]["roll_leak_per_m"])
    np.testing.assert_allclose(lifted, T, atol=1e-9)
    np.testing.assert_allclose(lifted, T_tum, atol=1e-9)


def test_summary_and_config_files(black_run):
    _, _, r, out = black_run
    s = json.loads((out / "summary.json").read_text())
    assert s == json.loads(json.dumps(r.summary))
    assert s["frames"] == FRAMES and s["pairs"] == FRAMES - 1 and s["device"] == "cpu"
    assert s["seconds"] > 0 and s["pairs_per_s"] > 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["resolved_camera"]["width"] == 620 and cfg["camera"]["pitch"] == pytest.approx(0.02)
    back = config_mod.load_config(out / "config.json")  # the resolved config feeds back
    assert back["device"] == "cpu" and back["camera"] == cfg["camera"] and back["ga"] == cfg["ga"]


def test_no_out_dir_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = OdometryPipeline(SyntheticDataset(frames=2), config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.out_dir is None and r.files == [] and r.frames == 2
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_nothing_behind(tmp_path, monkeypatch):
    """A failure while writing (here the CSV writer, after the KITTI and TUM files) leaves the result
    folder as it was: earlier results with the same names untouched, no new file, no temporary folder."""
    out = tmp_path / "out"
    out.mkdir()
    ds = SyntheticDataset(frames=3)
    old = out / f"{ds.sequence}_poses_kitti.txt"
    old.write_text("an earlier run\n")
    (out / "summary.json").write_text(json.dumps({"egoga_version": "test", "files": [old.name, "summary.json"]}))

    def broken(path, *a, **k):
        raise DataError(path, "disk full")

    monkeypatch.setattr(formats, "write_csv", broken)
    pipe = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"}), out_dir=out)
    with pytest.raises(DataError, match="disk full"):
        pipe.run()
    assert sorted(p.name for p in out.iterdir()) == sorted([old.name, "summary.json"])
    assert old.read_text() == "an earlier run\n"


def test_plot_written(tmp_path):
    out = tmp_path / "out"
    ds = SyntheticDataset(frames=3)
    r = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"}), out_dir=out, plot=True).run()
    png = out / f"{ds.sequence}_trajectory.png"
    assert png.name in r.files
    with Image.open(png) as im:
        assert im.format == "PNG" and im.width > 100 and im.height > 100


def test_rotation_gate_leaves_the_synthetic_road_to_the_search():
    """The built-in road is one smooth plane at 620 x 188 px: its tracked corners pin the yaw to about
    0.02-0.035 deg (first-order sigma), above its camera's rotation gate of 0.01 deg, so no pair keeps the
    image's rotation and the run is the search's alone, bit for bit."""
    ds = SyntheticDataset(frames=FRAMES)
    cfgs = {src: config_mod.load_config(None, {"device": "cpu", "rotation": {"source": src}})
            for src in ("image", "none")}
    runs = {src: OdometryPipeline(ds, cfg).run() for src, cfg in cfgs.items()}
    assert runs["image"].summary["rotation_source"] == "image"
    assert runs["image"].summary["rotation_prior_pairs"] == 0
    assert runs["none"].summary["rotation_source"] == "none" and runs["none"].summary["rotation_seconds"] == 0.0
    np.testing.assert_array_equal(runs["image"].poses, runs["none"].poses)
    # a looser gate lets them in: the same front end, the same frames, now kept by the search
    loose = config_mod.load_config(None, {"device": "cpu", "rotation": {"max_sigma_deg": 1.0}})
    r = OdometryPipeline(ds, loose).run()
    assert r.summary["rotation_prior_pairs"] == FRAMES - 1
    assert all("rotation_prior" in f["flags"] and f["rotation"] == "essential" for f in r.per_frame[1:])


def test_the_written_attitude_changes_are_those_the_search_kept():
    """frames.csv's dpitch / droll (and the 3-D lift of the written poses) take the image's measurement only
    for the genes the search kept (rotation.lock); a gene left out of the lock is searched, and its searched
    value is the one written (it was the image's regardless)."""
    ds = SyntheticDataset(frames=FRAMES)
    runs = {}
    for name, lock in (("all", ["dtheta", "dpitch", "droll"]), ("yaw", ["dtheta"])):
        cfg = config_mod.load_config(None, {"device": "cpu", "rotation": {"max_sigma_deg": 1.0, "lock": lock}})
        runs[name] = OdometryPipeline(ds, cfg).run()
    full, yaw = runs["all"].per_frame[1:], runs["yaw"].per_frame[1:]
    assert all(f["rotation"] == "essential" for f in full + yaw)  # every pair measured, in both runs
    for gene in ("dpitch", "droll"):
        measured = np.array([f[gene] for f in full])
        searched = np.array([f[gene] for f in yaw])
        assert np.all(measured != np.float32(measured))  # the front end's float64 measurement
        assert np.all(searched == np.float32(searched))  # the core's float32 gene
        assert np.all(searched != measured)
    # the yaw was kept in both: the same measurement, the same written yaw changes
    np.testing.assert_array_equal([f["dtheta"] for f in full], [f["dtheta"] for f in yaw])


def test_a_car_reversing_is_written_reversing():
    """The road distance carries the translation's sign: a car reversing at 2 m/s is written going
    backwards. (It was a length: the speed gate refused every searched motion as off it, and each
    fallback took the length forwards, so the car was written driving forwards at 2 m/s.)"""
    n = 10
    ds = SyntheticDataset(frames=n, motions=np.tile([-0.2, 0.0, 0.0], (n - 1, 1)))
    cfg = config_mod.load_config(None, {"device": "cpu", "rotation": {"max_sigma_deg": 1.0}})
    r = OdometryPipeline(ds, cfg).run()
    assert r.summary["road_distance"]
    pairs = r.per_frame[1:]
    assert all(-0.22 < f["road_distance"] < -0.18 for f in pairs)  # measured, and backwards
    assert not any("fallback" in f["flags"] for f in pairs)
    assert all(f["dx"] < -0.15 for f in pairs)
    # 1.68 m of 1.8 backwards; driven forwards at the same speed the road reads 1.73 m (slow pairs read short)
    assert r.poses[-1][0] == pytest.approx(-0.2 * (n - 1), rel=0.08)


@pytest.mark.parametrize("gap,black", [(0.1, 6), (0.9, 7), (2.9, 6)])
def test_a_fallback_after_a_gap_keeps_the_constant_velocity(gap, black):
    """1 m every 0.1 s, with a gap in the times before frame 6 (a dropped frame, a 1 s or a 3 s pause)
    and a black frame at or after it: the fallbacks take the last accepted motion at their own pair's
    interval. The prior kept the interval of the pair before instead (a fallback's): the pair after a
    dropped frame fell back with half the motion, the pairs after a 1 s pause with the whole pause's
    9 m, and a 3 s pause was crossed with one frame's 1 m; each wrote a wrong trajectory."""
    n = 10
    t = np.arange(n) * 0.1
    t[6:] += gap
    m = np.tile([1.0, 0.0, 0.0], (n - 1, 1))
    m[5, 0] = 1.0 + gap / 0.1
    ds = SyntheticDataset(frames=n, motions=m, timestamps=t, black_frames=[black])
    cfg = config_mod.load_config(None, {"device": "cpu", "rotation": {"source": "none"}})
    r = OdometryPipeline(ds, cfg).run()
    for k in (black, black + 1):  # the pairs into and out of the black frame
        f = r.per_frame[k]
        assert "textureless" in f["flags"] and "fallback" in f["flags"], (k, f["flags"])
        assert f["dx"] == pytest.approx(m[k - 1, 0], rel=0.05), (k, f["dx"], m[k - 1, 0])


def test_rotation_gate_follows_the_camera():
    """rotation.max_sigma_deg null: the camera's own (the synthetic road's 0.01), else the real road's
    MAX_SIGMA_DEG_ROAD (KITTI, a folder of road frames); a number in the config wins."""
    from dataclasses import replace

    synth = SyntheticDataset(frames=3).camera
    road = replace(synth, max_sigma_deg=None)
    cfg = config_mod.load_config(None, {})
    assert config_mod.max_sigma_deg(cfg, synth) == 0.01
    assert config_mod.max_sigma_deg(cfg, road) == config_mod.MAX_SIGMA_DEG_ROAD == 0.03
    given = config_mod.load_config(None, {"rotation": {"max_sigma_deg": 0.005}})
    assert config_mod.max_sigma_deg(given, synth) == config_mod.max_sigma_deg(given, road) == 0.005


def test_lateral_model_follows_the_camera():
    """null: the kinematic lateral motion where the dataset knows its car (KITTI's fit, the synthetic
    road's arcs) and the camera projects, the searched one otherwise; "search" and "kinematic" force
    it, and "kinematic" without a lever arm is a typed error; summary.json reports the model."""
    from dataclasses import replace

    from egoga.datasets import IndoorDataset

    synth, floor = SyntheticDataset(frames=3).camera, IndoorDataset(frames=16).camera
    folder_road = replace(synth, lever_arm=None, crab_angle=0.0)
    cfg = config_mod.load_config(None, {})
    assert config_mod.lateral_model(cfg, synth) == (True, 0.0, 0.0)
    assert config_mod.lateral_model(cfg, folder_road) == (False, 0.0, 0.0)
    assert config_mod.lateral_model(cfg, replace(floor, lever_arm=0.3)) == (False, 0.0, 0.0)  # a floor: off
    kitti_like = replace(synth, lever_arm=0.85, crab_angle=0.0007)
    oc = config_mod.core_config(cfg, kitti_like)
    assert oc.nonholonomic and oc.lever_arm == pytest.approx(0.85) and oc.crab_angle == pytest.approx(0.0007)
    search = config_mod.load_config(None, {"odometry": {"lateral": "search"}})
    assert not config_mod.core_config(search, kitti_like).nonholonomic
    given = config_mod.load_config(None, {"odometry": {"lateral": "kinematic", "lever_arm": 1.5, "crab_angle": -0.001}})
    assert config_mod.lateral_model(given, folder_road) == (True, 1.5, -0.001)
    assert config_mod.lateral_model(given, floor) == (True, 1.5, -0.001)  # asked for: on even for a floor
    with pytest.raises(ConfigError, match="needs the vehicle's lever arm"):
        config_mod.lateral_model(config_mod.load_config(None, {"odometry": {"lateral": "kinematic"}}), folder_road)
    r = OdometryPipeline(SyntheticDataset(frames=4), cfg).run()
    assert r.summary["lateral"] == {"model": "kinematic", "lever_arm_m": 0.0, "crab_angle_rad": 0.0,
                                    "from": "the renderer's car (arcs about the vehicle origin)"}
    r = OdometryPipeline(SyntheticDataset(frames=4), given).run()
    assert r.summary["lateral"]["from"] == "config" and r.summary["lateral"]["lever_arm_m"] == 1.5
    r = OdometryPipeline(SyntheticDataset(frames=4), search).run()
    assert r.summary["lateral"] == {"model": "search"}


def test_accel_scale_default_follows_the_camera():
    """null: 0.01 s^2/m for a road camera on a car (KITTI, a folder of road frames), the camera's own
    value where it has one (0 for the synthetic road, whose body does not pitch), 0 for a floor camera;
    an explicit value wins; summary.json and frames.csv report it."""
    from dataclasses import replace

    from egoga.datasets import IndoorDataset

    synth, floor = SyntheticDataset(frames=3).camera, IndoorDataset(frames=16).camera
    road = replace(synth, accel_scale=None)
    cfg = config_mod.load_config(None, {})
    assert config_mod.accel_scale(cfg, road) == config_mod.ACCEL_SCALE_ROAD == 0.01
    assert config_mod.accel_scale(cfg, synth) == 0.0 and config_mod.accel_scale(cfg, floor) == 0.0
    assert config_mod.core_config(cfg, road).accel_scale == pytest.approx(0.01)
    over = config_mod.load_config(None, {"odometry": {"accel_scale": 0.02, "accel_window": 1.0}})
    assert config_mod.accel_scale(over, synth) == 0.02 and config_mod.accel_scale(over, floor) == 0.02
    assert config_mod.core_config(over, synth).accel_window == pytest.approx(1.0)
    r = OdometryPipeline(SyntheticDataset(frames=6), over).run()
    assert r.summary["accel_scale"] == 0.02
    acc = [f["accel"] for f in r.per_frame]
    assert acc[:4] == [0.0] * 4 and all(math.isfinite(a) for a in acc) and acc[5] != 0.0


def test_normalize_intensity_default_follows_the_camera():
    """null: on for a projecting camera (road, auto-exposure), off for a camera looking down at a floor;
    an explicit value wins; the pipeline's summary reports what ran."""
    from egoga.datasets import IndoorDataset

    road, floor = SyntheticDataset(frames=3).camera, IndoorDataset(frames=16).camera
    cfg = config_mod.load_config(None, {})
    assert config_mod.normalize_intensity(cfg, road) is True
    assert config_mod.normalize_intensity(cfg, floor) is False
    assert config_mod.core_config(cfg, road).normalize_intensity is True
    assert config_mod.core_config(cfg, floor).normalize_intensity is False
    for v in (True, False):
        over = config_mod.load_config(None, {"odometry": {"normalize_intensity": v}})
        assert config_mod.normalize_intensity(over, road) is v and config_mod.normalize_intensity(over, floor) is v
    r = OdometryPipeline(SyntheticDataset(frames=3), config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.summary["normalize_intensity"] is True


def test_summary_reports_the_attitude_found(black_run):
    """summary.json's attitude: the nominal mounting, where its pitch came from, and the absolute
    pitch and roll of the searched pairs (nominal + genes), the black frame's fallback pairs left out."""
    ds, _, r, _ = black_run
    a = r.summary["attitude"]
    assert a["height_m"] == ds.camera.height and a["nominal_pitch_rad"] == ds.camera.pitch
    assert a["nominal_roll_rad"] == ds.camera.roll and a["pitch_from"] == "dataset" and a["height_from"] == "dataset"
    searched = [f for f in r.per_frame[1:] if "fallback" not in f["flags"]]
    assert a["pairs"] == len(searched) == FRAMES - 3  # pairs 3->4 and 4->5 fell back
    for key, nominal in (("pitch", ds.camera.pitch), ("roll", ds.camera.roll)):
        v = nominal + np.array([f[key] for f in searched])
        assert a[f"{key}_rad"]["median"] == pytest.approx(np.median(v), abs=1e-12)
        assert a[f"{key}_rad"]["p05"] <= a[f"{key}_rad"]["median"] <= a[f"{key}_rad"]["p95"]
    # the search moved the attitude genes: the reported pitch is not just the nominal
    assert a["pitch_rad"]["p95"] - a["pitch_rad"]["p05"] > 1e-4
    # the synthetic road is rendered at the nominal pitch: the found pitch stays within 0.01 rad of it
    # (the genes' seed half-width is 0.008 rad around a running mean that starts at the nominal)
    assert abs(a["pitch_rad"]["median"] - ds.camera.pitch) < 0.01


def test_summary_attitude_of_a_config_pitch_and_of_a_floor_camera():
    """An explicit camera.pitch is the nominal the summary reports (pitch_from "config"); a floor camera
    has no attitude genes, so its reported attitude is the nominal exactly."""
    from egoga.datasets import IndoorDataset

    ds = SyntheticDataset(frames=3)
    cfg = config_mod.load_config(None, {"device": "cpu", "camera": {"pitch": ds.camera.pitch + 0.004}})
    road = OdometryPipeline(ds, cfg).run().summary
    assert road["road_distance"] is True
    a = road["attitude"]
    assert a["pitch_from"] == "config" and a["nominal_pitch_rad"] == pytest.approx(ds.camera.pitch + 0.004)
    assert a["height_from"] == "dataset" and a["height_m"] == ds.camera.height
    floor = IndoorDataset(motion="straight", frames=4)
    run = OdometryPipeline(floor, config_mod.load_config(None, {"device": "cpu"}, base=floor.config_defaults)).run()
    assert run.summary["road_distance"] is False  # a floor camera has no road ahead
    a = run.summary["attitude"]
    assert a["pairs"] == 3
    assert a["pitch_rad"] == {"median": floor.camera.pitch, "p05": floor.camera.pitch, "p95": floor.camera.pitch}
    assert a["roll_rad"]["median"] == floor.camera.roll


def test_lut_recorded_at_another_frame_rate_seeds_alike():
    """A LUT recorded at twice the camera's frame rate (each entry half the motion, over half the
    interval) seeds the search exactly as the camera's own LUT: the core scales each entry to the pair's
    interval (OdometryConfig::lut_dt, set from the LUT's intervals), and x / 2 * 2 is exact in floats,
    so the two runs are bit-identical. Without the scale they differ."""
    import dataclasses

    ds = SyntheticDataset(frames=6)
    cfg = config_mod.load_config(None, {"device": "cpu"})
    native = OdometryPipeline(ds, cfg)
    r_native = native.run()
    half_lut = dataclasses.replace(native.lut, motions=native.lut.motions / 2, dt=native.lut.dt / 2)
    half = OdometryPipeline(ds, cfg)
    half.lut = half_lut
    np.testing.assert_array_equal(half.run().motions, r_native.motions)
    unscaled = OdometryPipeline(ds, cfg)
    unscaled.lut = dataclasses.replace(half_lut, dt=native.lut.dt)  # the same halves, claimed at the camera's rate
    assert not np.array_equal(unscaled.run().motions, r_native.motions)


# -- pairs the front end cannot measure, measured over their span -----------------------------------

class _SpanTimes:
    """The dataset _Spans reads: its length and timestamps."""

    def __init__(self, timestamps: np.ndarray):
        self.timestamps = timestamps

    def __len__(self):
        return len(self.timestamps)


class _SpanFrames:
    """Frames for pipeline._Spans: 4x4 checkerboards (grey-level std about 20) holding their index in the
    corner (uniform 255: a white frame) at `times`, and a front end that measures a pair (a, b) as
    f(b) - f(a) with f(k) = 0.001 k^2 rad (not linear, so a share of a span differs from the pairs' own),
    and nothing where either frame is white, the pair is in `fail` (a textured pair the front end
    refuses), or its second frame did not come through rotation_pairs (the pipeline's grey matching)."""

    def __init__(self, white: set[int], times, fail: set[int] = frozenset()):
        n = len(times)
        self.dataset = _SpanTimes(np.asarray(times, float))
        self.n = n
        board = np.where(np.indices((4, 4)).sum(0) % 2 == 0, 100, 140).astype(np.uint8)
        self.images = []
        for k in range(n):
            im = np.full((4, 4), 255, np.uint8) if k in white else board.copy()
            im[0, 0] = 255 if k in white else k
            self.images.append(im)
        self.fail = fail
        self.matched: set[int] = set()

    def checked_frame(self, k):
        from types import SimpleNamespace

        return SimpleNamespace(image=self.images[k])

    def scene_moments(self, image):
        return None  # rotation_pairs below takes no moments

    def rotation_pairs(self, images, last):
        seconds = [im.copy() for im in images]  # as grey matching hands over a new array
        self.matched.update(id(im) for im in seconds)
        return list(zip([last[0]] + images[:-1], seconds)), (images[-1], None)

    def precise_estimate(self, a, b, max_pairs=1):
        from egoga.rotation import RotationEstimate

        ia, ib = int(a[0, 0]), int(b[0, 0])
        if ia == 255 or ib == 255 or (ib == ia + 1 and ib in self.fail) or id(b) not in self.matched:
            return None
        if ib > ia + 1:
            self.spans.append((ia, ib, max_pairs))
        f = lambda k: 0.001 * k * k  # noqa: E731
        turn = f(ib) - f(ia)
        return RotationEstimate(turn, 0.5 * turn, 0.0, 100, "essential", distance=float(ib - ia))

    def run(self, chunk: int, max_pairs: int = 5) -> list:
        from egoga.pipeline import _Spans

        self.spans = []
        spans = _Spans(self, self, max_pairs, 2.0, lambda im: float(im.std()))  # 4x4 frames: the whole is the BEV
        out, before = [], None
        for a in range(0, self.n, chunk):
            images = self.images[a:a + chunk]
            pairs, _ = self.rotation_pairs(images, (before, None))
            rots = [None if k == 0 else self.precise_estimate(*pairs[k - a]) for k in range(a, a + len(images))]
            out += spans.fill(a, images, before, rots)
            before = images[-1]
        return out


def test_a_run_of_pairs_the_front_end_cannot_measure_is_measured_over_its_span():
    """pipeline._Spans on 49 frames at 10 Hz, frame 10 a dropped frame's interval (0.2 s) later than 9: white
    frames 5-6 (pairs 5-7), 10 (pairs 10-11: 2/3 and 1/3 of the span), 14-17 (pairs 14-18: span_pairs = 5,
    the most) and 47 (pairs 47-48, up to the last frame) are measured from the frame before them to the
    frame after them and shared by time. Left to the core: white frames 22-26 (six pairs, over
    span_pairs), frame 0 (no frame before it), pairs 31-32, which the front end refuses on textured frames
    (the BEV search measures those), and a white last frame (a stretch to the end). Every chunking gives
    the same estimates, a stretch across a chunk's end included, and measures each span once."""
    times = np.arange(49) * 0.1
    times[10:] += 0.1
    white = {0, 5, 6, 10, 14, 15, 16, 17, 22, 23, 24, 25, 26, 47}
    f = lambda k: 0.001 * k * k  # noqa: E731
    frames = _SpanFrames(white, times, fail={31, 32})
    ref = frames.run(chunk=32)
    spans = [(4, 7, 3), (9, 11, 2), (13, 18, 5), (46, 48, 2)]
    assert frames.spans == spans
    expected = {j: (a, b) for a, b, _ in spans for j in range(a + 1, b + 1)}
    for k in range(1, 49):
        e = ref[k]
        if k in expected:
            a, b = expected[k]
            part = (times[k] - times[k - 1]) / (times[b] - times[a])
            assert e is not None and e.span == b - a, k
            assert e.dtheta == pytest.approx(part * (f(b) - f(a)), rel=1e-12), k
            assert e.dpitch == pytest.approx(0.5 * part * (f(b) - f(a)), rel=1e-12), k
            assert e.distance == pytest.approx(part * (b - a)), k
        elif k in (1, 31, 32) or 22 <= k <= 27:
            assert e is None, k
        else:
            assert e is not None and e.span == 1 and e.dtheta == pytest.approx(f(k) - f(k - 1)), k
    assert [round((times[k] - times[k - 1]) / 0.3, 12) for k in (10, 11)] == [round(2 / 3, 12), round(1 / 3, 12)]
    # the shares compose to the whole span's measurement
    for a, b, _ in spans:
        assert sum(ref[k].dtheta for k in range(a + 1, b + 1)) == pytest.approx(f(b) - f(a), rel=1e-12)
    for chunk in (1, 2, 3, 5, 6, 7, 11, 17):
        got = frames.run(chunk=chunk)
        assert got == ref and frames.spans == spans, chunk
    # off: the front end's own estimates, as they came
    off = frames.run(chunk=32, max_pairs=1)
    assert [e is None for e in off] == [k in (0, 31, 32) or k in white or k - 1 in white for k in range(49)]
    # a white last frame: the stretch runs to the end, and nothing is measured over it
    end = _SpanFrames({48}, times)
    assert end.run(chunk=7)[48] is None and end.spans == []


def test_the_front_end_gets_no_pair_of_a_frame_without_texture():
    """rotation_pairs hands a pair to the front end without its first frame (so it measures nothing there,
    as for the first pair) where either frame has no texture at the front end's scale: white, or sensor
    noise alone (246 +- 3 grey levels, whose whole-image std of 3 is over min_texture_std; two such KITTI-
    sized frames of independent noise gave the front end 61 essential inliers and a yaw of 0.09 deg at a
    sigma of 0.007 deg, a confident measurement of nothing). A frame white but for its textured top rows
    keeps its pairs: the front end tracks its sky. Across chunks (`last`) the same."""
    from egoga import _core
    from egoga.datasets import open_dataset
    from egoga.rotation import coarse_texture_std

    ds = open_dataset("synthetic", max_frames=6)
    pipe = OdometryPipeline(ds, {"device": "cpu"})
    img = [ds[i].image for i in range(6)]
    rng = np.random.default_rng(0)
    noise = [np.clip(np.rint(246 + 3 * rng.standard_normal(img[0].shape)), 0, 255).astype(np.uint8) for _ in range(2)]
    sky = np.full_like(img[0], 255)
    sky[:60] = img[4][:60]
    frames = [img[0], img[1], noise[0], noise[1], img[3], np.full_like(img[0], 255), img[5], sky, img[2]]
    assert _core.grey_moments(noise[0])[1] > 2.9 and coarse_texture_std(noise[0]) < 1.0
    assert coarse_texture_std(sky) > 20 and coarse_texture_std(img[0]) > 10
    pairs, _ = pipe.rotation_pairs(frames)
    first = [a is not None for a, _ in pairs]
    assert first == [False, True, False, False, False, False, False, True, True]
    assert all(b is frames[k] or a is not None for k, (a, b) in enumerate(pairs))  # no first frame: b as it is
    head, mid = pipe.rotation_pairs(frames[:3])
    tail, _ = pipe.rotation_pairs(frames[3:], mid)
    assert [a is not None for a, _ in head + tail] == first
    for (a, b), (c, d) in zip(pairs, head + tail):
        assert (a is None) == (c is None) and np.array_equal(b, d)


def test_a_share_of_a_span_divides_its_rotation_and_distance():
    from egoga.rotation import RotationEstimate

    e = RotationEstimate(0.3, 0.06, -0.03, 200, "essential", (1e-4, 1e-4, 1e-4), distance=2.4)
    s = e.share(0.25, 3)
    assert (s.dtheta, s.dpitch, s.droll, s.distance, s.span) == pytest.approx((0.075, 0.015, -0.0075, 0.6, 3))
    assert (s.model, s.inliers, s.sigma) == (e.model, e.inliers, e.sigma)
    assert s.share(0.5, 2).span == 6
    for bad in ((0.5, 0), (0.0, 2), (1.5, 2), (math.nan, 2)):
        with pytest.raises(ValueError, match="a share is a fraction"):
            e.share(*bad)


def test_a_dataset_that_refills_one_buffer_or_hands_over_fortran_frames_gives_the_poses_of_fresh_ones():
    """A user's dataset whose __getitem__ refills one buffer for every frame (the run keeps a chunk's frames
    while it decodes the next: with the buffer kept, every frame read as the last one decoded, and the run
    as a standstill, unflagged), or hands over Fortran-ordered or RGB frames."""
    from egoga.datasets import open_dataset
    from egoga.datasets.base import Dataset, Frame
    from egoga.errors import FrameError

    src = open_dataset("synthetic", max_frames=12)

    class Refilled(Dataset):
        def __init__(self, layout):
            self.camera, self.timestamps, self.name, self.sequence = src.camera, src.timestamps, "mine", "mine"
            self.layout = layout
            self.buf = np.empty_like(src[0].image)

        def __getitem__(self, i):
            if self.layout == "fortran":
                return Frame(np.asfortranarray(src[i].image), src.timestamps[i], f"f{i}.png")
            if self.layout == "rgb":
                return Frame(np.repeat(src[i].image[:, :, None], 3, axis=2), src.timestamps[i], f"f{i}.png")
            self.buf[:] = src[i].image
            return Frame(self.buf, src.timestamps[i], f"f{i}.png")

    cfg = config_mod.load_config(None, {"device": "cpu", "ga": {"seed": 0}}, base=src.config_defaults)
    lut = OdometryPipeline(src, cfg).build_lut()
    fresh = OdometryPipeline(src, cfg, chunk=5)
    fresh.lut = lut
    ref = fresh.run().poses
    assert ref[-1, 0] > 3.0  # the road moves
    for layout in ("refilled", "fortran"):
        pipe = OdometryPipeline(Refilled(layout), cfg, chunk=5)
        pipe.lut = lut
        np.testing.assert_array_equal(pipe.run().poses, ref, err_msg=layout)
    with pytest.raises(FrameError, match=r"f0.png: frame is \d+x\d+x3 uint8 \(width x height x channels\)"):
        OdometryPipeline(Refilled("rgb"), cfg).checked_frame(0)


def test_a_scene_mask_in_a_config_file_is_its_folders_and_feeds_back(tmp_path, monkeypatch):
    """camera.scene_mask in a config file names a file beside it, wherever egoga runs from; config.json names it
    by its absolute path and summary.json by its content's sha256 too, and the written config fed back runs the
    same poses."""
    import cv2

    from egoga.datasets import open_dataset

    src = open_dataset("synthetic", max_frames=6)
    (tmp_path / "conf").mkdir()
    scene = np.full((src.camera.height_px, src.camera.width), 255, np.uint8)
    scene[-25:, 150:470] = 0
    cv2.imwrite(str(tmp_path / "conf" / "mask.png"), scene)
    (tmp_path / "conf" / "run.toml").write_text('device = "cpu"\n[camera]\nscene_mask = "mask.png"\n')
    monkeypatch.chdir(tmp_path)
    cfg = config_mod.load_config(tmp_path / "conf" / "run.toml", base=src.config_defaults)
    assert cfg["camera"]["scene_mask"] == str((tmp_path / "conf" / "mask.png").resolve())
    r = OdometryPipeline(src, cfg, out_dir=tmp_path / "run", plot=False).run()
    written = json.loads((tmp_path / "run" / "config.json").read_text())
    assert written["camera"]["scene_mask"] == cfg["camera"]["scene_mask"]
    assert written["resolved_camera"]["scene_mask"] == cfg["camera"]["scene_mask"]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    import hashlib

    assert summary["scene_mask_sha256"] == hashlib.sha256((tmp_path / "conf" / "mask.png").read_bytes()).hexdigest()
    back = config_mod.load_config(tmp_path / "run" / "config.json")
    again = OdometryPipeline(src, back, plot=False).run()
    np.testing.assert_array_equal(again.poses, r.poses)
    unmasked = OdometryPipeline(src, config_mod.load_config(None, {"device": "cpu"}, base=src.config_defaults),
                                plot=False).run()
    assert not np.array_equal(unmasked.poses, r.poses)  # the mask took part
