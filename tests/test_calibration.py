"""The effective camera height (egoga.calibration): scale records, their table, the leave-one-out
height of a KITTI run, ``egoga calibrate height``, and that the calibration recovers a camera's true
height on the synthetic road."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from egoga import calibration as cal
from egoga import config as config_mod
from egoga.cli import app
from egoga.datasets import SyntheticDataset
from egoga.errors import ConfigError, DataError
from egoga.pipeline import OdometryPipeline

R = cal.ScaleRecord


def test_effective_height_weighs_runs_by_length_and_undoes_each_runs_height():
    """h_eff = sum(gt) / sum(est / h): the estimated path scales with the height a run used, so a run
    at another height counts as the same measurement."""
    a = R("00", 100, 98.0, 100.0, 1.65)
    b = R("01", 40, 49.0 * 1.70 / 1.65, 50.0, 1.70)  # the same scale as 49 m at 1.65 m
    h = cal.effective_height([a, b])
    assert h == pytest.approx(150.0 / (98.0 / 1.65 + 49.0 / 1.65), rel=1e-12)
    assert h == pytest.approx(1.65 * 150.0 / 147.0, rel=1e-12)  # 2 % short at 1.65 m: 2 % higher
    assert cal.effective_height([a, b], exclude="01") == pytest.approx(1.65 * 100.0 / 98.0, rel=1e-12)
    assert cal.effective_height([a], exclude="00") is None and cal.effective_height([]) is None
    assert a.ratio == pytest.approx(0.98)


@pytest.mark.parametrize("kw", [dict(pairs=0), dict(pairs=1.5), dict(estimated_path_m=0.0),
                                dict(gt_path_m=float("nan")), dict(height_m=-1.65), dict(sequence=""),
                                dict(sequence="0,1"), dict(height_m=True)])
def test_a_bad_record_is_a_config_error(kw):
    args = dict(sequence="00", pairs=10, estimated_path_m=9.0, gt_path_m=10.0, height_m=1.65) | kw
    with pytest.raises(ConfigError):
        R(**args)


def test_table_round_trip_and_malformed_tables(tmp_path):
    recs = [R("00", 159, 115.0303, 117.2615, 1.65), R("07", 159, 88.4642, 90.6451, 1.6786)]
    path = tmp_path / "t.csv"
    cal.write_scale_table(recs, path, comment="two\nlines")
    text = path.read_text()
    assert text.startswith("# two\n# lines\nsequence,pairs,")
    assert cal.read_scale_table(path) == recs
    with pytest.raises(ConfigError):
        cal.write_scale_table([recs[0], recs[0]], tmp_path / "dup.csv")
    with pytest.raises(ConfigError):
        cal.write_scale_table([], tmp_path / "none.csv")
    assert not (tmp_path / "dup.csv").exists() and not (tmp_path / "none.csv").exists()
    head = ",".join(cal.SCALE_COLUMNS) + "\n"
    for body, what in [("", "header"), ("seq,pairs\n", "header"), (head + "00,1,2\n", "3 fields"),
                       (head + "00,x,2,3,1.65\n", "row 2"), (head + "00,1,2,3,-1\n", "height_m"),
                       (head + "00,1,2,3,1.65\n00,1,2,3,1.65\n", "twice")]:
        bad = tmp_path / "bad.csv"
        bad.write_text(body)
        with pytest.raises(DataError, match=what):
            cal.read_scale_table(bad)
    with pytest.raises(DataError, match="not found"):
        cal.read_scale_table(tmp_path / "missing.csv")


def test_kitti_height_leaves_the_sequence_out(tmp_path):
    path = tmp_path / "t.csv"
    cal.write_scale_table([R("00", 10, 9.8, 10.0, 1.65), R("06", 10, 10.0, 10.0, 1.65)], path)
    h, src = cal.kitti_height("00", path)
    assert h == pytest.approx(1.65) and src == "egoga's runs on other sequences (06)"  # 06's own scale
    h, src = cal.kitti_height("06", path)
    assert h == pytest.approx(1.65 / 0.98) and src == "egoga's runs on other sequences (00)"
    h, src = cal.kitti_height("11", path)  # a sequence the table does not hold: every record
    assert h == pytest.approx(1.65 * 20.0 / 19.8) and src == "egoga's runs on other sequences (00, 06)"
    cal.write_scale_table([R("00", 10, 9.8, 10.0, 1.65)], path)
    assert cal.kitti_height("00", path) == (1.65, "KITTI documentation")  # nothing but its own run


def test_the_shipped_table():
    """The package's records: the four shared KITTI subsets at the documented 1.65 m, each a few per
    cent short (docs/PERFORMANCE.md, "Effective camera height"); every leave-one-out height within
    2.5 % of 1.65 m."""
    recs = cal.read_scale_table()
    assert [r.sequence for r in recs] == ["00", "01", "06", "07"]
    assert all(r.height_m == 1.65 and 0.95 < r.ratio < 1.01 for r in recs)
    for r in recs:
        h, src = cal.kitti_height(r.sequence)
        assert 1.65 < h < 1.65 * 1.025 and r.sequence not in src.split("(")[1]


@pytest.fixture(scope="module")
def wrong_height_runs(tmp_path_factory):
    """Two synthetic sequences (rendered at 1.65 m) run with the camera height 6 % too high: every
    estimated translation comes out ~6 % long."""
    root = tmp_path_factory.mktemp("cal")
    outs = []
    for seed in (0, 1):
        cfg = config_mod.load_config(None, {"device": "cpu", "camera": {"height": 1.65 * 1.06}})
        out = root / f"run{seed}"
        OdometryPipeline(SyntheticDataset(frames=16, seed=seed), cfg, out_dir=out).run()
        outs.append(out)
    return outs


def _pooled_ratio(recs):
    return sum(r.estimated_path_m for r in recs) / sum(r.gt_path_m for r in recs)


def test_calibration_corrects_the_scale(wrong_height_runs, tmp_path):
    """The runs at a 6 % too high camera come out ~3 % long; rerun at the height calibrated from them,
    the same sequences' scale error at least halves. The calibrated height is not the
    rendered 1.65 m: at 1.65 m the synthetic search itself is ~1.5 % short (its pitch leans towards the
    seeds, docs/PERFORMANCE.md), and the calibration takes out that bias too, which is its purpose.
    Estimated paths scale with the height only approximately here (6 % of height gave 4.5 % of path
    on these 15-pair runs; on KITTI 1.8 % gave 1.9 %), so one calibration does not land exactly."""
    recs = [cal.scale_record(o) for o in wrong_height_runs]
    assert all(r.height_m == pytest.approx(1.65 * 1.06) and r.ratio > 1.02 for r in recs)
    h = cal.effective_height(recs)
    assert 1.65 < h < 1.65 * 1.06
    for r, o in zip(recs, wrong_height_runs):
        s = json.loads((o / "summary.json").read_text())
        assert s["attitude"]["height_from"] == "config"
        assert s["scale"]["ratio"] == pytest.approx(r.ratio) and s["scale"]["gt_path_m"] == s["path_length_m"]
    again = []
    for seed in (0, 1):
        cfg = config_mod.load_config(None, {"device": "cpu", "camera": {"height": h}})
        OdometryPipeline(SyntheticDataset(frames=16, seed=seed), cfg, out_dir=tmp_path / f"r{seed}").run()
        again.append(cal.scale_record(tmp_path / f"r{seed}"))
    assert abs(_pooled_ratio(again) - 1.0) < abs(_pooled_ratio(recs) - 1.0) / 2.0  # measured: 3.0 % -> 1.1 %


def test_calibrate_height_command(wrong_height_runs, tmp_path):
    runner = CliRunner()
    table = tmp_path / "scale.csv"
    res = runner.invoke(app, ["calibrate", "height", *map(str, wrong_height_runs), "--out", str(table)])
    assert res.exit_code == 0, res.output
    recs = cal.read_scale_table(table)
    h = cal.effective_height(recs)
    assert f"effective camera height from {recs[0].sequence}, {recs[1].sequence}: {h:.4f} m" in res.stdout
    assert f"[camera] height = {h:.4f}" in res.stdout
    res = runner.invoke(app, ["calibrate", "height", str(wrong_height_runs[0]), "-x", recs[0].sequence])
    assert res.exit_code == 2 and "no run is left" in res.output
    res = runner.invoke(app, ["calibrate", "height", str(tmp_path)])  # not a run folder
    assert res.exit_code == 2 and "summary.json: not found" in res.output
    (tmp_path / "summary.json").write_text(json.dumps({"sequence": "x", "pairs": 3}))  # a run without GT
    res = runner.invoke(app, ["calibrate", "height", str(tmp_path)])
    assert res.exit_code == 2 and "no scale block" in res.output
