"""Commands as users type them: where results may go, what a re-run into a folder leaves, and the options
and inputs that used to fail late, with a traceback or with a silently wrong result.

Each bad input is one line on stderr and exit code 2, before any frame is run, and writes nothing.
Trees that hold KITTI data are links to the shared data in tmp_path: nothing is written near it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import one_line_error
from egoga import formats as fm
from egoga.cli import app
from egoga.errors import ConfigError, DataError

runner = CliRunner()


def _tree(path: Path) -> dict:
    """Every file under ``path`` (links followed no further than the tree) with its bytes."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
            and not p.is_symlink()}


@pytest.fixture
def kroot(kitti_root, tmp_path) -> Path:
    """A KITTI root of its own: a copy of the poses (small) and links to the shared sequences and times."""
    root = tmp_path / "kroot"
    root.mkdir()
    shutil.copytree(kitti_root / "poses", root / "poses")
    for name in ("sequences", "times"):
        if (kitti_root / name).is_dir():
            (root / name).symlink_to(kitti_root / name)
    return root


FAST = ["--device", "cpu", "--no-progress"]


def _run(out: Path, *args: str):
    return runner.invoke(app, ["run", "-n", "3", *FAST, "--out", str(out), *args])


# -- 1, 11. no results in an input ------------------------------------------------------------------

@pytest.mark.parametrize("where", [".", "poses", "poses/new", "..", "sequences/07"])
def test_experiment_kitti_refuses_an_out_in_or_around_its_root(kroot, where):
    """`experiment kitti -r R -o R` deleted R/poses (the results' poses/ replaced it whole)."""
    before = _tree(kroot)
    out = (kroot / where) if where != ".." else kroot.parent
    res = runner.invoke(app, ["experiment", "kitti", "-r", str(kroot), "-s", "07", "-n", "3", "--lut-sizes", "none",
                              "--baselines", "none", *FAST, "-o", str(out)])
    one_line_error(res, "--out", "choose a folder outside it")
    assert _tree(kroot) == before and {p.name for p in kroot.iterdir()} <= {"poses", "sequences", "times"}


def test_run_refuses_an_out_that_is_its_image_folder(kroot, tmp_path):
    """`run -d folder -r F -o F` wrote the trajectory plot among the frames, which the next run read."""
    folder = tmp_path / "f07"
    folder.mkdir()
    src = kroot / "sequences" / "07"
    for i in range(3):
        shutil.copy(src / "image_0" / f"{i:06d}.png", folder)
    p0 = next(line for line in (src / "calib.txt").read_text().splitlines() if line.startswith("P0:"))
    (folder / "calib.txt").write_text(f"{p0}\ncamera_height: 1.65\npitch: 0.0185\n")
    before = _tree(folder)
    run = ["run", "-d", "folder", "-r", str(folder), *FAST, "--no-plot"]
    one_line_error(runner.invoke(app, [*run, "-o", str(folder)]), "--out", "is the input")
    assert _tree(folder) == before
    # a folder of its own inside it is read by no later run (the frames are the folder's own files)
    for _ in range(2):
        res = runner.invoke(app, [*run, "--plot", "-o", str(folder / "results")])
        assert res.exit_code == 0, res.output
        assert json.loads((folder / "results" / "summary.json").read_text())["frames"] == 3
    # the shared sequences folder through the link is refused as the link's own
    res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(kroot), "-s", "07", "-n", "3", *FAST,
                              "-o", str(kroot.resolve() / "sequences" / "07" / "out")])
    one_line_error(res, "lies inside the sequences/ folder of the dataset root")


def test_lut_and_calibration_tables_are_refused_in_their_inputs(kroot, tmp_path):
    before = _tree(kroot)
    res = runner.invoke(app, ["lut", "build", "-r", str(kroot), "-x", "07", "-a", "2", "-o",
                              str(kroot / "poses" / "99.txt")])
    one_line_error(res, "--out", "lies inside")
    assert _tree(kroot) == before
    run = tmp_path / "run"
    assert _run(run).exit_code == 0
    summary = (run / "summary.json").read_bytes()
    for cmd in ("height", "axes"):
        res = runner.invoke(app, ["calibrate", cmd, str(run), "-o", str(run / "summary.json")])
        one_line_error(res, "--out", "lies inside the input")
        assert (run / "summary.json").read_bytes() == summary
    gt = kroot / "poses" / "07.txt"
    res = runner.invoke(app, ["eval", str(gt), str(gt), "--json", str(gt)])
    one_line_error(res, "--json", "is the input")
    assert _tree(kroot) == before


def test_check_out_path_compares_resolved_paths(tmp_path):
    root = tmp_path / "data"
    (root / "poses").mkdir(parents=True)
    link = tmp_path / "link"
    link.symlink_to(root)
    for out in (root, link, link / "poses", link / "poses" / "x", tmp_path):
        with pytest.raises(ConfigError, match="choose a folder outside it"):
            fm.check_out_path(out, roots=[root])
    fm.check_out_path(link / "results", roots=[root])  # read by no dataset
    with pytest.raises(ConfigError, match="lies inside the input"):  # an input read whole
        fm.check_out_path(link / "results", inputs=[root])
    fm.check_out_path(tmp_path / "results", [root, None], [root, None])  # beside it: fine
    fm.check_out_path(None, [root])


# -- 13. a re-run into a folder ---------------------------------------------------------------------

def test_a_rerun_replaces_every_file_of_the_previous_result(tmp_path):
    """06's summary stayed beside 07's poses, and an old trajectory plot after a --no-plot run."""
    out = tmp_path / "mix"
    assert _run(out, "-s", "07").exit_code == 0
    assert (out / "07_trajectory.png").is_file()
    assert _run(out, "-s", "06", "--no-plot").exit_code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["06_frames.csv", "06_poses.csv", "06_poses_kitti.txt", "06_poses_tum.txt", "config.json",
                     "summary.json"]
    assert json.loads((out / "summary.json").read_text())["files"] == names


def test_a_folder_with_files_egoga_did_not_write_is_refused_before_the_run(tmp_path):
    out = tmp_path / "mine"
    (out / "poses").mkdir(parents=True)
    (out / "poses" / "00.txt").write_text("a user's poses\n")
    (out / "notes.txt").write_text("a user's notes\n")
    before = _tree(out)
    one_line_error(_run(out), "not a previous egoga result", "notes.txt", "poses")
    assert _tree(out) == before and sorted(p.name for p in out.iterdir()) == ["notes.txt", "poses"]
    # a previous result with a file of the user's beside it: refused too, nothing replaced
    shutil.rmtree(out)
    assert _run(out).exit_code == 0
    (out / "notes.txt").write_text("a user's notes\n")
    before = _tree(out)
    one_line_error(_run(out), "not a previous egoga result", "notes.txt")
    assert _tree(out) == before
    # staged_folder itself refuses it (a folder filled while the run ran), before anything moves
    with pytest.raises(DataError, match="not a previous egoga result"):
        with fm.staged_folder(out) as tmp:
            fm.atomic_write_text(tmp / "summary.json", "{}")
    assert _tree(out) == before


def test_a_result_written_before_summaries_listed_their_files_is_replaced(tmp_path):
    """An earlier egoga's `run` and `experiment robustness` folders (summary.json with egoga_version but no
    `files`) own the fixed names those wrote; a new result replaces them, and a user's file beside them
    still refuses the folder."""
    out = tmp_path / "old"
    assert _run(out, "-s", "07").exit_code == 0
    summary = json.loads((out / "summary.json").read_text())
    del summary["files"]
    (out / "summary.json").write_text(json.dumps(summary))
    assert fm.previous_result(out) == {p.name for p in out.iterdir()}
    assert _run(out, "-s", "07", "--no-plot").exit_code == 0
    assert "07_trajectory.png" not in {p.name for p in out.iterdir()}
    rob = tmp_path / "rob"
    rob.mkdir()
    for name in ("robustness.md", "robustness.csv"):
        (rob / name).write_text("x\n")
    (rob / "summary.json").write_text(json.dumps({"egoga_version": "0.1.0", "experiment": "robustness"}))
    assert fm.previous_result(rob) == {"robustness.md", "robustness.csv", "summary.json"}
    (rob / "notes.txt").write_text("a user's notes\n")
    with pytest.raises(DataError, match="not a previous egoga result .*notes.txt"):
        fm.previous_result(rob)


def test_an_empty_folder_takes_the_results(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert _run(out, "--no-plot").exit_code == 0
    assert len(list(out.iterdir())) == 6


# -- 14. an --out or --segments that cannot work fails before the run -------------------------------

def test_a_file_or_unwritable_out_and_bad_segments_fail_before_any_frame(tmp_path, monkeypatch):
    from egoga import pipeline

    def no_frames(self):
        raise AssertionError("the run started")

    monkeypatch.setattr(pipeline.OdometryPipeline, "run", no_frames)
    afile = tmp_path / "afile"
    afile.write_text("x\n")
    one_line_error(_run(afile), "exists and is not a folder")
    one_line_error(_run(afile / "out"), "is not a folder")
    for bad, what in (("0", "positive"), ("10,10", "twice"), ("10,nan", "positive")):
        one_line_error(_run(tmp_path / "s", "--segments", bad), what)
    monkeypatch.setattr(fm.os, "access", lambda *a, **k: False)  # tests run as root: every folder is writable
    one_line_error(_run(tmp_path / "new" / "out"), "is not writable")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


# -- 2. the LUT ablation when no segment fits ---------------------------------------------------------

def test_lut_ablation_plot_says_no_segment_fits(tmp_path):
    from PIL import Image

    from egoga import plots

    nan = float("nan")
    for speeds in ([100.0, 50.0], [nan, nan]):
        plots.plot_lut_ablation(tmp_path / "a.png", [16, 64], [nan, nan], [nan, nan], speeds)
        with Image.open(tmp_path / "a.png") as im:
            assert im.format == "PNG"
    plots.plot_lut_ablation(tmp_path / "b.png", [16], [nan], [1.0], [nan])


def test_experiment_kitti_writes_its_ablation_when_no_segment_fits(kroot, tmp_path):
    """It crashed in the ablation plot after every run (a log axis over all-NaN t_err)."""
    out = tmp_path / "ek"
    args = ["experiment", "kitti", "-r", str(kroot), "-s", "07", "-n", "3", "--baselines", "none", *FAST]
    res = runner.invoke(app, [*args, "--lut-sizes", "16", "--segments", "1000", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "lut_ablation.png").is_file() and "lut_ablation.md" in res.stdout
    # without an ablation the final line names no lut_ablation.md
    res = runner.invoke(app, [*args, "--lut-sizes", "none", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert not (out / "lut_ablation.md").exists() and "lut_ablation.md" not in res.stdout


# -- 3, 4, 5. robustness levels ------------------------------------------------------------------------

@pytest.fixture
def no_run(monkeypatch):
    """Fail the test if a run starts: the input must be refused before."""
    from egoga import pipeline

    def run(self):
        raise AssertionError("the run started")

    monkeypatch.setattr(pipeline.OdometryPipeline, "run", run)


def _robustness(out: Path, *args: str):
    return runner.invoke(app, ["experiment", "robustness", *FAST, "-o", str(out), *args])


@pytest.mark.parametrize("levels, what", [
    ("drop=inf", "drop takes finite numbers"), ("drop=nan", "drop takes finite numbers"),
    ("washout=nan", "washout takes finite numbers"), ("noise=inf", "noise takes finite numbers"),
    ("noise=5;noise=10", "noise is given twice"), ("blur=4,4", "lists a level twice"),
    ("speedup=50", "speedup=50 leaves 1 of the 6 frames"), ("drop=2;speedup=6", "speedup=6 leaves 1 of the 6"),
])
def test_robustness_levels_are_refused_before_the_first_run(tmp_path, no_run, levels, what):
    one_line_error(_robustness(tmp_path / "rob", "-n", "6", "--levels", levels), what)
    assert list(tmp_path.iterdir()) == []


def test_robustness_of_one_frame_is_refused_before_the_first_run(kroot, tmp_path, no_run):
    res = _robustness(tmp_path / "rob", "-d", "kitti", "-r", str(kroot), "-s", "07", "-n", "1", "--levels", "noise=5")
    one_line_error(res, "the clean run leaves 1 of the 1 frames")


# -- 6, 9. config values ---------------------------------------------------------------------------------

@pytest.mark.parametrize("section, key, value, what", [
    ("bev", "mode", [], "bev.mode must be"), ("bev", "mode", {}, "bev.mode must be"),
    ("bev", "mode", 1, "bev.mode must be"), ("lut", "path", "", "lut.path must be"),
    ("lut", "path", "  ", "lut.path must be"), ("camera", "height", 0.0, "camera.height must be a finite number > 0"),
    ("camera", "height", -1.65, "camera.height must be a finite number > 0"),
    ("rotation", "source", ["image"], "rotation.source must be"), ("odometry", "lateral", {}, "odometry.lateral"),
    ("rotation", "lock", [["dtheta"]], "rotation.lock must be"),
])
def test_config_values_of_the_wrong_type_are_config_errors(tmp_path, section, key, value, what):
    """{"bev": {"mode": []}} raised TypeError (unhashable) where a ConfigError was due."""
    p = tmp_path / "cfg.json"
    p.write_text(json.dumps({section: {key: value}}))
    from egoga import config as config_mod

    with pytest.raises(ConfigError, match=what):
        config_mod.load_config(p)
    one_line_error(_run(tmp_path / "out", "-c", str(p)), what)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["cfg.json"]


def test_a_relative_lut_path_is_the_config_files_and_written_back_absolute(tmp_path, monkeypatch):
    """lut.path resolved against the working directory and was written back relative to config.json."""
    from egoga import config as config_mod
    from egoga import lut as lut_mod

    cfgdir = tmp_path / "cfg"
    cfgdir.mkdir()
    rng = np.random.default_rng(0)
    motions = np.column_stack([rng.uniform(0.5, 1.5, 40), rng.normal(0, 0.01, 40), rng.normal(0, 0.01, 40)])
    lut_mod.build_lut(motions, 0.1, 4).save(cfgdir / "mylut.csv")
    (cfgdir / "rel.toml").write_text('[lut]\npath = "mylut.csv"\n')
    elsewhere = tmp_path / "work"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    cfg = config_mod.load_config(Path("../cfg/rel.toml"))
    assert cfg["lut"]["path"] == str((cfgdir / "mylut.csv").resolve())
    assert _run(tmp_path / "r1", "-c", "../cfg/rel.toml", "--no-plot").exit_code == 0
    written = json.loads((tmp_path / "r1" / "config.json").read_text())
    assert written["lut"]["path"] == str((cfgdir / "mylut.csv").resolve())
    monkeypatch.chdir(tmp_path)  # the written config runs from anywhere
    res = _run(tmp_path / "r2", "-c", str(tmp_path / "r1" / "config.json"), "--no-plot")
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "r2" / "summary.json").read_text())["lut_size"] == 4


# -- 7. sequence names in the leave-one-out -------------------------------------------------------------

def _scale_run(folder: Path, sequence: str, est: float) -> Path:
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps({
        "egoga_version": "test", "sequence": sequence, "pairs": 10, "files": ["summary.json"],
        "scale": {"estimated_path_m": est, "gt_path_m": 100.0}, "attitude": {"height_m": 1.65}}))
    return folder


def test_an_exclude_of_6_leaves_out_06(kroot, tmp_path):
    """kitti_height("6") kept 06's own record: `lut build -x 6` and `-x 06` built other LUTs."""
    from egoga import calibration

    assert calibration.kitti_height("6") == calibration.kitti_height("06") == calibration.kitti_height(6)
    assert "06" not in calibration.kitti_height("6")[1]
    assert calibration.kitti_axes_pitch("7") == calibration.kitti_axes_pitch("07")
    luts = []
    for x in ("6", "06"):
        out = tmp_path / f"lut{x}.csv"
        res = runner.invoke(app, ["lut", "build", "-r", str(kroot), "-x", x, "-a", "2", "-o", str(out)])
        assert res.exit_code == 0 and "warning" not in res.stderr, res.output
        luts.append(out.read_bytes())
    assert luts[0] == luts[1]
    runs = [_scale_run(tmp_path / "run07", "07", 101.0), _scale_run(tmp_path / "run00", "00", 99.0)]
    res = runner.invoke(app, ["calibrate", "height", *map(str, runs), "-x", "7"])
    assert res.exit_code == 0 and "warning" not in res.stderr, res.output
    assert "effective camera height from 00:" in res.stdout


def test_an_exclude_that_names_nothing_is_warned(kroot, tmp_path):
    res = runner.invoke(app, ["lut", "build", "-r", str(kroot), "-x", "99", "-a", "2", "-o", str(tmp_path / "l.csv")])
    assert res.exit_code == 0, res.output
    assert "warning: --exclude 99:" in res.stderr and "none is left out" in res.stderr
    runs = [_scale_run(tmp_path / "run07", "07", 101.0), _scale_run(tmp_path / "run00", "00", 99.0)]
    res = runner.invoke(app, ["calibrate", "height", *map(str, runs), "-x", "6"])
    assert res.exit_code == 0, res.output
    assert "warning: --exclude 6: no run is of that sequence" in res.stderr
    assert "effective camera height from 00, 07:" in res.stdout


# -- 8. experiment kitti with frames dropped by the config ----------------------------------------------

def test_experiment_kitti_scores_the_disturbed_frames(kroot, tmp_path):
    """With disturb.drop_every the ground truth was the undisturbed dataset's: a failure after every run."""
    cfg = tmp_path / "drop2.json"
    cfg.write_text(json.dumps({"disturb": {"drop_every": 2}}))
    out = tmp_path / "ek"
    res = runner.invoke(app, ["experiment", "kitti", "-r", str(kroot), "-s", "07", "-n", "12", "--baselines",
                              "phase_bev", "--lut-sizes", "none", *FAST, "-c", str(cfg), "-o", str(out)])
    assert res.exit_code == 0, res.output
    for method in ("gt", "egoga", "phase_bev"):
        assert len(fm.read_kitti_poses(out / "poses" / method / "07.txt")) == 6  # 12 frames, every 2nd dropped
    gt = fm.read_kitti_poses(kroot / "poses" / "07.txt")
    np.testing.assert_array_equal(fm.read_kitti_poses(out / "poses" / "gt" / "07.txt"), gt[0:12:2])
    cfg.write_text(json.dumps({"disturb": {"speedup": 20}}))
    res = runner.invoke(app, ["experiment", "kitti", "-r", str(kroot), "-s", "07", "-n", "12", "--baselines",
                              "none", "--lut-sizes", "none", *FAST, "-c", str(cfg), "-o", str(tmp_path / "e2")])
    one_line_error(res, "needs at least 2 frames, has 1 of its 12 once disturbed")


# -- 10. calibrate lateral on a drive that hardly turns ---------------------------------------------------

def test_calibrate_lateral_refuses_a_drive_that_turns_too_little(kitti_root, tmp_path):
    """A nearly straight drive printed a lever arm of 6.3 m (only a yaw range under 1e-3 rad was refused)."""
    from egoga.datasets.kitti import fit_lateral

    T = fm.read_kitti_poses(kitti_root / "poses" / "00.txt")[:50]  # 00's start: straight, 0.2 deg of yaw
    p = tmp_path / "straight.txt"
    fm.write_kitti_poses(p, T)
    res = runner.invoke(app, ["calibrate", "lateral", str(p)])
    msg = one_line_error(res, "the drive turns too little to fit the lever arm", "49 moving pairs")
    assert "lever arm 6" not in res.stdout and "all:" not in res.stdout, msg
    m = np.column_stack([np.full(40, 1.0), np.zeros(40), np.full(40, 0.001)])  # a slow arc: sum 4e-5 rad²
    assert fit_lateral(m) is None
    res = runner.invoke(app, ["calibrate", "lateral", str(kitti_root / "poses" / "00.txt")])  # 00 turns enough
    assert res.exit_code == 0 and "all: lever arm 0.8" in res.stdout, res.output


# -- 12. only NN.txt in poses/ is a sequence --------------------------------------------------------------

def test_only_kitti_pose_file_names_are_sequences(kroot, tmp_path):
    """Any *.txt in poses/ was taken as a sequence: a note, or a result written there, broke every run."""
    from egoga import lut as lut_mod

    (kroot / "poses" / "notes.txt").write_text("my notes\n")
    shutil.copy(kroot / "poses" / "07.txt", kroot / "poses" / "07_poses_kitti.txt")
    names = [f.name for f in lut_mod.leave_one_out_sources(kroot / "poses", "06")]
    assert "notes.txt" not in names and "07_poses_kitti.txt" not in names and "06.txt" not in names
    assert names == sorted(p.name for p in (kroot / "poses").iterdir() if p.stem.isdigit() and p.stem != "06")
    out = tmp_path / "r"
    assert _run(out, "-d", "kitti", "-r", str(kroot), "-s", "07", "--no-plot").exit_code == 0
    assert not any("notes" in s or "_poses_kitti" in s for s in json.loads((out / "summary.json").read_text())
                   ["lut_sources"])


# -- 15. LUT files ------------------------------------------------------------------------------------------

def _lut_file(tmp_path: Path) -> Path:
    from egoga import lut as lut_mod

    rng = np.random.default_rng(1)
    motions = np.column_stack([rng.uniform(0.5, 1.5, 40), rng.normal(0, 0.01, 40), rng.normal(0, 0.01, 40)])
    p = tmp_path / "lut.csv"
    lut_mod.build_lut(motions, 0.1, 8).save(p)
    return p


def test_a_truncated_lut_file_is_refused(tmp_path):
    """The `# k:` header was ignored: a file cut short read as a smaller LUT."""
    from egoga import lut as lut_mod

    p = _lut_file(tmp_path)
    assert lut_mod.load_lut(p).k == 8
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(DataError, match="holds 5 entries but its header says k: 8"):
        lut_mod.load_lut(p)
    one_line_error(_run(tmp_path / "out", "--lut", str(p)), "holds 5 entries but its header says k: 8")
    p.write_text("\n".join(line if not line.startswith("# k:") else "# k: eight" for line in lines) + "\n")
    with pytest.raises(DataError, match="malformed entry count 'eight'"):
        lut_mod.load_lut(p)
    p.write_text("\n".join(line for line in lines if not line.startswith("# k:")) + "\n")
    assert lut_mod.load_lut(p).k == 8  # a file without the header: as many as it holds


@pytest.mark.parametrize("count", ["1e300", "9223372036854775808", "0", "2.5", "-1"])
def test_a_lut_count_out_of_int64_is_refused(tmp_path, count):
    """count=1e300 overflowed to int64's minimum."""
    from egoga import lut as lut_mod

    p = tmp_path / "big.csv"
    p.write_text(f"{lut_mod.LUT_MAGIC}\n{','.join(lut_mod.LUT_COLUMNS)}\n1,0,0,0,10,0.1,{count}\n")
    with pytest.raises(DataError, match="count a positive integer below 2\\^63"):
        lut_mod.load_lut(p)
    p.write_text(f"{lut_mod.LUT_MAGIC}\n{','.join(lut_mod.LUT_COLUMNS)}\n1,0,0,0,10,0.1,9223372036854774784\n")
    assert lut_mod.load_lut(p).count[0] == 9223372036854774784  # the largest double below 2^63


# -- 16. non-finite poses in the metrics ----------------------------------------------------------------------

@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_metrics_refuse_non_finite_poses(bad):
    """ate_se2 / align_se2 raised numpy's LinAlgError on a NaN pose."""
    from egoga import metrics

    p = np.zeros((5, 3))
    p[:, 0] = np.arange(5.0)
    q = p.copy()
    q[2, 1] = bad
    for f in (metrics.ate_se2, metrics.align_se2, metrics.motion_errors):
        with pytest.raises(ConfigError, match="row 2 of 5 is not finite"):
            f(q, p)
        with pytest.raises(ConfigError, match="gt.*row 2 of 5 is not finite"):
            f(p, q)
    with pytest.raises(ConfigError, match="is not finite"):
        metrics.path_length(q)


# -- the mounting of a road camera given by numbers ----------------------------------------------------------

def test_road_mounting_out_of_range_is_refused(kroot, tmp_path):
    """`lut build --pitch 3`, `--camera-height 0`, `eval --pitch 3`, `calibrate lateral --pitch 100` ran on."""
    gt = str(kroot / "poses" / "07.txt")
    lut = ["lut", "build", "-r", str(kroot), "-x", "07", "-a", "2", "-o", str(tmp_path / "l.csv")]
    for args, what in (
            (lut + ["--pitch", "3"], "camera pitch must be a finite angle of at most 0.5 rad"),
            (lut + ["--camera-height", "0"], "camera height must be a finite height above the road"),
            (lut + ["--camera-height", "-1.65"], "camera height must be"),
            (["eval", gt, gt, "--pitch", "3"], "camera.pitch must be a finite number in [-pi/2, pi/2]"),
            (["eval", gt, gt, "--pitch", "nan"], "camera.pitch must be"),
            (["eval", gt, gt, "--camera-height", "0"], "camera.height must be a finite number > 0"),
            (["calibrate", "lateral", gt, "--pitch", "100"], "camera pitch must be"),
            (["calibrate", "lateral", gt, "--roll", "-1"], "camera roll must be")):
        one_line_error(runner.invoke(app, args), what)
    assert list(tmp_path.iterdir()) == [kroot]
    from egoga import trajectory

    with pytest.raises(ConfigError, match="> 0 m"):
        trajectory.T_vehicle_camera(trajectory.level_mounting_rotation(), 0.0)
    res = runner.invoke(app, ["eval", gt, gt, "--pitch", "0.0185"])
    assert res.exit_code == 0, res.output
    # a floor camera looking straight down (egoga's indoor runs) is scored at its own mounting
    res = runner.invoke(app, ["eval", gt, gt, "--pitch", repr(np.pi / 2), "--camera-height", "0.5"])
    assert res.exit_code == 0, res.output


def test_lut_build_on_a_root_of_first_frames_without_times(kroot, tmp_path):
    """`lut build` took a sequence folder's times.txt, which covers only the frames shipped (the first 51 of
    06), for the whole pose file's, and failed on a root without times/. It now passes over a times.txt shorter
    than its poses and takes 0.1 s, as the runs' own LUT does (datasets.kitti.full_times); with times/ the
    LUT's intervals are KITTI's own (measured 0.1036-0.1040 s a frame), within 5 % of that."""
    from egoga import lut as lm

    shutil.rmtree(kroot / "poses")
    (kroot / "poses").mkdir()
    for s in ("00", "06"):
        shutil.copy(Path(kroot / "sequences").resolve().parent / "poses" / f"{s}.txt", kroot / "poses")
    with_times = tmp_path / "with.csv"
    res = runner.invoke(app, ["lut", "build", "-r", str(kroot), "-x", "07", "-a", "3", "-o", str(with_times)])
    assert res.exit_code == 0, res.output
    (kroot / "times").unlink()
    without = tmp_path / "without.csv"
    res = runner.invoke(app, ["lut", "build", "-r", str(kroot), "-x", "07", "-a", "3", "-o", str(without)])
    assert res.exit_code == 0, res.output
    a, b = lm.load_lut(with_times), lm.load_lut(without)
    assert a.k == b.k == 8 and np.all(b.dt == 0.1)
    np.testing.assert_allclose(a.dt, b.dt, rtol=0.05)
    assert np.all(a.dt > 0.101)  # read from times/
