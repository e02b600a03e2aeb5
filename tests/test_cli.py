"""The ``egoga`` command line (typer's CliRunner, in process) and config files (TOML, JSON, --config)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from egoga import __version__, formats
from egoga import config as config_mod
from egoga.cli import app
from egoga.errors import ConfigError

runner = CliRunner()


def _invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_run_synthetic_default(tmp_path, monkeypatch):
    """No dataset arguments: the built-in synthetic sequence, results under ./results/<seq>_<time>."""
    monkeypatch.chdir(tmp_path)
    res = _invoke("run", "-n", 6, "--device", "cpu")
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "egoga - synthetic synthetic00" in out
    assert "pairs/s" in out and "frames" in out
    assert "forward error" in out  # ground truth known: the error rows are shown
    dirs = list((tmp_path / "results").iterdir())
    assert len(dirs) == 1 and dirs[0].name.startswith("synthetic00_")
    assert f"results in {dirs[0].relative_to(tmp_path)}" in out.replace("\n", "")
    files = sorted(p.name for p in dirs[0].iterdir())
    assert "synthetic00_trajectory.png" in files  # --plot is the default
    s = json.loads((dirs[0] / "summary.json").read_text())
    assert s["frames"] == 6 and s["dataset"] == "synthetic" and s["lut_size"] == 64
    assert f"{s['frames']}" in out and f"{s['pairs_per_s']:.1f}" in out
    assert len((dirs[0] / "synthetic00_poses_kitti.txt").read_text().splitlines()) == 6


def test_info():
    import egoga

    res = _invoke("info")
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0] == f"egoga {__version__}"
    assert f"built with CUDA: {egoga.built_with_cuda()}" in lines
    assert f"CUDA device usable: {egoga.has_cuda()}" in lines


def test_help_lists_commands():
    res = _invoke("--help")
    assert res.exit_code == 0
    for cmd in ("run", "info", "lut"):
        assert cmd in res.stdout


@pytest.mark.parametrize("cmd, shown", [
    (("eval",), ("KITTI segment lengths [m]", "[default: the devkit's 100-800 m", "positive down [rad]")),
    (("lut", "build"), ("above the road [m] [default: the effective height", "positive down [rad]")),
])
def test_help_keeps_its_units_and_defaults(cmd, shown):
    """Square brackets in the help (units, a default said in words) are text, not markup to drop: with rich
    markup on, "[m]" and "[default: ...]" vanished from every option's help."""
    import re

    res = _invoke(*cmd, "--help")
    assert res.exit_code == 0, res.output
    text = re.sub(r"\s+", " ", res.stdout)
    for s in shown:
        assert s in text, (s, text[:2000])


# -- config files --------------------------------------------------------------------------------

TOML = """\
device = "cpu"
[ga]
population = 32
seed = 3
[bev]
res = 0.2
[lut]
seed = 1
"""


def test_toml_and_json_files_load(tmp_path):
    t = tmp_path / "c.toml"
    t.write_text(TOML)
    cfg = config_mod.load_config(t)
    assert cfg["device"] == "cpu" and cfg["ga"]["population"] == 32 and cfg["ga"]["seed"] == 3
    assert cfg["bev"]["res"] == 0.2 and cfg["lut"]["seed"] == 1
    default = config_mod.default_config()
    assert cfg["ga"]["max_iter"] == default["ga"]["max_iter"]  # untouched keys keep their defaults
    assert cfg["bev"]["x_max"] == default["bev"]["x_max"]
    assert config_mod.lut_size(cfg) == 32  # K follows the population when lut.alpha is unset

    j = tmp_path / "c.json"
    j.write_text(json.dumps({"device": "cpu", "ga": {"population": 32, "seed": 3}, "bev": {"res": 0.2},
                             "lut": {"seed": 1}}))
    assert config_mod.load_config(j) == cfg

    # command-line overrides beat the file; the file's values are validated too
    assert config_mod.load_config(t, {"ga": {"seed": 9}})["ga"]["seed"] == 9
    j.write_text(json.dumps({"ga": {"population": 48}}))
    with pytest.raises(ConfigError, match="ga.population must be a power of two"):
        config_mod.load_config(j)


def test_run_with_toml_config(tmp_path):
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(TOML)
    out = tmp_path / "out"
    res = _invoke("run", "-n", 4, "--config", cfg_path, "--out", out, "--no-plot")
    assert res.exit_code == 0, res.output
    written = json.loads((out / "config.json").read_text())
    assert written["ga"]["population"] == 32 and written["ga"]["seed"] == 3 and written["bev"]["res"] == 0.2
    assert written["device"] == "cpu"
    s = json.loads((out / "summary.json").read_text())
    assert s["lut_size"] == 32 and s["device"] == "cpu" and s["frames"] == 4


def test_resolved_config_feeds_back_through_cli(tmp_path):
    """config.json of a run, given back with --config, reproduces the run bit for bit."""
    a, b = tmp_path / "a", tmp_path / "b"
    res = _invoke("run", "-n", 5, "--device", "cpu", "--out", a, "--no-plot", "--segments", "1,2")
    assert res.exit_code == 0, res.output
    res = _invoke("run", "-n", 5, "--config", a / "config.json", "--out", b, "--no-plot", "--segments", "1,2")
    assert res.exit_code == 0, res.output
    assert json.loads((a / "config.json").read_text()) == json.loads((b / "config.json").read_text())
    _, _, pa = formats.read_csv(a / "synthetic00_poses.csv")
    _, _, pb = formats.read_csv(b / "synthetic00_poses.csv")
    assert len(pa) == 5 and np.array_equal(pa, pb)
    # --segments reaches the KITTI evaluation (the 5-frame path is ~4 m)
    k = json.loads((a / "summary.json").read_text())["kitti"]
    assert k["lengths"] == [1.0, 2.0] and k["segments"] > 0


def test_bad_device_and_segments(tmp_path):
    res = _invoke("run", "-n", 3, "--device", "tpu", "--out", tmp_path / "o")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "error: device must be one of auto, cpu, cuda or cuda:N (N a CUDA device's ordinal), got 'tpu'"]
    res = _invoke("run", "-n", 3, "--segments", "10,x", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "--segments" in res.stderr
    assert not (tmp_path / "o").exists()


def test_camera_option_is_checked(tmp_path):
    """--camera names a KITTI image folder: refused, with exit 2 and no output, for another dataset or
    another name."""
    res = _invoke("run", "-n", 3, "--camera", "image_2", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "--camera applies to the kitti dataset only" in res.output
    res = _invoke("run", "-d", "kitti", "-r", tmp_path, "-s", "00", "--camera", "image_9", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "image_0, image_1, image_2, image_3" in res.output
    assert not (tmp_path / "o").exists()


def test_missing_config_file(tmp_path):
    res = _invoke("run", "--config", tmp_path / "nope.toml", "--out", tmp_path / "o")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [f"error: {tmp_path / 'nope.toml'}: config file not found"]


def test_a_runs_config_names_its_lut_by_absolute_path(tmp_path, monkeypatch):
    """`--lut` relative to where the run was started: config.json holds the absolute path, so feeding it
    back from another folder finds the same file (it read "run/lut.csv" before, not found from there)."""
    from egoga import lut as lut_mod

    rng = np.random.default_rng(4)
    motions = np.column_stack([rng.uniform(0.3, 1.2, 200), rng.normal(0, 0.01, 200), rng.normal(0, 0.01, 200)])
    (tmp_path / "run").mkdir()
    lut_mod.build_lut(motions, np.full(200, 0.1), k=8, seed=0).save(tmp_path / "run" / "lut.csv")
    monkeypatch.chdir(tmp_path)
    res = _invoke("run", "-n", 3, "--device", "cpu", "--no-plot", "--lut", "run/lut.csv", "--out", "run/a")
    assert res.exit_code == 0, res.output
    cfg = json.loads((tmp_path / "run" / "a" / "config.json").read_text())
    assert cfg["lut"]["path"] == str(tmp_path / "run" / "lut.csv")
    import hashlib  # and the summary records what the file held

    summary = json.loads((tmp_path / "run" / "a" / "summary.json").read_text())
    assert summary["lut_file_sha256"] == hashlib.sha256((tmp_path / "run" / "lut.csv").read_bytes()).hexdigest()
    monkeypatch.chdir(tmp_path / "run")
    res = _invoke("run", "-n", 3, "--no-plot", "--config", "a/config.json", "--out", "b")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run" / "b" / "synthetic00_poses_kitti.txt").read_text() == \
        (tmp_path / "run" / "a" / "synthetic00_poses_kitti.txt").read_text()


@pytest.mark.parametrize("args", [("-a", "-1"), ("-a", "13"), ("--seed", "-5")])
def test_lut_build_options_out_of_range_exit_2(tmp_path, args):
    res = _invoke("lut", "build", "--root", tmp_path, "--out", tmp_path / "l.csv", *args)
    assert res.exit_code == 2 and "Invalid value" in res.output  # not a traceback from 1 << -1 or k-means
    assert not (tmp_path / "l.csv").exists()


def test_lut_file_errors_through_cli(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_text("dx,dy,dtheta\n1,0,0\n")
    res = _invoke("run", "-n", 3, "--lut", bad, "--out", tmp_path / "o")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {bad}: line 1: not an egoga LUT file")
    assert not (tmp_path / "o").exists()
