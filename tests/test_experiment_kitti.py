"""``egoga experiment kitti`` on the shared KITTI subsets: every file, one table row per sequence
present, numbers that agree with the pose files written, plots that are real images; the baselines
return one pose per frame."""

from __future__ import annotations

import csv
import importlib.util
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from egoga import formats
from egoga import metrics as mt
from egoga.cli import app

runner = CliRunner()
N_FRAMES = 12
HAVE_BASELINES = importlib.util.find_spec("egoga.baselines") is not None
BASELINE_NAMES = ("orb_vo", "ecc_bev", "phase_bev") if HAVE_BASELINES else ()


def _present(root) -> list[str]:
    """Sequences with images and ground truth, found independently of the code under test."""
    return sorted(d.name for d in (root / "sequences").iterdir()
                  if (d / "image_0").is_dir() and (root / "poses" / f"{d.name}.txt").exists())


def _rows(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def experiment(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "results"
    res = runner.invoke(app, ["experiment", "kitti", "--root", str(kitti_root), "--out", str(out),
                              "--max-frames", str(N_FRAMES), "--lut-sizes", "16,64", "--device", "cpu",
                              "--baselines", ",".join(BASELINE_NAMES) or "none", "--no-progress"])
    assert res.exit_code == 0, res.output
    return out, res.stdout, _present(kitti_root)


@pytest.mark.kitti
def test_every_file_is_written(experiment):
    out, stdout, seqs = experiment
    methods = ["egoga", *BASELINE_NAMES]
    expected = {"table2.md", "table2.csv", "table3.md", "table3.csv", "lut_ablation.md", "lut_ablation.csv",
                "lut_ablation.png", "all_error_vs_distance.png", "config.json", "summary.json", "poses"}
    expected |= {f"{s}_{kind}.png" for s in seqs for kind in ("trajectory", "error_vs_distance")}
    assert {p.name for p in out.iterdir()} == expected  # and no temporary folder left behind
    assert {p.name for p in (out / "poses").iterdir()} == {"gt", *methods}
    for m in ["gt", *methods]:
        for s in seqs:
            assert len(formats.read_kitti_poses(out / "poses" / m / f"{s}.txt")) == N_FRAMES
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sequences"] == seqs and set(summary["methods"]) == set(methods)
    assert sorted(summary["files"]) == sorted(expected)
    assert f"results in {out}" in stdout.replace("\n", "")


@pytest.mark.kitti
def test_table2_rows_are_the_sequences_and_agree_with_the_pose_files(experiment, kitti_root):
    out, _, seqs = experiment
    rows = _rows(out / "table2.csv")
    assert [r["sequence"] for r in rows] == seqs + ["all"]
    md = (out / "table2.md").read_text()
    # the shared subsets are < 800 m: the 10-50 m lengths, named in the table
    assert "KITTI devkit t_err [%] / r_err [deg/100 m], segments 10–50 m every 10 frames" in md
    assert "| planar ATE [m] | planar RPE trans [m] | planar RPE rot [deg] |" in md  # SE(2) poses, as evo's
    assert sum(line.startswith("| ") for line in md.splitlines()) == 1 + len(seqs) + 1  # header, rows, all
    pairs = []
    for r in rows[:-1]:
        gt = formats.read_kitti_poses(kitti_root / "poses" / f"{r['sequence']}.txt")[:N_FRAMES]
        est = formats.read_kitti_poses(out / "poses" / "egoga" / f"{r['sequence']}.txt")
        pairs.append((gt, est))
        k = mt.kitti_segment_errors(gt, est, lengths=(10, 20, 30, 40, 50))
        assert int(r["frames"]) == N_FRAMES and r["device"] == "cpu" and float(r["pairs_per_s"]) > 0
        assert int(r["segments"]) == k["segments"]
        if k["segments"]:
            assert float(r["t_err_pct"]) == pytest.approx(k["t_err_pct"], rel=1e-9)
            assert float(r["r_err_deg_per_100m"]) == pytest.approx(k["r_err_deg_per_100m"], rel=1e-6)
        else:  # a path shorter than 10 m: no number rather than a made-up one
            assert r["t_err_pct"] == ""
        assert float(r["path_m"]) > 0 and float(r["ate_rmse_m"]) >= 0
    pooled = mt.kitti_segment_errors_pooled(pairs, lengths=(10, 20, 30, 40, 50))
    assert pooled["segments"] > 0
    assert float(rows[-1]["t_err_pct"]) == pytest.approx(pooled["t_err_pct"], rel=1e-9)
    assert int(rows[-1]["frames"]) == N_FRAMES * len(seqs)


@pytest.mark.kitti
def test_table3_and_ablation(experiment):
    out, _, seqs = experiment
    methods = ["egoga", *BASELINE_NAMES]
    rows = _rows(out / "table3.csv")
    assert [(r["method"], r["sequence"]) for r in rows] == [(m, s) for m in methods for s in seqs + ["all"]]
    assert all(float(r["pairs_per_s"]) > 0 for r in rows)
    t2_all = _rows(out / "table2.csv")[-1]
    eg_all = next(r for r in rows if r["method"] == "egoga" and r["sequence"] == "all")
    assert eg_all["t_err_pct"] == t2_all["t_err_pct"]  # one scoring for both tables
    md = (out / "table3.md").read_text()
    assert "segments 10–50 m every 10 frames" in md and "| all planar ATE [m] |" in md
    assert all(f"| {m} |" in md for m in methods)

    abl = [r for r in _rows(out / "lut_ablation.csv") if r["sequence"] == "all"]
    assert [(r["lut_size"], r["alpha"], r["population"]) for r in abl] == [("16", "4", "16"), ("64", "6", "64")]
    # K = 64 with population 64 is the main run's setting: reused, so it scores the same
    assert abl[1]["reused_main_run"] == "True" and abl[1]["t_err_pct"] == t2_all["t_err_pct"]
    assert abl[0]["lut_seeds"] == "7" and abl[1]["lut_seeds"] == "55"  # population minus 8 prior seeds, 1 zero seed
    assert "population = K" in (out / "lut_ablation.md").read_text()


@pytest.mark.kitti
def test_plots_are_images_worth_looking_at(experiment):
    import matplotlib.image as mpimg

    out, _, seqs = experiment
    no_segments = {r["sequence"] for r in _rows(out / "table2.csv") if r["segments"] == "0"}
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 2 * len(seqs) + 2
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(p)
        assert img.shape[0] >= 400 and img.shape[1] >= 400, p.name
        rgb = img[..., :3].reshape(-1, 3)
        assert rgb.std() > 0.05, p.name  # not a blank canvas
        if p.name.split("_")[0] in no_segments and "error_vs_distance" in p.name:
            continue  # a path shorter than the shortest segment: axes and a note, no line
        # something besides white, black and grey: the coloured estimate lines
        assert np.mean(np.ptp(rgb, axis=1) > 0.3) > 1e-4, p.name


def test_bad_arguments_stop_before_running(tmp_path):
    def run(*extra):
        return runner.invoke(app, ["experiment", "kitti", "--out", str(tmp_path / "o"), *extra])

    res = run("--root", str(tmp_path / "nowhere"))
    assert res.exit_code == 2 and "sequences folder not found" in res.output
    (tmp_path / "k" / "sequences" / "00" / "image_0").mkdir(parents=True)
    (tmp_path / "k" / "poses").mkdir()
    res = run("--root", str(tmp_path / "k"))
    assert res.exit_code == 2 and "no sequence with both images" in res.output
    (tmp_path / "k" / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    res = run("--root", str(tmp_path / "k"), "--lut-sizes", "16,48", "--baselines", "none")
    assert res.exit_code == 2 and "powers of two" in res.output
    res = run("--root", str(tmp_path / "k"), "--baselines", "libviso2", "--lut-sizes", "none")
    assert res.exit_code == 2 and ("unknown baseline" in res.output or "not available" in res.output)
    assert not (tmp_path / "o").exists()


@pytest.mark.kitti
def test_failure_writes_nothing(kitti_root, tmp_path, monkeypatch):
    from egoga import plots
    from egoga.experiments.kitti import run_kitti_experiment

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "plot_error_vs_length", broken)
    out = tmp_path / "o"
    with pytest.raises(Exception, match="No space left"):
        run_kitti_experiment(kitti_root, out, sequences=["06"], lut_sizes=(), baselines=(), max_frames=3,
                             device="cpu")
    assert not out.exists()  # not even the folder: it is created with the results


@pytest.mark.kitti
@pytest.mark.skipif(not HAVE_BASELINES, reason="egoga.baselines is not in this tree yet")
@pytest.mark.parametrize("name", ["orb_vo", "ecc_bev", "phase_bev"])
def test_baselines_return_one_pose_per_frame(kitti_root, name):
    from egoga import config as config_mod
    from egoga import trajectory as tr
    from egoga.baselines import BASELINES
    from egoga.datasets import open_dataset

    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=6)
    res = BASELINES[name](ds, config_mod.load_config(None, {"device": "cpu"})).run(progress=False)
    assert res.poses.shape == (6, 3) and res.motions.shape == (5, 3) and len(res.flags) == 5
    np.testing.assert_array_equal(res.poses[0], 0.0)
    np.testing.assert_allclose(tr.compose_motions(res.motions), res.poses, atol=1e-9)
    assert res.seconds > 0 and np.all(np.isfinite(res.poses))
    # 06 drives ~1.2 m/frame straight ahead: a working baseline moves forward
    assert 0.5 < res.poses[-1, 0] / 5 < 2.0
