"""The effective camera height (egoga.calibration): scale records, their table, the leave-one-out
height of a KITTI run, ``egoga calibrate height``, and that the calibration recovers a camera's true
height on the synthetic road."""

from __future__ import annotations

import json

import numpy as np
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
    # the table's row order does not move the height, not even in its last bit
    # (paths whose plain sums in the reverse order differ in the last bit)
    paths = ((114.8058, 83.49), (40.2191, 105.2683), (42.6868, 108.5923), (54.0524, 98.3724))
    recs = [R(f"{i:02d}", 50, est, gt, 1.65) for i, (est, gt) in enumerate(paths)]
    assert cal.effective_height(recs) == cal.effective_height(recs[::-1])
    assert cal.effective_height(recs + [a], exclude="00") == cal.effective_height([a] + recs[::-1], exclude="00")


def test_runs_of_one_sequence_merge_into_their_mean():
    """Several runs of a sequence (GA seeds) give one record: the mean of estimated_path / height at the
    first run's height, so a run at another height counts as the same measurement; runs of different
    frames do not merge."""
    a0 = R("00", 159, 115.0, 117.0, 1.65)
    a1 = R("00", 159, 116.0 * 1.70 / 1.65, 117.0, 1.70)  # 116 m at 1.65 m
    b = R("07", 159, 88.0, 90.0, 1.65)
    merged = cal.merge_scale_records([a0, b, a1])
    assert [r.sequence for r in merged] == ["00", "07"] and merged[1] == b
    m = merged[0]
    assert (m.pairs, m.gt_path_m, m.height_m) == (159, 117.0, 1.65)
    assert m.estimated_path_m == pytest.approx(115.5, rel=1e-12)
    # the merged table's height is the one the runs' pooled scale gives, each sequence weighed once
    assert cal.effective_height(merged) == pytest.approx(1.65 * 207.0 / (115.5 + 88.0), rel=1e-12)
    assert cal.merge_scale_records([b]) == [b] and cal.merge_scale_records([]) == []
    with pytest.raises(ConfigError, match="runs of sequence 00 cover different frames"):
        cal.merge_scale_records([a0, R("00", 100, 70.0, 72.0, 1.65)])


def _fake_run(folder, sequence, estimated, gt, height=1.65, pairs=10):
    """An `egoga run` folder as `calibrate height` reads it: the summary's scale and attitude blocks."""
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps({
        "sequence": sequence, "pairs": pairs, "scale": {"estimated_path_m": estimated, "gt_path_m": gt},
        "attitude": {"height_m": height}}))
    return str(folder)


def test_calibrate_height_merges_the_runs_of_a_sequence(tmp_path):
    runs = [_fake_run(tmp_path / "a0", "00", 98.0, 100.0), _fake_run(tmp_path / "a1", "00", 99.0, 100.0),
            _fake_run(tmp_path / "b", "07", 51.0, 50.0)]
    table = tmp_path / "scale.csv"
    res = CliRunner().invoke(app, ["calibrate", "height", *runs, "--out", str(table)])
    assert res.exit_code == 0, res.output
    assert "the mean of its runs" in res.stdout
    recs = cal.read_scale_table(table)
    assert [(r.sequence, r.estimated_path_m) for r in recs] == [("00", 98.5), ("07", 51.0)]
    h = 1.65 * 150.0 / 149.5
    assert f"effective camera height from 00, 07: {h:.4f} m" in res.stdout
    res = CliRunner().invoke(app, ["calibrate", "height", *runs, _fake_run(tmp_path / "c", "00", 70.0, 72.0, pairs=7)])
    assert res.exit_code == 2 and "cover different frames" in res.output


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


# -- the axes of the written poses ------------------------------------------------------------

A = cal.AxesRecord


def test_axes_pitch_is_the_least_squares_ratio_and_leaves_the_sequence_out():
    """droll_gt - droll = a * dtheta by least squares over all records' pairs: sum(yaw_roll) / sum(yaw_sq),
    so a run that turns more weighs more; too little turning pins nothing."""
    th = np.array([0.02, -0.03, 0.05, 0.0])
    yy, yr = cal.axes_sums(th, np.zeros(4), -0.0075 * th)
    assert yy == pytest.approx(float(th @ th)) and yr == pytest.approx(-0.0075 * float(th @ th))
    assert cal.axes_sums([0.1, np.nan], [0.0, 0.0], [0.001, 0.0]) == pytest.approx((0.01, 1e-4))  # NaN skipped
    a, b, c = A("00", 100, 0.08, -0.0006), A("07", 150, 0.14, -0.00105), A("06", 50, 5e-5, 1e-5)
    assert cal.axes_pitch([a, b, c]) == pytest.approx(-0.00164 / 0.22005, rel=1e-12)
    assert cal.axes_pitch([a, b, c], exclude="07") == pytest.approx(-0.00059 / 0.08005, rel=1e-12)
    assert cal.axes_pitch([c]) is None and cal.axes_pitch([a], exclude="00") is None  # 06 barely turns
    assert cal.axes_pitch([c], min_yaw_sq=1e-5) == pytest.approx(0.2)


@pytest.mark.parametrize("kw", [dict(pairs=0), dict(yaw_sq=-1e-3), dict(yaw_sq=float("inf")),
                                dict(yaw_roll=float("nan")), dict(sequence="a,b"), dict(yaw_roll=True)])
def test_a_bad_axes_record_is_a_config_error(kw):
    with pytest.raises(ConfigError):
        A(**(dict(sequence="00", pairs=10, yaw_sq=0.01, yaw_roll=-1e-5) | kw))


def test_axes_table_round_trip_malformed_and_kitti_leave_one_out(tmp_path):
    recs = [A("00", 159, 0.075971746, -0.00053354225), A("07", 159, 0.14133396, -0.0010508969)]
    path = tmp_path / "axes.csv"
    cal.write_axes_table(recs, path, comment="axes")
    assert path.read_text().startswith("# axes\nsequence,pairs,yaw_sq,yaw_roll\n")
    assert cal.read_axes_table(path) == recs
    a, src = cal.kitti_axes_pitch("00", path)
    assert a == pytest.approx(-0.0010508969 / 0.14133396) and src == "egoga's runs on other sequences (07)"
    a, src = cal.kitti_axes_pitch("11", path)
    assert a == pytest.approx(cal.axes_pitch(recs)) and src.endswith("(00, 07)")
    cal.write_axes_table([recs[0]], path)
    assert cal.kitti_axes_pitch("00", path)[0] == 0.0  # nothing but its own run: the image's axes
    head = ",".join(cal.AXES_COLUMNS) + "\n"
    for body, what in [("", "header"), (head + "00,1,2\n", "3 fields"), (head + "00,1,-2,0\n", "yaw_sq"),
                       (head + "00,1,2,0\n00,1,2,0\n", "twice")]:
        (tmp_path / "bad.csv").write_text(body)
        with pytest.raises(DataError, match=what):
            cal.read_axes_table(tmp_path / "bad.csv")
    with pytest.raises(ConfigError):
        cal.write_axes_table([], tmp_path / "none.csv")
    assert not (tmp_path / "none.csv").exists()


def test_the_shipped_axes_table():
    """The package's records, of the same default runs as the scale table: the three subsets that turn
    (00, 01, 07) each put KITTI's ground-truth axes 0.0070-0.0080 rad up against the image's, 06 barely
    turns (docs/PERFORMANCE.md, "The axes of the written poses"); every leave-one-out pitch within
    -0.0065 .. -0.0085 rad and leaving its own sequence out."""
    recs = cal.read_axes_table()
    assert [r.sequence for r in recs] == ["00", "01", "06", "07"]
    for r in recs:
        own = cal.axes_pitch([r])
        assert (own is None) == (r.sequence == "06")
        assert own is None or -0.0082 < own < -0.0068
        a, src = cal.kitti_axes_pitch(r.sequence)
        assert -0.0085 < a < -0.0065 and r.sequence not in src.split("(")[1]


class _TiltedTruth(SyntheticDataset):
    """The synthetic road with 3-D ground truth whose camera axes are pitched by ``tilt`` about the
    camera's x axis against the rendered camera's (a ground truth from another sensor, mis-calibrated)."""

    def __init__(self, tilt: float, **kw):
        super().__init__(**kw)
        from egoga import trajectory as tr

        p = self.gt_vehicle_poses
        C = tr.se3_from_se2(p[:, 0], p[:, 1], p[:, 2]) @ config_mod.T_vehicle_camera(self.camera)
        G = tr.invert_se3(C[0]) @ C
        c, s = np.cos(tilt), np.sin(tilt)
        Ax = np.eye(4)
        Ax[1:3, 1:3] = [[c, -s], [s, c]]
        self.gt_T_world_cam = (Ax @ G @ Ax.T)[:, :3, :]


def test_the_axes_calibration_finds_a_tilted_ground_truth():
    """Ground truth pitched 0.02 rad about the camera's x axis (the vehicle's -y) against the image: its
    rotations in the mounting's axes are Ry(-0.02) R Ry(-0.02)^T. Given the image's rotations (here the
    rendered car's own, flat: no roll), the run's axes record must give -0.02 rad, left to second order
    in the turn (0.02 rad a pair at most), and writing the poses with that pitch must give the ground
    truth's camera rotations. Pairs the image did not measure, and fallbacks, are left out. (The
    synthetic road is one plane, where the image's rotation is degenerate, so the records here are
    built from the rendered motions; tests/test_kitti_e2e.py checks a real run's.)"""
    from egoga import trajectory as tr

    ds = _TiltedTruth(0.02, frames=31, seed=0)
    pipe = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"}))
    per_frame = [{"dtheta": 0.0, "droll": 0.0, "rotation": "", "flags": ["first"]}]
    per_frame += [{"dtheta": float(m[2]), "droll": 0.0, "rotation": "essential", "flags": []} for m in ds.motions]
    per_frame[3]["rotation"] = ""  # searched: not the image's
    per_frame[5]["flags"] = ["fallback"]
    s = pipe.axes_summary(per_frame)
    assert s["pitch_rad"] == 0.0 and s["from"] == "none: the image's axes"
    c = s["calibration"]
    assert c["pairs"] == 28 and c["pitch_rad"] == pytest.approx(-0.02, abs=2e-5)
    T = tr.to_homogeneous(tr.lift_to_kitti(ds.motions, np.zeros(30), np.zeros(30), pipe.T_vehicle_camera,
                                           axes_pitch=c["pitch_rad"]))
    G = tr.to_homogeneous(ds.gt_T_world_cam)
    np.testing.assert_allclose(T[:, :3, :3], G[:, :3, :3], atol=1e-5)
    flat = tr.to_homogeneous(tr.lift_to_kitti(ds.motions, np.zeros(30), np.zeros(30), pipe.T_vehicle_camera))
    assert np.abs(flat[:, :3, :3] - G[:, :3, :3]).max() > 10 * np.abs(T[:, :3, :3] - G[:, :3, :3]).max()
    cfg = config_mod.load_config(None, {"device": "cpu", "output": {"axes_pitch": -0.02}})
    pipe2 = OdometryPipeline(ds, cfg)
    s = pipe2.axes_summary(per_frame)
    assert s["pitch_rad"] == -0.02 and s["from"] == "config" and s["pairs"] == 29
    a = pipe2.axes_per_pair(per_frame)  # the pairs the image measured; a searched rotation keeps 0
    assert a.shape == (30,) and a[2] == 0.0 and np.count_nonzero(a == -0.02) == 29
    ds.gt_T_world_cam = None  # planar ground truth only: no roll to calibrate against
    assert "calibration" not in pipe.axes_summary(per_frame)


def _axes_run(folder, rec: cal.AxesRecord):
    folder.mkdir()
    calib = {"pairs": rec.pairs, "yaw_sq": rec.yaw_sq, "yaw_roll": rec.yaw_roll}
    (folder / "summary.json").write_text(json.dumps({"sequence": rec.sequence, "pairs": rec.pairs + 3,
                                                     "axes": {"pitch_rad": 0.0, "calibration": calib}}))
    return folder


def test_calibrate_axes_command(tmp_path):
    runner = CliRunner()
    recs = [A("00", 159, 0.075971746, -0.00053354225), A("06", 50, 5.2e-05, -1.3e-06), A("07", 159, 0.14133396,
                                                                                            -0.0010508969)]
    runs = [_axes_run(tmp_path / r.sequence, r) for r in recs]
    assert [cal.axes_record(r) for r in runs] == recs
    table = tmp_path / "axes.csv"
    res = runner.invoke(app, ["calibrate", "axes", *map(str, runs), "--out", str(table)])
    assert res.exit_code == 0, res.output
    assert cal.read_axes_table(table) == recs
    a = cal.axes_pitch(recs)
    assert f"axes pitch from 00, 06, 07: {a:.5f} rad" in res.stdout and f"axes_pitch = {a:.5f}" in res.stdout
    assert "too little turning" in res.stdout  # 06's own row
    res = runner.invoke(app, ["calibrate", "axes", str(runs[0]), str(runs[1]), "-x", "00"])
    assert res.exit_code == 2 and "turn too little" in res.output
    res = runner.invoke(app, ["calibrate", "axes", str(tmp_path)])  # not a run folder
    assert res.exit_code == 2 and "summary.json: not found" in res.output
    (tmp_path / "summary.json").write_text(json.dumps({"sequence": "x", "pairs": 3, "axes": {"pitch_rad": 0.0}}))
    res = runner.invoke(app, ["calibrate", "axes", str(tmp_path)])
    assert res.exit_code == 2 and "no axes calibration" in res.output


def test_searched_rotations_are_written_in_the_mountings_axes(tmp_path):
    """On the synthetic road the image measures no rotation (one plane), so every pair's rotation is the
    search's, in the mounting's axes: an axes pitch in the config changes nothing in the written poses."""
    from egoga import formats

    outs = []
    for a in (0.0, -0.02):
        cfg = config_mod.load_config(None, {"device": "cpu", "output": {"axes_pitch": a}})
        out = tmp_path / f"a{a}"
        OdometryPipeline(SyntheticDataset(frames=8, seed=2), cfg, out_dir=out).run()
        s = json.loads((out / "summary.json").read_text())
        assert s["axes"]["pitch_rad"] == a and s["axes"]["pairs"] == 0
        outs.append(formats.read_kitti_poses(out / "synthetic02_poses_kitti.txt"))
    np.testing.assert_array_equal(outs[0], outs[1])
