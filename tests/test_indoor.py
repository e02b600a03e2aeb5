"""The indoor suite: generator, files, and the estimator on a downward camera over a textured floor.

The default indoor camera sees the floor at res = height / fx = 4 mm per pixel; its image corner lies
r = hypot(80, 60) = 100 px from the principal point, so a yaw of atan(1 / r) = 0.57 deg moves it by one
pixel. Tolerances are set against that pixel (the estimator samples frame k+1 bilinearly and so resolves
motions far below one pixel). Measured on the CI suite below (``--quick``: 16-40 frames, ga.seed 0, the
indoor search settings): per-pair mean |error| 0.005-0.036 mm in dx and dy, worst pair 0.12 mm; yaw mean
0.002-0.005 deg, worst pair 0.029 deg; end-point drift 0.022-0.079 % of the path, loop-closure gap
0.26 mm over 1.22 m. The search's seed moves these: ga.seed 1 on the same loop gives a worst pair of
0.91 mm and a gap of 0.05 %, and a 30-frame loop (motion changing by 13 mm per frame) fails single
pairs by 5 mm, which is why the CI loop has 40 frames. The bounds therefore follow the pixel, not the
one measurement:

* mean |dx|, |dy| < res / 10 = 0.4 mm;
* max |dx|, |dy| < res / 2 = 2 mm: no pair registered half a pixel away (2.2x ga.seed 1's worst);
* mean |yaw| < a corner shift of 0.2 px, atan(0.2 / 100) = 0.115 deg;
* max |yaw| < a corner shift of 1 px, 0.57 deg;
* drift and loop-closure gap < 0.5 % of the path (6x the worst measured).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from egoga.cli import app
from egoga.datasets import FolderDataset, IndoorDataset, indoor, open_dataset
from egoga.errors import ConfigError
from egoga.experiments.indoor import COLUMNS
from egoga.pipeline import OdometryPipeline
from egoga.trajectory import compose_motions, relative_motions

RES = 0.004  # m per pixel of the default indoor camera
CORNER_PX = math.hypot(80.0, 60.0)
YAW_MEAN_DEG = math.degrees(math.atan(0.2 / CORNER_PX))
YAW_MAX_DEG = math.degrees(math.atan(1.0 / CORNER_PX))


def _move(T, m):
    c, s = math.cos(T[2]), math.sin(T[2])
    return np.array([T[0] + c * m[0] - s * m[1], T[1] + s * m[0] + c * m[1], T[2] + m[2]])


# -- generator ------------------------------------------------------------------------------------

def test_same_seed_same_frames_other_seed_other_frames():
    a = IndoorDataset(sequence="loop-brick-3", frames=20)
    b = IndoorDataset(sequence="loop-brick-3", frames=20)
    assert a.sequence == "loop-brick-03" and len(a) == 20
    assert np.array_equal(a.gt_vehicle_poses, b.gt_vehicle_poses)
    for i in (0, 7, 19):
        fa, fb = a[i].image, b[i].image
        assert fa.dtype == np.uint8 and fa.shape == (120, 160)
        assert fa.tobytes() == fb.tobytes()
    assert a[0].image.std() > 10  # a textured floor
    assert not np.array_equal(a[0].image, a[1].image)  # the camera moves
    other = IndoorDataset(sequence="loop-brick-4", frames=20)
    assert not np.array_equal(other.gt_vehicle_poses, a.gt_vehicle_poses)
    assert not np.array_equal(other[0].image, a[0].image)
    # the texture changes the frames, not the motion
    gravel = IndoorDataset(sequence="loop-gravel-3", frames=20)
    assert np.array_equal(gravel.gt_vehicle_poses, a.gt_vehicle_poses)
    assert not np.array_equal(gravel[3].image, a[3].image)


def test_every_texture_renders_textured_frames():
    for t in indoor.TEXTURES:
        ds = IndoorDataset(motion="straight", texture=t, seed=1, frames=4)
        img = ds[0].image
        assert img.shape == (120, 160) and img.dtype == np.uint8
        assert img.std() > 5, t  # the placement avoids the photographs' flat sky, table and paper


def test_image_is_the_bev():
    """Pixel (u, v) sees x = (cy - v) res, y = (cx - u) res: the grid egoga's image mode assumes."""
    ds = IndoorDataset(sequence="straight-noise-1", frames=4, supersample=1, noise=0)
    assert ds.camera.floor_res == pytest.approx(ds.camera.height / ds.camera.fx) == pytest.approx(RES)
    T = np.array([3.3, -1.7, 0.4])
    a = ds.render_at(T)
    fwd = ds.render_at(_move(T, (5 * RES, 0.0, 0.0)))  # forward 5 px: the floor moves down 5 rows
    assert np.array_equal(fwd[5:], a[:-5]) and not np.array_equal(fwd, a)
    left = ds.render_at(_move(T, (0.0, 3 * RES, 0.0)))  # left 3 px: the floor moves right 3 columns
    assert np.array_equal(left[:, 3:], a[:, :-3])
    half_turn = ds.render_at(_move(T, (0.0, 0.0, math.pi)))  # about the principal point (79.5, 59.5)
    assert np.array_equal(half_turn, a[::-1, ::-1])


@pytest.mark.parametrize("motion", indoor.MOTIONS)
def test_motions_are_bounded_and_start_and_end_at_rest(motion):
    for seed in range(4):
        p = indoor.indoor_poses(motion, indoor.DEFAULT_FRAMES[motion], seed)
        assert p.shape == (indoor.DEFAULT_FRAMES[motion], 3) and np.array_equal(p[0], np.zeros(3))
        m = relative_motions(p)
        step = np.hypot(m[:, 0], m[:, 1])
        assert step.max() < 0.08 and np.degrees(np.abs(m[:, 2])).max() < 10.05
        assert step[0] < 1e-3 and step[-1] < 1e-3 and abs(m[0, 2]) < 1e-3 and abs(m[-1, 2]) < 1e-3
        if motion in ("straight", "sideways"):
            along, across = (0, 1) if motion == "straight" else (1, 0)
            assert abs(p[-1, along]) > 0.8 and abs(p[-1, across]) < 1e-9  # wobble returns
        if motion == "spin":
            assert np.abs(p[:, :2]).max() == 0.0 and abs(p[-1, 2]) > 1.0


@pytest.mark.parametrize("motion", indoor.CLOSED_MOTIONS)
def test_closed_loops_return_to_the_start(motion):
    for seed in range(4):
        ds = IndoorDataset(motion=motion, texture="noise", seed=seed)
        assert ds.closed
        m = ds.motions
        end = compose_motions(m)[-1]  # the motions chained, not the stored last pose
        assert np.abs(end).max() < 1e-12
        assert np.sum(np.hypot(m[:, 0], m[:, 1])) > 1.0
        turned = np.degrees(np.sum(m[:, 2]))
        if motion == "square":  # four turns of 90 deg on the spot, one way round
            assert abs(abs(turned) - 360.0) < 1e-9
        else:  # the heading swings and returns
            assert abs(turned) < 1e-9 and np.degrees(np.ptp(ds.gt_vehicle_poses[:, 2])) > 15.0
    assert not IndoorDataset(motion=motion, seed=0, max_frames=30).closed  # truncated: no longer a loop


def test_sequence_names_and_bad_input():
    ds = open_dataset("indoor", sequence="square-gravel-1")
    assert isinstance(ds, IndoorDataset) and (ds.motion, ds.texture_name, ds.seed) == ("square", "gravel", 1)
    assert len(ds) == indoor.DEFAULT_FRAMES["square"]
    assert open_dataset("indoor", sequence="loop", max_frames=5).sequence == "loop-noise-00"
    assert len(open_dataset("indoor", sequence="loop", max_frames=5)) == 5
    with pytest.raises(ConfigError, match="not <motion>"):
        IndoorDataset(sequence="jump-brick-1")
    with pytest.raises(ConfigError, match="not <motion>"):
        IndoorDataset(sequence="loop-marble")
    with pytest.raises(ConfigError, match="at least 121 frames"):
        IndoorDataset(motion="square", frames=60)
    with pytest.raises(ConfigError, match="takes no --root"):
        open_dataset("indoor", root="somewhere")
    cam = indoor.DEFAULT_CAMERA
    with pytest.raises(ConfigError, match="square pixels"):
        IndoorDataset(camera=replace(cam, fy=120.0))
    with pytest.raises(ConfigError, match="looks straight down"):
        IndoorDataset(camera=replace(cam, pitch=0.0))
    with pytest.raises(ConfigError, match="floor_res must be height / fx"):
        IndoorDataset(camera=replace(cam, floor_res=0.005))
    small = IndoorDataset(camera=replace(cam, width=64, height_px=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5,
                                         floor_res=0.0), sequence="straight-noise-1", frames=4)
    assert small.camera.floor_res == 0.01 and small[1].image.shape == (48, 64)
    with pytest.raises(ConfigError, match="unknown floor texture"):
        indoor.FloorTexture("marble")


def test_lut_source_never_holds_the_sequence():
    ds = IndoorDataset(sequence="loop-brick-3")
    src = ds.lut_source(None)
    seeds = [int(s.split()[-1]) for s in src.sources]
    assert 3 not in seeds and len(seeds) == indoor.LUT_SOURCE_SEEDS
    assert len(src.motions) == len(seeds) * sum(n - 1 for n in indoor.DEFAULT_FRAMES.values())
    # none of the sequence's own motions is in it
    own = {tuple(m) for m in ds.motions[1:-1]}
    assert not own & {tuple(m) for m in src.motions}


# -- files ----------------------------------------------------------------------------------------

def test_written_sequence_reads_back_and_runs_the_same(tmp_path):
    ds = IndoorDataset(sequence="loop-gravel-5", max_frames=6)  # the first 6 frames of the loop
    root = indoor.write_indoor_dataset(ds, tmp_path / ds.sequence)
    names = sorted(p.name for p in root.iterdir())
    assert names == [f"{i:06d}.png" for i in range(6)] + ["calib.txt", "config.json", "lut.csv", "poses.txt",
                                                           "sequence.json", "times.txt"]
    fd = FolderDataset(root=root)
    c, d = fd.camera, ds.camera
    assert (c.width, c.height_px, c.fx, c.fy, c.cx, c.cy) == (d.width, d.height_px, d.fx, d.fy, d.cx, d.cy)
    assert (c.height, c.pitch, c.roll, c.bev_mode, c.floor_res) == (0.5, math.pi / 2, 0.0, "image", RES)
    assert np.array_equal(fd.timestamps, ds.timestamps)
    for i in (0, 5):
        assert np.array_equal(fd[i].image, ds[i].image)  # lossless PNG
    np.testing.assert_array_equal(fd.gt_T_world_cam[0], np.eye(4)[:3])

    cfg = indoor.indoor_config(overrides={"device": "cpu"})
    mem = OdometryPipeline(ds, cfg).run()
    # poses.txt back through the downward mounting: the in-memory ground truth
    disk_pipe = OdometryPipeline(fd, cfg)
    np.testing.assert_allclose(disk_pipe.gt_vehicle_poses(), ds.gt_vehicle_poses, rtol=0, atol=1e-12)

    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--dataset", "folder", "--root", str(root), "--lut", str(root / "lut.csv"),
                                   "--config", str(root / "config.json"), "--device", "cpu", "--out", str(out),
                                   "--no-plot", "--no-progress"])
    assert res.exit_code == 0, res.output
    rows = np.loadtxt(out / "loop-gravel-05_poses.csv", delimiter=",", skiprows=1)
    assert np.array_equal(rows[:, 2:], mem.poses)  # the same frames, LUT and config: the same estimate
    s = json.loads((out / "summary.json").read_text())
    # ground truth through poses.txt differs from the in-memory one by rounding (1e-16) only
    assert s["per_frame_error"] == pytest.approx(mem.summary["per_frame_error"], rel=1e-9, abs=1e-12)
    assert s["lut_size"] == 64


def test_suite_is_written_whole_or_not_at_all(tmp_path):
    out = tmp_path / "suite"
    specs = [indoor.SequenceSpec("straight", "grass", 0, 4), indoor.SequenceSpec("spin", "moon", 1, 4)]
    infos = indoor.write_indoor_suite(out, specs)
    assert [i["sequence"] for i in infos] == ["straight-grass-00", "spin-moon-01"]
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "spin-moon-01", "straight-grass-00", "suite.json"]
    assert json.loads((out / "suite.json").read_text())["sequences"] == infos
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(ConfigError, match="exists and is not empty"):
        indoor.write_indoor_suite(out, specs)
    assert sorted(p.name for p in out.rglob("*")) == before
    # a bad sequence fails before anything is written
    with pytest.raises(ConfigError, match="at least 121 frames"):
        indoor.write_indoor_suite(tmp_path / "bad", specs + [indoor.SequenceSpec("square", "brick", 2, 30)])
    assert not (tmp_path / "bad").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["suite"]
    # --force replaces it
    indoor.write_indoor_suite(out, specs[:1], overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "straight-grass-00", "suite.json"]


def test_synth_cli_errors_are_one_line(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    res = CliRunner().invoke(app, ["synth", "indoor", "--out", str(tmp_path / "x"), "--sequences", "loop"])
    assert res.exit_code == 2 and "exists and is not empty" in res.stderr
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    res = CliRunner().invoke(app, ["synth", "indoor", "--out", str(tmp_path / "y"), "--sequences", "hop-brick"])
    assert res.exit_code == 2 and "not <motion>" in res.stderr and not (tmp_path / "y").exists()


# -- the experiment and the estimator's accuracy ---------------------------------------------------

@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("indoor") / "quick"
    res = CliRunner().invoke(app, ["experiment", "indoor", "--quick", "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    return out, res.stdout


def test_experiment_quick_writes_every_file(quick):
    out, stdout = quick
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.json", "indoor.csv", "indoor.md", "loops.png", "runs", "summary.json"]
    specs = list(indoor.QUICK_SUITE)
    csv = (out / "indoor.csv").read_text().splitlines()
    assert csv[0].split(",") == list(COLUMNS)
    assert [line.split(",")[0] for line in csv[1:]] == [s.name for s in specs]
    md = (out / "indoor.md").read_text()
    assert all(f"| {s.name} |" in md for s in specs)
    with Image.open(out / "loops.png") as im:
        assert im.format == "PNG" and im.width > 300 and im.height > 300
        assert np.asarray(im.convert("L")).std() > 5  # something is drawn
    s = json.loads((out / "summary.json").read_text())
    assert [r["sequence"] for r in s["sequences"]] == [sp.name for sp in specs]
    assert s["plotted"] == ["loop-brick-03"] and s["loops"]["sequences"] == 1
    assert s["pairs"] == sum(sp.frames - 1 for sp in specs) and s["files"] == names
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(sp.name for sp in specs)
    assert "loop-closure gap" in stdout


def test_experiment_recovers_the_known_motions(quick):
    out, _ = quick
    s = json.loads((out / "summary.json").read_text())
    for spec, row in zip(indoor.QUICK_SUITE, s["sequences"]):
        # independent of egoga.metrics: the written estimate against the generator's motions
        est = np.loadtxt(out / "runs" / spec.name / f"{spec.name}_poses.csv", delimiter=",", skiprows=1)[:, 2:]
        gt = spec.dataset()
        err = relative_motions(est) - gt.motions
        err[:, 2] = np.degrees(np.arctan2(np.sin(err[:, 2]), np.cos(err[:, 2])))
        a = np.abs(err)
        name = spec.name
        assert a[:, 0].mean() < RES / 10 and a[:, 1].mean() < RES / 10, (name, a.mean(axis=0))
        assert a[:, 0].max() < RES / 2 and a[:, 1].max() < RES / 2, (name, a.max(axis=0))
        assert a[:, 2].mean() < YAW_MEAN_DEG and a[:, 2].max() < YAW_MAX_DEG, (name, a[:, 2].mean(), a[:, 2].max())
        # the table reports the same numbers
        assert row["dx_mean_abs_mm"] == pytest.approx(1e3 * a[:, 0].mean(), rel=1e-6)
        assert row["yaw_max_abs_deg"] == pytest.approx(a[:, 2].max(), rel=1e-6)
        path = np.sum(np.hypot(*np.diff(gt.gt_vehicle_poses[:, :2], axis=0).T))
        end = np.hypot(*(est[-1, :2] - gt.gt_vehicle_poses[-1, :2]))
        assert row["end_error_mm"] == pytest.approx(1e3 * end, rel=1e-6)
        if spec.motion == "spin":
            assert row["drift_pct"] is None and end < RES / 2  # turning on the spot: the camera stays put
        else:
            assert row["drift_pct"] == pytest.approx(100 * end / path, rel=1e-6) and row["drift_pct"] < 0.5
        assert row["flagged_pairs"] == 0
    loop = s["sequences"][-1]
    assert loop["closed"] and s["loops"]["gap_pct_max"] == loop["drift_pct"] < 0.5


def test_egoga_run_on_the_indoor_dataset_uses_its_search_settings(tmp_path):
    """`egoga run --dataset indoor` layers INDOOR_CONFIG under the command line: no --config needed."""
    import json

    from typer.testing import CliRunner

    from egoga.cli import app
    from egoga.datasets.indoor import INDOOR_CONFIG

    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--dataset", "indoor", "--sequence", "straight", "-n", "6", "--device",
                                   "cpu", "--no-plot", "--no-progress", "--out", str(out)])
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "config.json").read_text())
    for key, value in INDOOR_CONFIG["ga"].items():
        assert cfg["ga"][key] == value, key
