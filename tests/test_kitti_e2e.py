"""KITTI sequence 06 (the shared 51-frame subset) end to end through the ``egoga`` command line.

Skipped when ../shared/data/kitti (or $EGOGA_KITTI_ROOT) is absent.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import block_ahead, load_benchmark
from egoga import config as config_mod
from egoga import formats, trajectory
from egoga.calibration import kitti_axes_pitch, kitti_height, read_axes_table
from egoga.cli import app
from egoga.datasets.base import CameraSpec

pytestmark = pytest.mark.kitti

N = 51  # frames of the shared 06 subset


@pytest.fixture(scope="module")
def run06(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("kitti06") / "out"
    res = CliRunner().invoke(app, ["run", "--dataset", "kitti", "--root", str(kitti_root), "--sequence", "06",
                                   "--out", str(out), "--no-plot", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    return out, res


def test_exit_and_files(run06):
    out, res = run06
    names = sorted(p.name for p in out.iterdir())
    assert names == ["06_frames.csv", "06_poses.csv", "06_poses_kitti.txt", "06_poses_tum.txt", "config.json",
                     "summary.json"]  # and no leftover temporary folder
    assert "pairs/s" in res.stdout


def test_the_summary_holds_the_frames_own_pitch(run06):
    """summary.json's attitude holds the camera's pitch as the frames' direction of travel shows it, a check of
    the nominal one (06: 0.0246 against 0.0185 from the other sequences' poses), over every measured pair."""
    a = json.loads((run06[0] / "summary.json").read_text())["attitude"]
    assert a["frames_pitch_pairs"] >= 40
    assert abs(a["frames_pitch_rad"] - a["nominal_pitch_rad"]) < 0.012


def test_kitti_file(run06):
    out, _ = run06
    lines = (out / "06_poses_kitti.txt").read_text().splitlines()
    assert len(lines) == N  # one line per input frame
    rows = np.array([[float(v) for v in line.split()] for line in lines])
    assert rows.shape == (N, 12) and np.all(np.isfinite(rows))
    T = formats.read_kitti_poses(out / "06_poses_kitti.txt")
    assert T.shape == (N, 3, 4)
    assert np.array_equal(T[0], np.eye(4)[:3])  # exactly identity, as KITTI files require
    # every pose is a rotation (orthonormal to rounding of a few float ops)
    R = T[:, :, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (N, 3, 3)), atol=1e-12)


def test_tum_and_csv_match_kitti(run06):
    out, _ = run06
    T = formats.read_kitti_poses(out / "06_poses_kitti.txt")
    tum_lines = (out / "06_poses_tum.txt").read_text().splitlines()
    assert len(tum_lines) == N and all(len(line.split()) == 8 for line in tum_lines)
    t_tum, T_tum = formats.read_tum(out / "06_poses_tum.txt")
    # quaternion <-> matrix round trip: a few ulps of 1
    np.testing.assert_allclose(T_tum, T, atol=1e-12)

    assert (out / "06_poses.csv").read_text().splitlines()[0] == "frame,timestamp,x,y,yaw"
    frames, t_csv, poses = formats.read_csv(out / "06_poses.csv")
    assert len(frames) == N and list(frames) == list(range(N))
    assert np.array_equal(t_csv, t_tum)
    # The KITTI poses are the CSV's planar motions lifted by the attitude changes of 06_frames.csv,
    # through the run's mounting.
    cfg = json.loads((out / "config.json").read_text())
    cam = CameraSpec(**cfg["resolved_camera"])
    T_vc = config_mod.T_vehicle_camera(cam)
    rows = _frames_table(out)
    motions = trajectory.relative_motions(poses)
    # The measured rotations are re-expressed in the ground truth's axes (output.axes_pitch, KITTI's
    # from the other sequences' axes records).
    a = config_mod.axes_pitch(cfg, cam)
    assert a == pytest.approx(kitti_axes_pitch("06")[0]) and a < -0.006
    measured = np.array([m != "" for m in _frames_column(out, "rotation")[1:]])
    assert measured.sum() >= 0.9 * (N - 1)
    lifted = trajectory.lift_to_kitti(motions, rows["dpitch"][1:], rows["droll"][1:], T_vc,
                                      roll_leak_per_m=cfg["output"]["roll_leak_per_m"],
                                      axes_pitch=np.where(measured, a, 0.0))
    assert cfg["output"]["roll_leak_per_m"] == config_mod.ROLL_LEAK_PER_M > 0
    np.testing.assert_allclose(lifted, T, atol=1e-9)
    in_image_axes = trajectory.lift_to_kitti(motions, rows["dpitch"][1:], rows["droll"][1:], T_vc,
                                             roll_leak_per_m=cfg["output"]["roll_leak_per_m"])
    assert np.abs(in_image_axes - T).max() > 1e-5
    # The lift climbs and banks: the written camera poses are not those of a flat trajectory.
    assert np.abs(trajectory.vehicle_to_kitti(poses, T_vc) - T).max() > 1e-4


def _frames_column(out, name: str) -> list[str]:
    lines = (out / "06_frames.csv").read_text().splitlines()
    i = lines[0].split(",").index(name)
    return [line.split(",")[i] for line in lines[1:]]


def _frames_table(out) -> dict:
    lines = (out / "06_frames.csv").read_text().splitlines()
    header = lines[0].split(",")
    cols = {h: [] for h in header}
    for line in lines[1:]:
        for h, v in zip(header, line.split(",")):
            cols[h].append(v)
    names = ("dx", "dy", "dtheta", "pitch", "roll", "dpitch", "droll")
    return {h: np.array([float(x) for x in cols[h]]) for h in names}


def test_timestamps_are_the_sequence_times(run06, kitti_root):
    out, _ = run06
    t_ref = formats.read_times(kitti_root / "sequences" / "06" / "times.txt")[:N]
    _, t_csv, _ = formats.read_csv(out / "06_poses.csv")
    assert np.array_equal(t_csv, t_ref)


def test_config_feeds_back(run06):
    out, _ = run06
    cfg = config_mod.load_config(out / "config.json")
    written = json.loads((out / "config.json").read_text())
    assert written["device"] == "cpu"
    assert cfg["device"] == "cpu"
    # the dataset's calibration became explicit camera values
    assert cfg["camera"]["height"] == pytest.approx(kitti_height("06")[0])  # calibrated on 00, 01, 07
    assert 0.015 < cfg["camera"]["pitch"] < 0.022
    assert cfg["bev"]["mode"] == "project"
    assert cfg["ga"] == written["ga"] and cfg["bev"] == written["bev"]


def test_config_rerun_reproduces_poses(run06, kitti_root, tmp_path):
    """--config with the written config.json (pitch now explicit) reproduces the run exactly, and a config
    that differs from it takes effect.

    The estimator is causal, so the first 6 frames of a rerun equal the first 6 poses of the full run.
    """
    out, _ = run06
    out2 = tmp_path / "again"
    res = CliRunner().invoke(app, ["run", "--dataset", "kitti", "--root", str(kitti_root), "--sequence", "06",
                                   "-n", "6", "--config", str(out / "config.json"), "--out", str(out2),
                                   "--no-plot"])
    assert res.exit_code == 0, res.output
    _, _, p_full = formats.read_csv(out / "06_poses.csv")
    _, _, p_again = formats.read_csv(out2 / "06_poses.csv")
    assert len(p_again) == 6
    assert np.array_equal(p_again, p_full[:6])
    # the rerun ran the file's config, not the defaults: its resolved config is the first run's (run
    # without --config it would record device "auto", not the file's "cpu")
    first = json.loads((out / "config.json").read_text())
    assert json.loads((out2 / "config.json").read_text()) == first
    # and a setting of the file away from the defaults takes effect: another GA seed, another search
    other = tmp_path / "other.json"
    other.write_text(json.dumps(dict(first, ga=dict(first["ga"], seed=first["ga"]["seed"] + 1))))
    out3 = tmp_path / "other"
    res = CliRunner().invoke(app, ["run", "--dataset", "kitti", "--root", str(kitti_root), "--sequence", "06",
                                   "-n", "3", "--config", str(other), "--out", str(out3), "--no-plot"])
    assert res.exit_code == 0, res.output
    assert json.loads((out3 / "config.json").read_text())["ga"]["seed"] == first["ga"]["seed"] + 1
    _, _, p_other = formats.read_csv(out3 / "06_poses.csv")
    assert not np.array_equal(p_other, p_full[:3]), p_other


def test_summary(run06):
    out, _ = run06
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == N and s["pairs"] == N - 1
    assert s["seconds"] > 0 and s["pairs_per_s"] > 0
    assert s["device"] == "cpu"
    assert s["lut_size"] == 64 and len(s["lut_sources"]) >= 1
    # the rotation comes from the image on these frames (every pair passes the sigma gate today)
    assert s["rotation_source"] == "image" and s["rotation_prior_pairs"] >= 0.9 * (N - 1)
    assert s["rotation_seconds"] > 0
    assert not any(src.endswith("06.txt") for src in s["lut_sources"])  # leave-one-out
    e = s["per_frame_error"]
    assert e["frames"] == N - 1
    # 06 moves ~1.2 m/frame; today the forward error is ~0.10 m mean. 0.25 m is 2.5x that and still
    # far below a gross failure (e.g. 0.6 m error for a 1.8 m/frame estimate).
    assert e["dx_mean_abs_m"] < 0.25
    # the lateral motion from the car's kinematics, fitted on the other sequences' poses: 3 mm a pair on
    # all 51 frames (the searched dy: 10 mm); 0.008 m bounds it well under the searched one
    assert s["lateral"]["model"] == "kinematic" and s["lateral"]["from"] == "other sequences' poses"
    assert 0.8 < s["lateral"]["lever_arm_m"] < 0.9
    assert e["dy_mean_abs_m"] < 0.008, e
    assert e["dtheta_mean_abs_deg"] < 0.5  # today 0.09 deg
    # the written poses are in the ground truth's axes, pitched as the other subsets' records say, and
    # the run's own record is the shipped table's 06 row (the same default run)
    ax = s["axes"]
    assert ax["pitch_rad"] == pytest.approx(kitti_axes_pitch("06")[0], abs=1e-12)
    assert ax["from"] == "egoga's runs on other sequences (00, 01, 07)"
    row = {r.sequence: r for r in read_axes_table()}["06"]
    assert ax["calibration"]["pairs"] == row.pairs
    assert ax["calibration"]["yaw_sq"] == pytest.approx(row.yaw_sq, rel=0.05, abs=1e-6)
    k = s["kitti"]
    assert s["path_length_m"] == pytest.approx(60, abs=5)
    assert k["lengths"] == [10, 20, 30, 40, 50]  # short segments: the subset is ~60 m long
    assert k["segments"] > 0
    assert math.isfinite(k["t_err_pct"]) and 0 < k["t_err_pct"] < 20  # today 3.6 %
    assert math.isfinite(k["r_err_deg_per_100m"]) and k["r_err_deg_per_100m"] > 0
    a = s["ate"]
    assert 0 < a["rmse_m"] < 3.0  # today 0.38 m over 60 m
    assert a["path_length_m"] == pytest.approx(s["path_length_m"])


def test_frames_csv(run06):
    out, _ = run06
    lines = (out / "06_frames.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:5] == ["frame", "timestamp", "dx", "dy", "dtheta"] and "flags" in header
    assert len(lines) == N + 1
    assert lines[1].split(",")[header.index("flags")] == "first"
    # The attitude of every frame relative to the nominal mounting (plane genes): small, not all zero.
    rows = _frames_table(out)
    for name in ("pitch", "dpitch"):
        assert np.all(np.abs(rows[name]) < 0.05) and np.any(rows[name] != 0.0), name
    # which pairs kept the image's rotation, and their flag
    col = [line.split(",") for line in lines[1:]]
    model = [c[header.index("rotation")] for c in col]
    flags = [c[header.index("flags")] for c in col]
    assert model[0] == "" and all(m in ("", "essential", "rotation") for m in model)
    assert all((m != "") == ("rotation_prior" in f) for m, f in zip(model[1:], flags[1:]))


def test_lut_build_and_use(kitti_root, tmp_path):
    lut_path = tmp_path / "x.csv"
    runner = CliRunner()
    res = runner.invoke(app, ["lut", "build", "--root", str(kitti_root), "--exclude", "06", "--alpha", "4",
                              "--out", str(lut_path)])
    assert res.exit_code == 0, res.output
    from egoga.lut import load_lut

    table = load_lut(lut_path)
    assert len(table) == 16 and table.alpha == 4
    assert not any(src.endswith("06.txt") for src in table.source)
    assert np.all(np.isfinite(table.motions))
    assert np.all(table.motions[:, 0] >= -0.5)  # KITTI drives forward: no representative backs up

    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "--dataset", "kitti", "--root", str(kitti_root), "--sequence", "06",
                              "-n", "6", "--lut", str(lut_path), "--out", str(out), "--no-plot",
                              "--device", "cpu"])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["lut_size"] == 16 and s["frames"] == 6
    assert json.loads((out / "config.json").read_text())["lut"]["path"] == str(lut_path)
    assert len((out / "06_poses_kitti.txt").read_text().splitlines()) == 6


def test_lut_build_gives_the_runs_own_table(kitti_root, tmp_path):
    """`egoga lut build --exclude 06` with its defaults is the LUT `egoga run` builds for 06: the same
    poses, mounting pitch, camera height (the effective one for 06) and k-means seed, bit for bit."""
    from egoga.datasets import open_dataset
    from egoga.lut import load_lut
    from egoga.pipeline import OdometryPipeline

    lut_path = tmp_path / "lut06.csv"
    res = CliRunner().invoke(app, ["lut", "build", "--root", str(kitti_root), "--exclude", "06",
                                   "--out", str(lut_path)])
    assert res.exit_code == 0, res.output
    ds = open_dataset("kitti", root=kitti_root, sequence="06")
    own = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).build_lut()
    np.testing.assert_array_equal(load_lut(lut_path).motions, own.motions)


def test_rotation_threads_do_not_change_the_result(kitti_root, monkeypatch):
    """The front end's pairs spread over threads (rotation.workers), in chunks of 5 frames (pairs across
    chunk boundaries), give the one-thread, one-chunk run bit for bit."""
    import threading

    from egoga import config as config_mod
    from egoga import rotation
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    # the setting reaches the pool, and the pairs were estimated on more than one thread
    pools, threads = [], []
    pair_threads, precise = rotation.pair_threads, rotation.ImageRotation.precise_estimate

    def counted_pool(workers):
        pools.append(workers)
        threads.append(set())
        return pair_threads(workers)

    def traced(self, *args, **kwargs):
        threads[-1].add(threading.get_ident())
        return precise(self, *args, **kwargs)

    monkeypatch.setattr(rotation, "pair_threads", counted_pool)
    monkeypatch.setattr(rotation.ImageRotation, "precise_estimate", traced)
    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=12)
    runs = [OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu", "rotation": {"workers": w}}),
                             chunk=c).run() for w, c in ((1, 32), (3, 5))]
    assert pools == [1, 3] and len(threads[0]) == 1 and len(threads[1]) > 1, (pools, threads)
    assert runs[0].summary["rotation_prior_pairs"] >= 10
    assert runs[0].summary["rotation_prior_pairs"] == runs[1].summary["rotation_prior_pairs"]
    np.testing.assert_array_equal(runs[0].poses, runs[1].poses)
    np.testing.assert_array_equal(runs[0].T_cam0_cam, runs[1].T_cam0_cam)


def test_normalized_run_survives_exposure_jitter(kitti_root):
    """A +-20 % per-frame gain (egoga.disturb, seeded) on 20 pairs of 06: with the default photometric
    normalisation the forward error stays at the clean run's (measured x1.06, no fallback); on raw grey
    levels the same frames cost x2.5 and 4 pairs fall back, so the disturbance is a real one. The camera
    height is pinned at KITTI's documented 1.65 m: 06's own scale is right there, and the calibrated
    height (2 % higher on 06) would add the same 2 % forward bias to every run compared."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=21)

    def run(normalize, gain):
        cfg = config_mod.load_config(None, {"device": "cpu", "odometry": {"normalize_intensity": normalize},
                                            "disturb": {"gain_jitter": gain}, "camera": {"height": 1.65}})
        s = OdometryPipeline(ds, cfg).run().summary
        return s["per_frame_error"]["dx_mean_abs_m"], s["flagged_pairs"]["fallback"]

    clean, _ = run(True, 0.0)
    jitter, fallbacks = run(True, 0.2)
    assert jitter < 1.3 * clean and fallbacks == 0, (jitter, clean, fallbacks)
    raw_clean, _ = run(False, 0.0)
    raw_jitter, _ = run(False, 0.2)
    assert raw_jitter > 1.8 * raw_clean, (raw_jitter, raw_clean)


def _stopped_07(kitti_root, order, patch_px: int = 0, patch_frames=()):
    """KITTI 07's frames in `order` (a frame seen again and again: the car at rest), each with fresh
    sensor noise of 2 grey levels, as a standing camera gives, and the ground truth to match. In the
    run's frames `patch_frames` a textured block (frame 40's road ahead, 250 x 80 px) rises in the road
    ahead by `patch_px` rows a frame: a car in front pulling away."""
    from egoga.datasets import open_dataset
    from egoga.datasets.base import Dataset, Frame

    src = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=max(max(order) + 1, 41))
    block = src[40].image[250:330, 490:740]
    first = min(patch_frames, default=0)

    class Stopped(Dataset):
        name, sequence, camera = "kitti", "07", src.camera

        def __init__(self):
            self.timestamps = np.arange(len(order)) * 0.1
            self.gt_T_world_cam = src.gt_T_world_cam[order]

        def __len__(self):
            return len(order)

        def __getitem__(self, i):
            shape = (src.camera.height_px, src.camera.width)
            img = src[order[i]].image.astype(float)
            if i in patch_frames:
                top = 290 - patch_px * (i - first)
                img[top:top + 80, 490:740] = block
            img += np.random.default_rng(i).normal(0.0, 2.0, shape)
            return Frame(image=np.clip(np.rint(img), 0, 255).astype(np.uint8), timestamp=float(self.timestamps[i]))

        def lut_source(self, T_vehicle_camera):
            return src.lut_source(T_vehicle_camera)

    return Stopped()


def test_a_stop_reads_as_no_motion_and_the_drive_resumes(kitti_root):
    """The car stops: 07's frame 15 seen 6 times, between frames 0-15 and 16-25 of the drive. Every pair of
    the stop comes out at rest (the image shows a pure rotation: flag stationary), no pair falls back,
    and the first pair after it (frame 15 -> 16, 0.2 m) is found again rather than taken from the
    constant-velocity prior of the stop (zero).

    Measured here: the first pair after it 0.188 m against the truth's 0.214 m (the prior of the stop
    would give 0); the moving pairs within 0.055 m. Before the stationary rule, the search alone gave at
    most 3.4 mm forward during the stop."""
    from egoga.pipeline import OdometryPipeline

    order = list(range(16)) + [15] * 5 + list(range(16, 26))
    r = OdometryPipeline(_stopped_07(kitti_root, order), config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.summary["flagged_pairs"]["fallback"] == 0, r.summary["flagged_pairs"]
    stop = r.motions[15:20]  # motions into frames 16..20 of the run: frame 15 against itself
    np.testing.assert_array_equal(stop[:, :2], 0.0)
    assert np.degrees(np.abs(stop[:, 2])).max() < 0.01, stop
    assert all("stationary" in r.per_frame[k]["flags"] for k in range(16, 21)) and r.summary["stationary_pairs"] == 5
    gt = trajectory.relative_motions(r.gt_poses)
    assert gt[20, 0] > 0.15  # the drive resumes: frame 15 -> 16 of the sequence
    assert abs(r.motions[20, 0] - gt[20, 0]) < 0.05, (r.motions[20], gt[20])
    moving = [k for k in range(len(order) - 1) if not 15 <= k < 20]
    assert np.abs(r.motions[moving, 0] - gt[moving, 0]).max() < 0.08


def test_a_stop_behind_a_car_pulling_away_stays_at_rest(kitti_root):
    """07 stopped for 20 pairs at frame 15 while a textured block rises in the road ahead by 3 px a frame
    (a car in front pulling away). On the BEV it moves as the road would if the car reversed, and the
    search follows it: with rotation.standstill off the stop drifts back by 0.18 m (0.22 m at 5 px a
    frame; 0.76 m when the block already stands in the stop's first frame and rises over 30 pairs).
    The image's tracks still fit one pure rotation (the block is a minority of them), so every pair of
    the stop is taken at rest: exactly no translation."""
    from egoga.pipeline import OdometryPipeline

    order = list(range(16)) + [15] * 20 + list(range(16, 26))
    ds = _stopped_07(kitti_root, order, patch_px=3, patch_frames=range(17, 35))
    r = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).run()
    np.testing.assert_array_equal(r.motions[15:35, :2], 0.0)
    assert r.summary["stationary_pairs"] == 20 and r.summary["flagged_pairs"]["fallback"] == 0
    off = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu", "rotation": {"standstill": False}})).run()
    assert off.summary["stationary_pairs"] == 0
    assert off.motions[15:35, 0].sum() < -0.1, off.motions[15:35, 0]  # the lure is real


def test_a_car_ahead_at_the_vehicles_speed_does_not_pull_the_motion_to_zero(kitti_root):
    """06 with a block of its own road texture standing at the same image place in every frame, the size a
    car's rear covers below the horizon 10 m ahead (rows 190-291, 130 px wide): something that moves with
    the camera, in the corridor. On the BEV it holds still, and the search reads zero motion (t_err 100 %
    with rotation.road_distance off). The tracks that start on the road around it still give each pair
    its length (ImageRotation.road_distance), which the speed gate measures the search against from the
    first pair on. Measured: 5.2 %; clean 06 2.4 %."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("kitti", root=kitti_root, sequence="06")
    ahead = block_ahead(src)
    r = OdometryPipeline(ahead, config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.summary["kitti"]["t_err_pct"] < 15.0, r.summary["kitti"]
    assert r.summary["road_distance"] is True
    d = np.array([f["road_distance"] for f in r.per_frame[1:]])
    assert np.isfinite(d).mean() > 0.8
    no_road = config_mod.load_config(None, {"device": "cpu", "rotation": {"road_distance": False}})
    off = OdometryPipeline(ahead, no_road).run()
    assert off.summary["kitti"]["t_err_pct"] > 50.0, off.summary["kitti"]
    assert off.summary["road_distance"] is False
    assert all(math.isnan(f["road_distance"]) for f in off.per_frame[1:])


def test_junction_turns_keep_their_corridor(kitti_root):
    """07 turns at two junctions at 4-5 m/s (radius 6-10 m). There the path leaves the BEV within a few
    metres, and the BEV ahead lies across the junction: the far kerb, parked cars, a truck. They stand
    above the road and move faster than it on the BEV, so over the whole BEV (the rule for a wide bend,
    ga.corridor_tight_radius 0) the forward motion of the 47 pairs turning tighter than 12 m reads long:
    +6.3 % at GA seed 0 (+3.7 to +7.0 % over seeds 0-3). Kept to the path's own sliver (the default, on
    the car's kinematic arc) it reads -1.8 % (-4.0 to +1.1 %), and the run's t_err is lower: 1.37 against
    1.67 % (1.03-1.60 against 1.58-2.32)."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("kitti", root=kitti_root, sequence="07")
    ratios, t_err = {}, {}
    for radius in (None, 0.0):
        over = {"device": "cpu"} if radius is None else {"device": "cpu", "ga": {"corridor_tight_radius": radius}}
        run = OdometryPipeline(src, config_mod.load_config(None, over)).run()
        assert run.config["ga"]["corridor_tight_radius"] == (12.0 if radius is None else radius)
        f = run.per_frame[1:]
        dx, gt, turn = (np.array([x[k] for x in f]) for k in ("dx", "gt_dx", "gt_dtheta"))
        tight = (gt > 0.2) & (12.0 * np.abs(turn) > gt)
        assert tight.sum() >= 40
        ratios[radius] = dx[tight].sum() / gt[tight].sum()
        t_err[radius] = run.summary["kitti"]["t_err_pct"]
    assert ratios[0.0] > 1.03 and abs(ratios[None] - 1.0) < 0.05, ratios
    assert ratios[0.0] - ratios[None] > 0.05, ratios  # 0.059-0.098 over seeds 0-3
    assert t_err[None] < t_err[0.0] - 0.1, t_err


def test_road_distance_follows_the_ground_truth(kitti_root):
    """ImageRotation.road_distance on 06 and 01 (the camera heights of the default run): per pair, the
    translation's length over the ground truth's. Measured: median 1.07 / 0.99 (06's road lies farther
    below the camera than the other subsets', "The speed gate, and the two limits measured again"), 5-95 %
    within 0.85-1.13, finite on 50 / 34 of 50 pairs."""
    from egoga.datasets import open_dataset
    from egoga.rotation import ImageRotation

    for seq, lo, hi in (("06", 1.0, 1.12), ("01", 0.93, 1.05)):
        ds = open_dataset("kitti", root=kitti_root, sequence=seq)
        cam = config_mod.resolve_camera(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
        fe = ImageRotation.for_camera(cam, config_mod.T_vehicle_camera(cam), road_distance=True)
        G = trajectory.to_homogeneous(ds.gt_T_world_cam)
        ratio = []
        for k in range(len(ds) - 1):
            e = fe.estimate(ds[k].image, ds[k + 1].image)
            if e is not None:
                ratio.append(e.distance / np.linalg.norm((np.linalg.inv(G[k]) @ G[k + 1])[:3, 3]))
        ratio = np.array(ratio)
        ok = np.isfinite(ratio)
        assert ok.sum() >= 30, (seq, ok.sum())
        assert lo < np.median(ratio[ok]) < hi, (seq, np.median(ratio[ok]))


def test_a_sequence_alone_runs_on_kittis_mounting_pitch_and_the_built_in_motions(kitti_root, tmp_path):
    """ROOT holding one sequence and its own poses only (no other sequence for the leave-one-out pitch
    and LUT): the run warns twice, takes KITTI's mounting pitch rather than a level camera and seeds
    its LUT from the built-in road motions without the sequence's own, reports both in summary.json,
    and stays accurate. 06, 21 frames, mean forward error: measured 0.0234 m (0.0106 m at the documented
    camera height 1.65 m: the height calibrated on the other subsets makes 06 2 % long, 0.024 m a
    pair), against 0.160 m without any LUT (the search cannot reach a car already at 12 m/s from a zero
    prior) and 0.076 m on a level camera. The height needs no other sequence in ROOT: it comes from the
    package's scale records."""
    from egoga.datasets import open_dataset
    from egoga.datasets.kitti import KITTI_MOUNTING_PITCH
    from egoga.pipeline import OdometryPipeline

    (tmp_path / "sequences").mkdir()
    (tmp_path / "poses").mkdir()
    (tmp_path / "sequences" / "06").symlink_to(kitti_root / "sequences" / "06", target_is_directory=True)
    (tmp_path / "poses" / "06.txt").symlink_to(kitti_root / "poses" / "06.txt")
    with pytest.warns(UserWarning, match="no other sequence's poses"):
        ds = open_dataset("kitti", root=tmp_path, sequence="06", max_frames=21)
    assert ds.camera.pitch == KITTI_MOUNTING_PITCH
    assert (ds.camera.height, ds.height_source) == kitti_height("06")
    cfg = config_mod.load_config(None, {"device": "cpu"})
    with pytest.warns(UserWarning, match="built-in road motions"):
        s = OdometryPipeline(ds, cfg).run().summary
    assert s["lut_size"] == 64 and s["attitude"]["pitch_from"] == "KITTI mounting default"
    (src,) = s["lut_sources"]
    assert "built-in road motions" in src and "05 07" in src and " 06 " not in src  # not its own motions
    assert s["attitude"]["nominal_pitch_rad"] == KITTI_MOUNTING_PITCH
    assert s["flagged_pairs"]["fallback"] == 0
    assert s["attitude"]["height_from"] == ds.height_source
    assert s["lateral"]["from"] == "KITTI fit of 00-10"  # no other poses to fit the car's kinematics on
    assert s["per_frame_error"]["dx_mean_abs_m"] < 0.04, s["per_frame_error"]


def _pitched_06(kitti_root, root, delta, n=21):
    """A KITTI tree whose 06 camera looks down ``delta`` [rad] more than the real one: the first n frames
    warped by the rotation's homography K Rx K^-1 (the rows that leave the image black), its poses
    turned with the camera, the other sequences' poses beside it. A camera on another rig, as 03's."""
    import cv2

    from egoga.datasets.kitti import KittiDataset

    seq = root / "sequences" / "06"
    (seq / "image_0").mkdir(parents=True)
    (seq / "calib.txt").write_bytes((kitti_root / "sequences" / "06" / "calib.txt").read_bytes())
    (root / "poses").mkdir()
    for p in (kitti_root / "poses").glob("*.txt"):
        if p.stem != "06":
            (root / "poses" / p.name).symlink_to(p.resolve())
    c, s = math.cos(delta), math.sin(delta)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    poses = np.loadtxt(kitti_root / "poses" / "06.txt")[:n].reshape(-1, 3, 4)
    poses[:, :, :3] = poses[:, :, :3] @ Rx.T  # the new camera's axes: Rx(-delta) of the old
    np.savetxt(root / "poses" / "06.txt", poses.reshape(n, 12))
    cam = KittiDataset(kitti_root, "06", max_frames=1, check_pitch=False).camera
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    H = K @ Rx @ np.linalg.inv(K)
    for f in sorted((kitti_root / "sequences" / "06" / "image_0").glob("*.png"))[:n]:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(seq / "image_0" / f.name), cv2.warpPerspective(img, H, img.shape[::-1]))
    return root


def test_a_camera_pitched_otherwise_is_caught_by_its_own_frames(kitti_root, tmp_path):
    """06's camera turned 0.026 rad (1.5 deg) further down, as sequence 03's rig differs from the others:
    the other sequences' pitch is then wrong by that much, the frames' own direction of travel says so,
    and the dataset takes the frames' pitch, warned. Measured: 0.0508 rad against the truth's 0.0445
    (06's image estimate reads 0.006 above the shared subsets' mean offset, inside the 0.008 bound) and
    a mean forward error of 0.051 m a pair, against 0.30 m with the check off (the other sequences'
    0.0185). The real 06 is left as it is (its frames agree to 0.007)."""
    from egoga.datasets.kitti import KittiDataset, mounting_pitch
    from egoga.pipeline import OdometryPipeline

    delta = 0.026
    root = _pitched_06(kitti_root, tmp_path / "k", delta)
    others, _ = mounting_pitch(root / "poses", "06")
    with pytest.warns(UserWarning, match="own direction of travel puts the camera pitch at"):
        ds = KittiDataset(root, "06")
    assert abs(ds.camera.pitch - (others + delta)) < 0.008, ds.camera.pitch
    assert ds.pitch_source.startswith("the frames' direction of travel (20 pairs; the other sequences' poses gave")
    plain = KittiDataset(root, "06", check_pitch=False)
    assert plain.camera.pitch == others and plain.pitch_source == "other sequences' poses"
    given = KittiDataset(root, "06", pitch=0.03)  # a given pitch is the user's: not checked
    assert given.camera.pitch == 0.03 and given.pitch_source == "given"
    cfg = config_mod.load_config(None, {"device": "cpu"})
    checked = OdometryPipeline(ds, cfg).run().summary
    assert checked["attitude"]["pitch_from"] == ds.pitch_source
    unchecked = OdometryPipeline(plain, cfg).run().summary
    err, err_off = checked["per_frame_error"]["dx_mean_abs_m"], unchecked["per_frame_error"]["dx_mean_abs_m"]
    assert err < 0.08 and err < 0.3 * err_off, (err, err_off)

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the real camera: no warning, the other sequences' pitch
        real = KittiDataset(kitti_root, "06", max_frames=21)
    assert real.camera.pitch == mounting_pitch(kitti_root / "poses", "06")[0]


def test_the_ablation_scores_a_run_as_the_pipeline_does(kitti_root, tmp_path):
    """benchmarks/bench_ablation.py on 06 at GA seed 0, the default and the paper's setting: the default row's
    t_err and r_err are the pipeline's own summary's for the same config; its level output keeps t_err within
    a few tenths but loses the lift's r_err (on 06 the ground truth written level alone reads 1.96
    deg/100 m); the paper's row has no front end and is written level, and reads worse on both."""
    bench = load_benchmark("bench_ablation")
    out = tmp_path / "ablation.json"
    assert bench.main(["--root", str(kitti_root), "--sequences", "06", "--seeds", "0", "--rows", "paper",
                       "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    rows = {row["row"]: row["seeds"][0] for row in r["rows"]}
    assert list(rows) == ["default", "paper"]
    from egoga.datasets.kitti import KittiDataset
    from egoga.pipeline import OdometryPipeline

    ds = KittiDataset(kitti_root, "06")
    k = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).run().summary["kitti"]
    default = rows["default"]
    assert default["per_sequence"]["lifted"]["06"]["t_err_pct"] == pytest.approx(k["t_err_pct"], rel=1e-12)
    assert default["pooled"]["lifted"]["r_err_deg_per_100m"] == pytest.approx(k["r_err_deg_per_100m"], rel=1e-12)
    flat = default["pooled"]["flat"]
    assert abs(flat["t_err_pct"] - k["t_err_pct"]) < 0.3 and flat["r_err_deg_per_100m"] > k["r_err_deg_per_100m"] + 0.3
    paper = rows["paper"]
    assert paper["front_end_ms_per_pair"] == 0.0 and default["front_end_ms_per_pair"] > 0.0  # no front end
    assert paper["pooled"]["lifted"]["t_err_pct"] > k["t_err_pct"] + 1.0
    assert paper["per_frame_mean_abs"]["dtheta_deg"] > 2 * default["per_frame_mean_abs"]["dtheta_deg"]
    assert "| every part above but the coarse BEV" in r["table"] and "| the 3-D lift" in r["table"]


def test_the_roll_leak_bounds_a_roll_bias_over_a_whole_sequence(kitti_root, tmp_path):
    """benchmarks/bench_lift.py on the ground truth of 00 and 05 (full length, 100-800 m segments): the
    true changes lift the planar motions almost exactly, the flat output does not, and a roll bias of
    0.015 deg per pair costs less with the default leak than summed as measured. The image's rotations
    seen in axes pitched against the ground truth's cost t_err and r_err unless written in its axes,
    which gives back the untilted figures (the same noise draws) to rounding."""
    bench = load_benchmark("bench_lift")
    out = tmp_path / "lift.json"
    assert bench.main(["--root", str(kitti_root), "--sequences", "00,05", "--leaks", f"0,{config_mod.ROLL_LEAK_PER_M}",
                       "--biases", "0:0,0:0.015", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["true"]["t_err"] < 0.4 and r["true"]["r_err"] < 0.01 and r["flat"]["r_err"] > 0.5
    cell = {(g["roll_bias_deg"], g["leak_per_m"]): g for g in r["grid"]}
    biased_sum, biased_leak = cell[(0.015, 0.0)], cell[(0.015, config_mod.ROLL_LEAK_PER_M)]
    assert biased_leak["t_err"] < 0.75 * biased_sum["t_err"] and biased_leak["r_err"] < 0.75 * biased_sum["r_err"]
    assert cell[(0.0, config_mod.ROLL_LEAK_PER_M)]["t_err"] < cell[(0.0, 0.0)]["t_err"] + 0.3
    axes = {(g["axes_pitch"], g["leak_per_m"]): g for g in r["axes"]}
    for leak in (0.0, config_mod.ROLL_LEAK_PER_M):
        written, raw, untilted = axes[(-0.0075, leak)], axes[(0.0, leak)], cell[(0.0, leak)]
        assert written["t_err"] == pytest.approx(untilted["t_err"], abs=1e-3)  # rounding of the round trip
        assert written["r_err"] == pytest.approx(untilted["r_err"], abs=1e-3)
        assert raw["t_err"] > written["t_err"] + 0.05 and raw["r_err"] > written["r_err"] + 0.02


def test_dropped_frames_keep_the_image_rotation(kitti_root, monkeypatch):
    """07's first 60 frames with every second one dropped (5 Hz, about 1 m a pair): on some pairs the
    tracked corners' yaw sigma passes 0.01 deg on the first try (3 pyramid levels). A real road's gate
    (config.MAX_SIGMA_DEG_ROAD, 0.03) keeps them measured; at the synthetic road's 0.01 the second try
    (5 levels) is precise enough for them; with neither, they go to the BEV search, whose yaw is the
    weak part. Measured: 29 of 29 pairs measured at 0.023 deg mean yaw error (0.08 at most); 29 at
    0.024 deg with the strict gate; without the second try 28 at 0.032 deg (0.28 at most), and with
    the strict gate 22 at 0.110 deg (0.78 at most)."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline
    from egoga.rotation import ImageRotation

    src = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=60)

    def run(sig):
        cfg = config_mod.load_config(None, {"device": "cpu", "disturb": {"drop_every": 2},
                                            "rotation": {"max_sigma_deg": sig}})
        return OdometryPipeline(src, cfg).run().summary

    road, strict = run(None), run(0.01)
    monkeypatch.setattr(ImageRotation, "RETRY_LEVELS", 0)
    road_once, strict_once = run(None), run(0.01)
    assert road["rotation_max_sigma_deg"] == config_mod.MAX_SIGMA_DEG_ROAD and strict["rotation_max_sigma_deg"] == 0.01
    yaw = {k: r["per_frame_error"]["dtheta_mean_abs_deg"] for k, r in
           (("road", road), ("strict", strict), ("road_once", road_once), ("strict_once", strict_once))}
    for r in (road, strict, road_once):
        assert r["rotation_prior_pairs"] >= 27, r["rotation_prior_pairs"]
    assert strict_once["rotation_prior_pairs"] <= road_once["rotation_prior_pairs"] - 4
    assert max(yaw["road"], yaw["strict"], yaw["road_once"]) < 0.05, yaw
    assert yaw["strict_once"] > 2 * yaw["road"], yaw


def test_a_log_that_starts_at_motorway_speed(kitti_root):
    """06 at three times its speed (every third frame at 10 Hz: 36 m/s, 3.6 m a pair from the first
    pair on). The LUT's drives top out at 27 m/s, and its seeds and the prior (a stop) leave the truth
    out of the first search's reach: without the scan along dx the run read 0.84 of the path (t_err
    19.4 %), each later pair's search starting from the last one's short motion. With it the first pair
    is found (flag speed_scan) and the run reads 0.986 (t_err 3.5 %); no later pair is scanned."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("kitti", root=kitti_root, sequence="06")
    cfg = config_mod.load_config(None, {"device": "cpu", "disturb": {"speedup": 3}})
    r = OdometryPipeline(src, cfg, segment_lengths=(10, 20, 30, 40, 50)).run()
    s = r.summary
    assert s["pairs"] == 16 and s["speed_scan_pairs"] == 1
    assert "speed_scan" in r.per_frame[1]["flags"]
    gt_dx = np.linalg.norm(np.diff(np.asarray(src.gt_T_world_cam)[[0, 3], :3, 3], axis=0))
    assert r.per_frame[1]["dx"] == pytest.approx(gt_dx, rel=0.05)
    assert abs(s["scale"]["estimated_path_m"] / s["scale"]["gt_path_m"] - 1.0) < 0.04
    assert s["kitti"]["t_err_pct"] < 6.0


def test_a_fast_drive_keeps_its_road_distance(kitti_root, monkeypatch):
    """07 and 01 at three times their speed (every third frame at 10 Hz: up to 3.7 and 3.6 m a pair). The
    road ahead moves too far for the plain tracks; tracked again on the prewarped frame
    (ImageRotation.prewarped_road_distance) the pairs have their road distance, the speed gate's
    reference. Measured on 07: t_err 5.0 % with it, 7.0 % without (a lure the gate then had no
    distance to refuse, and fallbacks on the constant velocity where the speed changed; 6.1 and 11.5 % with
    the height table of 2026-12-21's default, whose heights were 0.4 % higher). On 01 the
    distances, within 0.2 d + speed_slack of a search that had left the recent speeds, kept it until the
    gate asked that the distance itself be off them: 23.8 % before, 12.7 % now (13.9 % without the
    prewarp, so that bound checks the gate, not the prewarp; 13.2 % with today's height table)."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline
    from egoga.rotation import ImageRotation

    cfg = config_mod.load_config(None, {"device": "cpu", "disturb": {"speedup": 3}})

    def run(sequence):
        src = open_dataset("kitti", root=kitti_root, sequence=sequence)
        return OdometryPipeline(src, cfg, segment_lengths=(10, 20, 30, 40, 50)).run()

    def with_distance(r):
        return sum(math.isfinite(f["road_distance"]) for f in r.per_frame[1:])

    fast = run("07")
    assert with_distance(fast) >= 36, with_distance(fast)  # measured 40 of 53; without the prewarp 12
    assert fast.summary["kitti"]["t_err_pct"] < 7.0
    assert run("01").summary["kitti"]["t_err_pct"] < 15.0
    monkeypatch.setattr(ImageRotation, "prewarped_road_distance", lambda self, *a: math.nan)
    plain = run("07")
    assert with_distance(plain) <= with_distance(fast) - 15, (with_distance(plain), with_distance(fast))
    assert plain.summary["kitti"]["t_err_pct"] > fast.summary["kitti"]["t_err_pct"] + 1.0


def test_a_replayed_drive_keeps_its_attitude_on_the_mounting(kitti_root):
    """The synthetic road along KITTI 09's first 500 poses (egoga.datasets.replay: the drive's motion, no
    images; the truth's pitch is 0 throughout). Where the image measures few of the pitch changes, the
    attitude's running mean random-walked along the (pitch change, forward) valley: without ga.plane_leak
    the last 100 pairs sat 0.0084 rad off on average and the path read 0.969; with it 0.0018 and 0.986."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("replay", kitti_root, "09", max_frames=500)
    r = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.summary["scale"]["ratio"] == pytest.approx(1.0, abs=0.025)
    pitch = np.array([f["pitch"] for f in r.per_frame[1:]])
    assert np.abs(pitch[-100:]).mean() < 0.004


def test_a_run_on_another_camera_writes_camera_0s_poses(kitti_root, tmp_path):
    """`egoga run --camera image_2` on a tree whose image_2 holds 06's frames and whose P2 puts that
    camera 0.06 m to the side (KITTI's colour camera): the written KITTI file is camera 0's, so the
    devkit's figures on it against poses/06.txt are the summary's, and the estimate stays close to a
    run on image_0 (the frames are camera 0's, so only the 6 cm lever of the turns differs; measured: a
    mean forward error of 0.0292 against 0.0302 m a pair, t_err 2.34 against 2.28 %, r_err equal)."""
    from egoga import metrics

    n = 31
    root = tmp_path / "k"
    seq = root / "sequences" / "06"
    (seq / "image_2").mkdir(parents=True)
    (root / "poses").mkdir()
    for p in (kitti_root / "poses").glob("*.txt"):
        (root / "poses" / p.name).symlink_to(p.resolve())
    src = kitti_root / "sequences" / "06"
    calib = (src / "calib.txt").read_text()
    p0 = next(line for line in calib.splitlines() if line.startswith("P0:")).split()[1:]
    p2 = p0[:3] + [repr(float(p0[0]) * 0.06)] + p0[4:]  # K [I | (0.06, 0, 0)]
    (seq / "calib.txt").write_text(calib + "\n" + "P2: " + " ".join(p2) + "\n")
    (seq / "times.txt").symlink_to((src / "times.txt").resolve())
    for f in sorted((src / "image_0").glob("*.png"))[:n]:
        (seq / "image_2" / f.name).symlink_to(f.resolve())
    runner = CliRunner()
    outs = {}
    for cam, r in (("image_2", root), ("image_0", kitti_root)):
        outs[cam] = tmp_path / cam
        res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(r), "-s", "06", "--camera", cam, "-n", str(n),
                                  "--device", "cpu", "--no-plot", "--no-progress", "--out", str(outs[cam])])
        assert res.exit_code == 0, res.output
    s = json.loads((outs["image_2"] / "summary.json").read_text())
    np.testing.assert_allclose(s["camera_in_reference_m"], [-0.06, 0.0, 0.0], atol=1e-12)
    written = formats.read_kitti_poses(outs["image_2"] / "06_poses_kitti.txt")
    gt = formats.read_kitti_poses(kitti_root / "poses" / "06.txt")[:n]
    devkit = metrics.kitti_segment_errors(gt, written, lengths=s["kitti"]["lengths"])
    assert devkit["t_err_pct"] == pytest.approx(s["kitti"]["t_err_pct"], rel=1e-9)
    assert devkit["r_err_deg_per_100m"] == pytest.approx(s["kitti"]["r_err_deg_per_100m"], rel=1e-9)
    s0 = json.loads((outs["image_0"] / "summary.json").read_text())
    assert s0["camera_in_reference_m"] is None
    e, e0 = s["per_frame_error"]["dx_mean_abs_m"], s0["per_frame_error"]["dx_mean_abs_m"]
    assert abs(e - e0) < 0.01, (e, e0)
    assert abs(s["kitti"]["t_err_pct"] - s0["kitti"]["t_err_pct"]) < 1.0, (s["kitti"], s0["kitti"])


def test_an_exact_road_motion_of_real_texture_is_found_to_millimetres(kitti_root):
    """benchmarks/bench_road_warp.py on ten of its twenty frames of 07 (the same GA draws): each frame
    warped by the road plane's homography for a known forward motion is its pair's second frame, so the
    BEV's resampling, its bilinear sample and the GA alone stand between the truth and the answer. The
    cost's minimum lies within 2 mm of it on average at four tenths of a BEV cell (the benchmark: within
    0.6 mm at every tenth over 20 frames, std 0.6-2.1 mm, so no pixel locking) and within 8 mm on every
    frame (at most 5.4 mm); the GA, seeded 5 % long with the rotation genes at the truth, within 0.6 % of
    the motion on average and 2.5 % on every frame (0.01 / 0.17 % and 0.7 / 1.75 % at 0.8 / 2.5 m a pair).
    It cannot see a calibration error, since the warp uses the camera the core does; it sees the core's
    own BEV geometry: a warped sample half a cell off the reference cells misses by 50 mm, and a BEV
    whose scale is 1 % off its camera by 8 mm (a warp built for a camera 1 % higher reads -8.1 mm)."""
    bench = load_benchmark("bench_road_warp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the LUT's source
        ds, odo, rot = bench.setup(str(kitti_root), "07", 160)
    frames = list(range(3, 160, 16))
    for tenth in (0, 3, 5, 7):
        d = 0.80 + 0.01 * tenth
        scan, _ = bench.errors(ds, odo, rot, d, frames, search=False)
        assert abs(scan.mean()) < 0.002 and np.abs(scan).max() < 0.008, (d, scan)
    for d in (0.8, 2.5):
        _, ga = bench.errors(ds, odo, rot, d, frames, search=True)
        assert abs(ga.mean()) < 0.006 * d and np.abs(ga).max() < 0.025 * d, (d, ga)


def test_the_front_ends_rotation_closes_over_frame_triples(kitti_root):
    """benchmarks/bench_rotation.py --closure on 06: the rotation from frame k to k+2 against the composition of
    the two pairs' (the run's sigma gate), with no ground truth. The closure's robust std, in units of what the
    three fits' own first-order sigmas predict for it, is 1.07-1.74 on 06 and 0.93-1.74 on all four subsets
    (docs/PERFORMANCE.md): the fits' error model holds to within a factor of two. A front end that scattered more
    than its fits claim (a factor of 3), or whose closure vanished with its estimates (under 0.3), fails, as does
    one that loses the longer steps (fewer than 20 of 25 triples). What all three estimates share (an angle in the
    wrong axis, a bias) closes, and this test does not see it; the ground-truth tests do."""
    bench = load_benchmark("bench_rotation")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (row,) = bench.closure(str(kitti_root), ["06"])
    assert row["triples"] >= 20
    assert all(0.3 < v < 3.0 for v in row["robust_over_predicted"].values()), row
    assert all(v < 0.02 for v in row["closure_robust_std_deg"].values()), row



def test_a_washed_out_stretch_turns_with_the_rotation_measured_across_it(kitti_root):
    """07's first 60 frames with frames 18-19, 38-39 and 58-59 washed out (`washout_every` 20,
    `washout_frames` 2): each white frame fails both of its pairs, in the front end and on the BEV. The
    front end measures frame 17 to 20 and 37 to 40 instead (`rotation.span_pairs`), and the three fallbacks
    of each stretch turn by their parts of the span's time (a third each, within KITTI's timestamp jitter).
    38-40 lie in the junction turn, where the yaw rate falls from 2.8 to 2.2 deg a pair: the constant
    velocity carries 8.97 deg over the three pairs for the truth's 7.45, the span 7.37 (measured; 18-20:
    6.11 and 6.28 for 6.32). 58-59 run to the end of the frames: left to the core. Splitting a stretch
    across a chunk's end (chunk 19) changes nothing. White frames that keep their top 30 % of rows as the
    scene shows them (`washout_sky`: the whole image has texture, the road none) are the same stretches:
    the same spans, and the same shares of them, for the pairs into and out of each stretch, while the
    front end measures the pair between its two frames on their top rows (19: 2.051 deg for the truth's
    2.072; 39: 2.487 for 2.483; 59, at the end, too). Frames of sensor noise alone instead of white
    (`washout_noise` 3: 246 +- 3 grey levels, a whole-image std over min_texture_std) are white ones to the
    core's textureless test and to the front end, which had measured a confident rotation between two of
    them."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=60)

    def run(span, chunk=32, sky=0.0, noise=0.0):
        washout = {"washout_every": 20, "washout_frames": 2, "washout_sky": sky, "washout_noise": noise}
        cfg = config_mod.load_config(None, {"device": "cpu", "disturb": washout, "rotation": {"span_pairs": span}})
        return OdometryPipeline(src, cfg, chunk=chunk).run()

    on, off, split, sky, noisy = run(5), run(0), run(5, chunk=19), run(5, sky=0.3), run(5, noise=3.0)
    np.testing.assert_array_equal(on.poses, split.poses)
    # frames of noise alone (246 +- 3) are white ones: the same textureless pairs, spans and shares
    assert [f["flags"] for f in noisy.per_frame] == [f["flags"] for f in on.per_frame]
    assert [(f["rotation_span"], f["dtheta"]) for f in noisy.per_frame[:41]] == \
        [(f["rotation_span"], f["dtheta"]) for f in on.per_frame[:41]]
    assert [f["rotation_span"] for f in sky.per_frame] == [1 if k in (19, 39, 59) else f["rotation_span"]
                                                           for k, f in enumerate(on.per_frame)]
    shared = (18, 20, 38, 40)
    assert [sky.per_frame[k]["dtheta"] for k in shared] == [on.per_frame[k]["dtheta"] for k in shared]
    for k in (19, 39, 59):
        assert abs(math.degrees(sky.per_frame[k]["dtheta"] - sky.per_frame[k]["gt_dtheta"])) < 0.05, k
    assert on.summary["rotation_spanned_pairs"] == 6 and off.summary["rotation_spanned_pairs"] == 0
    for r in (on, off):
        assert [k for k, f in enumerate(r.per_frame) if "textureless" in f["flags"]] == [18, 19, 20, 38, 39, 40, 58, 59]
    for gap in ((18, 19, 20), (38, 39, 40)):
        rows = [on.per_frame[k] for k in gap]
        assert all(f["rotation_span"] == 3 and {"rotation_prior", "fallback"} <= set(f["flags"]) for f in rows)
        # each its part of the span's time: a third, within KITTI's timestamp jitter (under 1 %)
        turn = sum(f["dtheta"] for f in rows)
        dts = np.diff([on.per_frame[k]["timestamp"] for k in (gap[0] - 1,) + gap])
        np.testing.assert_allclose([f["dtheta"] for f in rows], turn * dts / dts.sum(), rtol=1e-6)
        assert np.all(np.abs(dts / dts.sum() - 1 / 3) < 0.01)
        truth = math.degrees(sum(f["gt_dtheta"] for f in rows))
        spanned = math.degrees(sum(f["dtheta"] for f in rows))
        carried = math.degrees(sum(off.per_frame[k]["dtheta"] for k in gap))
        assert abs(spanned - truth) < 0.15, (gap, spanned, truth)  # measured 0.04 and 0.08 deg
        if gap[0] == 38:
            assert abs(carried - truth) > 1.0, (carried, truth)  # the turn's change the constant velocity misses
    assert [on.per_frame[k]["rotation_span"] for k in (58, 59)] == [0, 0]
    err_on, err_off = (r.summary["per_frame_error"]["dtheta_rmse_deg"] for r in (on, off))
    assert err_on < 0.6 * err_off, (err_on, err_off)  # measured 0.057 against 0.128 deg
