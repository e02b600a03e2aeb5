"""The evaluation pinned by hand-computed cases: KITTI segment errors (one sequence and pooled the
devkit's way), planar ATE and RPE, and ``egoga eval`` on pose files and folders."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from egoga import evaluation as ev
from egoga import formats
from egoga import metrics as mt
from egoga import trajectory as tr
from egoga.cli import app
from egoga.errors import ConfigError, PosesError

runner = CliRunner()
T_VC = tr.T_vehicle_camera(tr.level_mounting_rotation(0.0), 1.65)  # level camera 1.65 m above the road


def _straight(n: int) -> np.ndarray:
    """Planar poses of a straight drive, 1 m per frame along x."""
    p = np.zeros((n, 3))
    p[:, 0] = np.arange(n, dtype=float)
    return p


def _yaw_drift(n: int, eps: float) -> np.ndarray:
    """1 m forward then eps rad left, every frame: the estimate of a straight drive with yaw drift."""
    return tr.compose_motions(np.tile([1.0, 0.0, eps], (n - 1, 1)))


def _cam(poses: np.ndarray) -> np.ndarray:
    return tr.vehicle_to_kitti(poses, T_VC)


def _n_segments(n: int, L: int, step: int = 10) -> int:
    """Segments of length L on a straight 1 m/frame drive of n frames: first frames f = 0, step, ... with
    f + L + 1 <= n - 1 (the segment ends at the first frame strictly beyond L metres)."""
    return (n - 2 - L) // step + 1


# -- KITTI segment errors ----------------------------------------------------------------------------


def test_pure_scale_error_single_and_pooled():
    # sequence A: 300 frames, 2 % too long; B: 150 frames, 4 % too long. A segment of length L spans
    # L + 1 frames (L + 1 m), so its error is s (L + 1) / L.
    lengths = (10, 20)
    a_gt, b_gt = _straight(300), _straight(150)
    a_est, b_est = a_gt * [1.02, 1, 1], b_gt * [1.04, 1, 1]
    res_a = mt.kitti_segment_errors(_cam(a_gt), _cam(a_est), lengths)
    for L in lengths:
        assert res_a["per_length"][L]["t_err_pct"] == pytest.approx(2.0 * (L + 1) / L, rel=1e-9)
        assert res_a["per_length"][L]["segments"] == _n_segments(300, L)
    assert res_a["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-5)

    pooled = mt.kitti_segment_errors_pooled([(_cam(a_gt), _cam(a_est)), (_cam(b_gt), _cam(b_est))], lengths)
    # devkit: one list of every segment of both sequences, then one mean
    num = den = 0.0
    for n, s in ((300, 0.02), (150, 0.04)):
        for L in lengths:
            k = _n_segments(n, L)
            num += k * s * (L + 1) / L
            den += k
    assert pooled["segments"] == den == 29 + 28 + 14 + 13
    assert pooled["t_err_pct"] == pytest.approx(100 * num / den, rel=1e-9)
    # ... which is not the mean of the two sequences' numbers (B has fewer segments)
    per_seq = [s["t_err_pct"] for s in pooled["per_sequence"]]
    assert abs(np.mean(per_seq) - pooled["t_err_pct"]) > 0.1
    assert pooled["sequences"] == 2
    assert pooled["per_length"][10]["segments"] == 29 + 14


def test_pure_yaw_drift():
    # estimate: 1 m forward then eps left every frame; ground truth straight. Over a segment of m = L + 1
    # frames the rotation error is m eps; the translation error is the gap between the chord of the
    # estimate's arc, sum_k (cos k eps, sin k eps), and the ground truth's (m, 0).
    eps, n, lengths = 0.002, 200, (10, 30)
    res = mt.kitti_segment_errors(_cam(_straight(n)), _cam(_yaw_drift(n, eps)), lengths)
    for L in lengths:
        m = L + 1
        r_expected = math.degrees(m * eps) / L * 100
        cx = math.sin(m * eps / 2) * math.cos((m - 1) * eps / 2) / math.sin(eps / 2)
        cy = math.sin(m * eps / 2) * math.sin((m - 1) * eps / 2) / math.sin(eps / 2)
        t_expected = math.hypot(m - cx, cy) / L * 100
        assert res["per_length"][L]["r_err_deg_per_100m"] == pytest.approx(r_expected, rel=1e-6)
        assert res["per_length"][L]["t_err_pct"] == pytest.approx(t_expected, rel=1e-6)


def test_identical_trajectories_score_zero():
    rng = np.random.default_rng(5)
    gt = tr.compose_motions(np.stack([rng.uniform(0.8, 1.2, 99), rng.normal(0, 0.02, 99),
                                      rng.normal(0, 0.01, 99)], 1))
    T = _cam(gt)
    rep = ev.evaluate([ev.TrajectoryPair("a", T, T.copy()), ev.TrajectoryPair("b", T, T.copy())],
                      lengths=(10, 20))
    for s in rep.sequences + [None]:
        k = rep.pooled["kitti"] if s is None else s.kitti
        assert k["segments"] > 0
        assert k["t_err_pct"] == pytest.approx(0.0, abs=1e-10)
        assert k["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-4)  # acos(1 - 1e-16) ~ 1e-8 rad
    assert rep.pooled["ate_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert rep.pooled["rpe"]["trans_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert rep.pooled["rpe"]["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-9)


def test_kitti_segments_order_and_bad_lengths():
    seg = mt.kitti_segments(_cam(_straight(60)), _cam(_straight(60)), lengths=(20, 10))
    # devkit order: by first frame, then by the lengths in the order given
    assert list(zip(seg["first"][:4], seg["length"][:4])) == [(0, 20.0), (0, 10.0), (10, 20.0), (10, 10.0)]
    assert np.all(seg["last"] == seg["first"] + seg["length"] + 1)
    for bad in ((), (10, -5), (10, float("nan")), ("ten",)):
        with pytest.raises(ConfigError):
            mt.kitti_segments(_cam(_straight(60)), _cam(_straight(60)), lengths=bad)
    with pytest.raises(ConfigError):
        mt.kitti_segment_errors_pooled([])


def test_default_lengths_follow_the_longest_path():
    """The devkit's 100-800 m from a longest path of 200 m (two of its lengths fit), else 10-50 m; one set
    for all sequences. The shared KITTI subsets (52-117 m) keep 10-50 m; whole sequences as short as 04
    (~394 m) or 03 (~560 m) get the devkit's lengths, as every published figure. A synthetic straight drive
    of 301 frames 1 m apart is 300 m long (devkit lengths), one of 151 frames 150 m (short lengths)."""
    short, devkit = (10, 20, 30, 40, 50), (100, 200, 300, 400, 500, 600, 700, 800)
    assert ev.default_lengths([52.0, 117.0]) == short
    assert ev.default_lengths([394.0, 3724.0]) == devkit
    assert ev.default_lengths([394.0]) == ev.default_lengths([560.0]) == ev.default_lengths([200.0]) == devkit
    assert ev.default_lengths([199.9]) == ev.default_lengths([]) == short
    assert ev.default_lengths([150.0, 300.0]) == devkit  # one set for all: the longest decides
    for n, want in ((301, devkit), (151, short)):
        gt = _cam(_straight(n))
        rep = ev.evaluate([ev.TrajectoryPair("s", gt, _cam(_straight(n) * [1.01, 1, 1]))])
        assert rep.lengths == list(want) and rep.sequences[0].kitti["segments"] > 0


def test_run_summary_picks_the_lengths_egoga_eval_picks():
    """egoga run's summary.json uses egoga eval's rule on the same poses: a synthetic drive of 24 pairs
    of 12.5 m (300 m) gets the devkit's 100-800 m, one of 6.25 m pairs (150 m) 10-50 m, and the summary's
    KITTI figures are those of evaluate() on the ground truth and the written camera poses."""
    from egoga.datasets import SyntheticDataset
    from egoga.pipeline import OdometryPipeline

    for step, want in ((12.5, list(mt.KITTI_LENGTHS)), (6.25, [10, 20, 30, 40, 50])):
        ds = SyntheticDataset(frames=25, motions=np.tile([step, 0.0, 0.0], (24, 1)))
        pipe = OdometryPipeline(ds, {"device": "cpu"})
        r = pipe.run()
        assert r.summary["kitti"]["lengths"] == want
        rep = ev.evaluate([ev.TrajectoryPair("s", pipe.in_reference_camera(pipe.gt_kitti_poses()),
                                             pipe.in_reference_camera(r.T_cam0_cam))])
        assert rep.lengths == want
        assert rep.sequences[0].kitti["segments"] == r.summary["kitti"]["segments"] > 0
        assert rep.sequences[0].kitti["t_err_pct"] == pytest.approx(r.summary["kitti"]["t_err_pct"], rel=1e-12)


# -- ATE and RPE ------------------------------------------------------------------------------------


def test_ate_of_a_scale_error_on_a_line():
    # positions i and (1 + s) i: the best rigid (no scale) alignment matches the means, leaving
    # s (i - mean), whose RMSE is s * sqrt((n^2 - 1) / 12)
    n, s = 101, 0.03
    res = mt.ate_se2(_straight(n) * [1 + s, 1, 1], _straight(n))
    assert res["rmse_m"] == pytest.approx(s * math.sqrt((n * n - 1) / 12), rel=1e-9)


def _perturbed(T: np.ndarray) -> np.ndarray:
    """KITTI camera poses (N, 4, 4) driven 3 % too far with a yaw drift of 3e-4 rad and a pitch drift of
    1e-4 rad a frame (rotations about the camera's y and x axes): an estimate off the ground truth in 3-D."""
    T = tr.to_homogeneous(T)
    c, s, cp, sp = math.cos(3e-4), math.sin(3e-4), math.cos(1e-4), math.sin(1e-4)
    drift = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    out = [T[0]]
    for k in range(1, len(T)):
        rel = np.linalg.inv(T[k - 1]) @ T[k]
        rel[:3, 3] *= 1.03
        rel[:3, :3] = rel[:3, :3] @ drift
        out.append(out[-1] @ rel)
    return np.array(out)


def _horn_ate(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Position errors after Horn's (1987) closed-form rigid alignment by unit quaternion: the rotation is
    the eigenvector of the largest eigenvalue of the 4x4 matrix N built from the cross-covariance (no SVD,
    so independent of metrics.align_se3's Umeyama), the translation matches the centroids."""
    a, b = est - est.mean(0), gt - gt.mean(0)
    S = a.T @ b
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = S
    N = np.array([[sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                  [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                  [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                  [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz]])
    w, x, y, z = np.linalg.eigh(N)[1][:, -1]
    R = np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])
    return np.linalg.norm(a @ R.T - b, axis=1)


def test_ate_3d_is_evo_ape_aligned(kitti_root):
    """The 3-D ATE of KITTI 07's first 160 camera poses against a copy 3 % too long with yaw and pitch
    drift (_perturbed): the camera positions after a rigid (rotation + translation, no scale) alignment.
    It equals Horn's quaternion solution (an independent computation) and the figures evo 1.38.1 printed
    for `evo_ape kitti gt.txt est.txt -a --save_results` on the same two files (written by
    formats.write_kitti_poses; its stats.json, to 12 digits): rmse 0.850870843491, mean 0.788648779421,
    median 0.887485067378, max 1.163874446741 m (they agree to ~1e-14; 1e-9 leaves room for other
    LAPACKs). The planar ATE of the same pair differs (position + yaw only, on the vehicle poses)."""
    gt = formats.read_kitti_poses(kitti_root / "poses" / "07.txt")[:160]
    est = _perturbed(gt)
    res = mt.ate_se3(est, gt)
    d = _horn_ate(tr.to_homogeneous(est)[:, :3, 3], tr.to_homogeneous(gt)[:, :3, 3])
    assert res["rmse_m"] == pytest.approx(math.sqrt(np.mean(d * d)), rel=1e-9)
    assert res["max_m"] == pytest.approx(d.max(), rel=1e-9)
    evo = {"rmse_m": 0.850870843491, "mean_m": 0.788648779421, "median_m": 0.887485067378,
           "max_m": 1.163874446741}
    for k, v in evo.items():
        assert res[k] == pytest.approx(v, abs=1e-9), k
    rep = ev.evaluate([ev.TrajectoryPair("07", gt, est)], lengths=(10,))
    assert rep.sequences[0].ate_3d == res
    assert rep.to_dict()["sequences"][0]["ate_3d"]["rmse_m"] == res["rmse_m"]
    assert abs(rep.sequences[0].ate["rmse_m"] - res["rmse_m"]) > 1e-3


def test_rpe_of_a_scale_error():
    n, s = 101, 0.03
    gt, est = _straight(n), _straight(n) * [1 + s, 1, 1]
    one = mt.rpe_se2(est, gt)
    assert one["pairs"] == n - 1
    assert one["trans_rmse_m"] == pytest.approx(s, rel=1e-9) and one["trans_max_m"] == pytest.approx(s, rel=1e-9)
    assert one["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-12)
    ten = mt.rpe_se2(est, gt, delta=10)  # evo's default: consecutive pairs (0, 10), (10, 20), ..., (90, 100)
    assert ten["pairs"] == 10 and ten["trans_rmse_m"] == pytest.approx(10 * s, rel=1e-9)
    assert mt.rpe_se2(est, gt, delta=10, all_pairs=True)["pairs"] == n - 10


def test_rpe_of_yaw_drift_is_rotation_only():
    # each frame moves 1 m forward then turns eps: relative to the ground truth's (1, 0, 0) the error
    # pose of every 1-frame pair is (0, 0, eps)
    eps, n = 0.004, 80
    res = mt.rpe_se2(_yaw_drift(n, eps), _straight(n))
    assert res["rot_rmse_deg"] == pytest.approx(math.degrees(eps), rel=1e-9)
    assert res["trans_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    # RPE needs no alignment: moving the whole estimate rigidly changes nothing
    T = tr.se2_matrix(3.0, -2.0, 0.7)
    est = _yaw_drift(n, eps)
    moved = tr.se2_from_matrix(T @ tr.se2_matrix(est[:, 0], est[:, 1], est[:, 2]))
    assert mt.rpe_se2(moved, _straight(n))["rot_rmse_deg"] == pytest.approx(res["rot_rmse_deg"], rel=1e-9)


def test_rpe_pairs_in_metres_follow_evo():
    """0.5 m per frame, delta 10 m: as evo's filter_pairs_by_path, frame 0 is taken, then a frame each
    time 10 m (20 frames) have been travelled since the last one taken; pairs between consecutive taken
    frames, so the first pair starts at frame 0 (evo: ids = [0] first). evo 1.38.1's filter_pairs_by_path
    gives these five pairs on this path."""
    gt = _straight(101) * [0.5, 1, 1]
    pairs = mt.rpe_pairs(gt, 10, "m")
    np.testing.assert_array_equal(pairs, [[0, 20], [20, 40], [40, 60], [60, 80], [80, 100]])
    res = mt.rpe_se2(gt * [1.1, 1, 1], gt, 10, "m")
    assert res["unit"] == "m" and res["trans_rmse_m"] == pytest.approx(1.0, rel=1e-9)  # 10 % of 10 m
    for bad in (dict(delta=0), dict(delta=1.5), dict(delta=1, unit="s"), dict(delta=5, unit="m", all_pairs=True)):
        with pytest.raises(ConfigError):
            mt.rpe_pairs(gt, **bad)
    empty = mt.rpe_se2(gt, gt, delta=1000)
    assert empty["pairs"] == 0 and math.isnan(empty["trans_rmse_m"])


def test_pooled_ate_and_rpe_weigh_by_counts():
    a, b = _straight(50), _straight(150)
    rep = ev.evaluate([ev.TrajectoryPair("a", _cam(a), _cam(a * [1.02, 1, 1])),
                       ev.TrajectoryPair("b", _cam(b), _cam(b * [1.04, 1, 1]))], lengths=(10,))
    ra, rb = rep.sequences
    assert ra.rpe["trans_rmse_m"] == pytest.approx(0.02, rel=1e-6)
    assert rep.pooled["rpe"]["trans_rmse_m"] == pytest.approx(math.sqrt((49 * 0.02**2 + 149 * 0.04**2) / 198),
                                                               rel=1e-6)
    ate = math.sqrt((50 * ra.ate["rmse_m"] ** 2 + 150 * rb.ate["rmse_m"] ** 2) / 200)
    assert rep.pooled["ate_rmse_m"] == pytest.approx(ate, rel=1e-12)
    assert rep.pooled["frames"] == 200 and rep.pooled["sequences"] == 2


# -- files and the CLI ------------------------------------------------------------------------------


def _write_pair(d, name: str, gt: np.ndarray, est: np.ndarray):
    (d / "gt").mkdir(exist_ok=True)
    (d / "est").mkdir(exist_ok=True)
    formats.write_kitti_poses(d / "gt" / f"{name}.txt", _cam(gt))
    formats.write_kitti_poses(d / "est" / f"{name}_poses_kitti.txt", _cam(est))
    return d / "gt" / f"{name}.txt", d / "est" / f"{name}_poses_kitti.txt"


def test_eval_cli_files_folders_json(tmp_path):
    g1, e1 = _write_pair(tmp_path, "00", _straight(300), _straight(300) * [1.02, 1, 1])
    g2, e2 = _write_pair(tmp_path, "01", _straight(150), _straight(150) * [1.04, 1, 1])
    expected = mt.kitti_segment_errors_pooled([(_cam(_straight(300)), _cam(_straight(300) * [1.02, 1, 1])),
                                               (_cam(_straight(150)), _cam(_straight(150) * [1.04, 1, 1]))],
                                              (10, 20))
    out = tmp_path / "report.json"
    res = runner.invoke(app, ["eval", str(tmp_path / "gt"), str(tmp_path / "est"), "--segments", "10,20",
                              "--json", str(out)])
    assert res.exit_code == 0, res.output
    rep = json.loads(out.read_text())
    assert [s["name"] for s in rep["sequences"]] == ["00", "01"]  # names from the files, suffix dropped
    assert rep["pooled"]["kitti"]["t_err_pct"] == pytest.approx(expected["t_err_pct"], rel=1e-12)
    assert rep["pooled"]["kitti"]["segments"] == 84
    assert "segments 10, 20 m every 10 frames" in rep["metric"]
    assert f"{expected['t_err_pct']:.3f}" in res.stdout and "│ all " in res.stdout
    # the same pairs given as files
    res2 = runner.invoke(app, ["eval", str(g1), str(e1), str(g2), str(e2), "--segments", "10,20"])
    assert res2.exit_code == 0 and f"{expected['t_err_pct']:.3f}" in res2.stdout


def test_eval_labels_ate_and_rpe_planar_and_reports_the_3d_ate(tmp_path):
    """One sequence (no "all" row): the table still says that its ATE and RPE are planar (SE(2)) and
    prints the 3-D ATE beside them; the JSON holds ``ate_3d`` (metrics.ate_se3 of the camera poses) and a
    ``keys`` entry saying what ``ate`` / ``rpe`` / ``ate_3d`` are. A straight drive 2 % too long, so the
    3-D ATE is the planar one of test_ate_of_a_scale_error_on_a_line: 0.02 sqrt((n^2 - 1) / 12) m."""
    n = 150
    g, e = _write_pair(tmp_path, "00", _straight(n), _straight(n) * [1.02, 1, 1])
    out = tmp_path / "report.json"
    res = runner.invoke(app, ["eval", str(g), str(e), "--segments", "10,20", "--json", str(out)])
    assert res.exit_code == 0, res.output
    flat = " ".join(res.stdout.split())
    assert "ATE and RPE planar: SE(2)" in flat and "ATE 3-D" in flat and "evo_ape -a" in flat
    # a long name (another system's file, KITTI_00_ORB) is folded where the table is wider than a pipe's 110
    # columns, not cut to "KITTI_0…"
    g2, e2 = _write_pair(tmp_path, "KITTI_00_ORB_SLAM2_stereo", _straight(n), _straight(n))
    res2 = runner.invoke(app, ["eval", str(g2), str(e2), "--segments", "10,20"])
    assert res2.exit_code == 0 and "…" not in res2.stdout, res2.stdout
    cells = "".join(line.split("│")[1].strip() for line in res2.stdout.splitlines() if line.startswith("│"))
    assert "KITTI_00_ORB_SLAM2_stereo" in cells, res2.stdout
    rep = json.loads(out.read_text())
    ate_3d = rep["sequences"][0]["ate_3d"]
    assert set(ate_3d) == {"rmse_m", "mean_m", "median_m", "max_m"}
    assert ate_3d["rmse_m"] == pytest.approx(0.02 * math.sqrt((n * n - 1) / 12), rel=1e-9)
    assert rep["pooled"]["ate_3d_rmse_m"] == pytest.approx(ate_3d["rmse_m"], rel=1e-12)
    assert rep["keys"]["ate"].startswith("planar") and rep["keys"]["rpe"].startswith("planar")
    assert "evo_ape" in rep["keys"]["ate_3d"]


def test_eval_of_a_run_folder_scores_each_sequence_once(tmp_path):
    """``egoga run`` writes each sequence's poses twice (NN_poses_kitti.txt, NN_poses_tum.txt): a folder
    of runs is scored on the KITTI file alone, so the pooled row counts each sequence once. Two other
    files of one sequence are refused: the pooled row would count it twice."""
    gt, est = _straight(150), _straight(150) * [1.03, 1, 1]
    (tmp_path / "gt").mkdir()
    (tmp_path / "run").mkdir()
    formats.write_kitti_poses(tmp_path / "gt" / "07.txt", _cam(gt))
    formats.write_kitti_poses(tmp_path / "run" / "07_poses_kitti.txt", _cam(est))
    formats.write_tum(tmp_path / "run" / "07_poses_tum.txt", np.arange(150) * 0.1, _cam(est))
    pairs = ev.load_pairs([tmp_path / "gt", tmp_path / "run"])
    assert [(p.name, p.source) for p in pairs] == [("07", str(tmp_path / "run" / "07_poses_kitti.txt"))]
    rep = ev.evaluate(pairs, lengths=(10, 20))
    direct = mt.kitti_segment_errors(_cam(gt), _cam(est), (10, 20))
    assert rep.pooled["kitti"]["segments"] == direct["segments"] > 0
    assert rep.pooled["kitti"]["t_err_pct"] == pytest.approx(direct["t_err_pct"], rel=1e-12)
    formats.write_kitti_poses(tmp_path / "run" / "07.txt", _cam(est))
    with pytest.raises(ConfigError, match="holds 3 estimates of sequence 07"):
        ev.load_pairs([tmp_path / "gt", tmp_path / "run"])


def test_eval_tum_matches_kitti(tmp_path):
    gt, est = _straight(120), _yaw_drift(120, 0.003)
    t = np.arange(120) * 0.1
    formats.write_tum(tmp_path / "gt.tum", t, _cam(gt))
    formats.write_tum(tmp_path / "est.tum", t[::2] + 0.001, _cam(est)[::2])  # every other frame, stamps jittered
    rep = ev.evaluate_files([tmp_path / "gt.tum", tmp_path / "est.tum"], lengths=(10, 20), step=5)
    direct = mt.kitti_segment_errors(_cam(gt)[::2], _cam(est)[::2], (10, 20), step=5)
    assert rep.sequences[0].frames == 60
    assert rep.sequences[0].kitti["t_err_pct"] == pytest.approx(direct["t_err_pct"], rel=1e-9)
    assert rep.sequences[0].kitti["r_err_deg_per_100m"] == pytest.approx(direct["r_err_deg_per_100m"], rel=1e-6)


def test_association_pairs_each_gt_stamp_with_the_nearest_estimate():
    """evo's sync.matching_time_indices pairs each ground-truth stamp with the nearest estimate stamp. Of
    the estimates 0.092 and 0.1 both within 0.01 s of the ground truth's 0.1, the nearest is 0.1 (index 2),
    not the first in file order (0.092). A tie goes to the earlier estimate (0.5 is 0.25 from 0.25 and
    0.75, all exact in binary); an estimate nearest to two ground-truth stamps (0.002, 0.002 s from 0
    and from 0.004, equal in floating point too) pairs once, with the earlier of them; pairs come in
    time order whatever the files' order."""
    gi, ei = ev._associate(np.array([0.0, 0.1, 0.2, 0.3]), np.array([0.0, 0.092, 0.1, 0.2, 0.3]), 0.01)
    assert gi.tolist() == [0, 1, 2, 3] and ei.tolist() == [0, 2, 3, 4]
    gi, ei = ev._associate(np.array([0.5]), np.array([0.25, 0.75]), 0.25)
    assert gi.tolist() == [0] and ei.tolist() == [0]
    gi, ei = ev._associate(np.array([0.0, 0.004, 0.1]), np.array([0.002, 0.1]), 0.01)
    assert gi.tolist() == [0, 2] and ei.tolist() == [0, 1]
    gi, ei = ev._associate(np.array([0.3, 0.0, 0.1, 0.2]), np.array([0.2, 0.1, 0.0]), 0.01)
    assert gi.tolist() == [1, 2, 3] and ei.tolist() == [2, 1, 0]


def test_high_rate_estimate_exact_at_the_gt_stamps_scores_zero(tmp_path):
    """An estimate at 20 times the ground truth's rate (every 5 ms) that is the ground truth's own curve,
    and so exact at every ground-truth stamp: paired with the nearest stamps, every score is 0. (Pairing
    with the first estimate within 0.01 s took the one 5 ms early, 5 cm back at 10 m/s.)"""
    def curve(t):  # 10 m/s along an arc turning 0.05 rad/s: planar vehicle poses
        yaw = 0.05 * t
        return np.stack([200 * np.sin(yaw), 200 * (1 - np.cos(yaw)), yaw], axis=1)

    t_gt = np.arange(120) * 0.1
    t_est = (t_gt[:, None] + np.arange(20) * 0.005).ravel()
    formats.write_tum(tmp_path / "gt.tum", t_gt, _cam(curve(t_gt)))
    formats.write_tum(tmp_path / "est.tum", t_est, _cam(curve(t_est)))
    s = ev.evaluate_files([tmp_path / "gt.tum", tmp_path / "est.tum"], lengths=(10, 20)).sequences[0]
    assert s.frames == 120 and s.kitti["segments"] > 0
    assert s.kitti["t_err_pct"] == pytest.approx(0.0, abs=1e-9)
    assert s.ate["rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert s.rpe["trans_rmse_m"] == pytest.approx(0.0, abs=1e-9)


def test_eval_bad_input_is_one_line_and_exit_2(tmp_path):
    g, e = _write_pair(tmp_path, "00", _straight(100), _straight(60))
    res = runner.invoke(app, ["eval", str(g), str(e)])
    assert res.exit_code == 2 and "--truncate-gt" in res.output and "holds 60 poses" in res.output
    res = runner.invoke(app, ["eval", str(g), str(e), "--truncate-gt", "--segments", "10"])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["eval", str(g)]).exit_code == 2  # odd number of paths
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    res = runner.invoke(app, ["eval", str(g), str(tmp_path / "bad.txt")])
    assert res.exit_code == 2 and "expected 12 (KITTI) or 8 (TUM)" in res.output
    with pytest.raises(PosesError):
        ev.load_pairs([tmp_path / "gt", tmp_path])  # folder of estimates: bad.txt has no ground truth
    with pytest.raises(ConfigError):
        ev.load_pairs([g, tmp_path / "gt"])  # a file paired with a folder


def test_error_messages_print_plain_numbers(tmp_path):
    """Under numpy 2 the repr of a numpy scalar is np.float64(9.5): messages print the number. The gap
    message: TUM stamps every 0.5 s (exact in binary) with the frame at 10.0 s missing, against a KITTI
    ground truth without timestamps, steps from 9.5 to 10.5 s at pose 20. An RPE delta in metres given
    as a numpy integer is a number like any other (it was refused)."""
    n = 30
    t = np.delete(np.arange(n + 1) * 0.5, 20)
    formats.write_kitti_poses(tmp_path / "gt.txt", _cam(_straight(n + 1)))
    formats.write_tum(tmp_path / "est.tum", t, _cam(np.delete(_straight(n + 1), 20, axis=0)))
    with pytest.raises(PosesError, match=r"step from 9\.5 to 10\.5 s at pose 20\)"):
        ev.load_pairs([tmp_path / "gt.txt", tmp_path / "est.tum"])
    cases = [(lambda: mt.rpe_pairs(_straight(5), np.float64(1.5)), "got 1.5"),
             (lambda: mt.rpe_pairs(_straight(5), np.float64(-2.0), "m"), "got -2.0"),
             (lambda: mt.check_segment_lengths([10, np.float64(-5.0)]), "got [10, -5.0]"),
             (lambda: ev.evaluate([ev.TrajectoryPair("a", _cam(_straight(5)), _cam(_straight(5)))],
                                  pitch=np.float64(3.0)), "got 3.0")]
    for call, text in cases:
        with pytest.raises(ConfigError) as ei:
            call()
        assert text in str(ei.value) and "np." not in str(ei.value), str(ei.value)
    np.testing.assert_array_equal(mt.rpe_pairs(_straight(5), np.int64(2), "m"), [[0, 2], [2, 4]])


def test_every_ablation_row_but_the_defaults_changes_the_config():
    """benchmarks/bench_ablation.py: each row that takes a part out resolves, for a KITTI-like camera, to another run
    than the default's: another core config, rotation source or road distance (a row whose override is what the
    default already resolves to, such as odometry.max_accel = 10, would run the default under another name and read
    its part as worth nothing); the default and its level output run the default. No data needed."""
    from conftest import load_benchmark
    from egoga import config as config_mod
    from egoga.datasets.base import CameraSpec

    bench = load_benchmark("bench_ablation")
    cam = CameraSpec(width=1241, height_px=376, fx=718.856, fy=718.856, cx=607.19, cy=185.22, height=1.67,
                     pitch=0.0187, lever_arm=0.85, crab_angle=0.0)

    def resolved(cfg):
        oc = config_mod.core_config(cfg, cam)
        fields = config_mod._fields(oc)
        for key in ("camera", "bev", "ga"):
            fields[key] = config_mod._fields(getattr(oc, key))
        return (fields, config_mod.rotation_source(cfg, cam), config_mod.road_distance(cfg, cam))

    base = resolved(config_mod.load_config(None, {}))
    assert base[0]["max_accel"] > 0 and base[0]["normalize_intensity"] and base[0]["nonholonomic"]
    assert base[1] == "image" and base[2]
    for name, (_, _, overrides) in bench.ROWS.items():
        run = resolved(config_mod.load_config(None, overrides))
        if name in ("default", "flat_output"):
            assert run == base, name
        else:
            assert run != base, name
    assert resolved(config_mod.load_config(None, {"odometry": {"max_accel": base[0]["max_accel"]}})) == base


def test_the_oracle_benchmark_replaces_only_the_picked_pairs_component():
    """benchmarks/bench_oracle.py: the estimated poses rebuilt with the picked pairs' translation length, or their
    rotation, from the ground truth; every other pair, and the other component, stays the estimate's. No data
    needed: a seeded 3-D drive and an estimate 8 % long with a yaw, pitch and roll error on every pair."""
    from conftest import load_benchmark
    from egoga import trajectory as tr

    bench = load_benchmark("bench_oracle")
    rng = np.random.default_rng(3)
    n = 30

    def compose(rel):
        T = [np.eye(4)]
        for m in rel:
            T.append(T[-1] @ m)
        return np.array(T)

    def motion(yaw, pitch, roll, t):
        m = np.eye(4)
        m[:3, :3] = tr.rotation_matrix(yaw, pitch, roll)
        m[:3, 3] = t
        return m

    speeds = rng.uniform(0.1, 1.2, n)
    gt_rel = [motion(*rng.normal(0, 0.02, 3), [0.02, 0.01, s]) for s in speeds]
    est_rel = [motion(*(rng.normal(0, 0.02, 3) + 0.003), m[:3, 3] * 1.08 + [0.004, 0.0, 0.0]) for m in gt_rel]
    T_gt, T_est = compose(gt_rel), compose(est_rel)
    pick = speeds < 0.5
    assert 0 < pick.sum() < n

    length = bench.relative(bench.rebuild(T_est, T_gt, pick, "length"))
    e, g = bench.relative(T_est), bench.relative(T_gt)
    norm = lambda r: np.linalg.norm(r[:, :3, 3], axis=1)  # noqa: E731
    np.testing.assert_allclose(norm(length)[pick], norm(g)[pick], rtol=1e-9)
    np.testing.assert_allclose(norm(length)[~pick], norm(e)[~pick], rtol=1e-9)
    np.testing.assert_allclose(length[:, :3, :3], e[:, :3, :3], atol=1e-12)  # the rotation kept
    unit = lambda r: r[:, :3, 3] / norm(r)[:, None]  # noqa: E731
    np.testing.assert_allclose(unit(length), unit(e), atol=1e-9)  # and the translation's direction

    rot = bench.relative(bench.rebuild(T_est, T_gt, pick, "rotation"))
    np.testing.assert_allclose(rot[pick, :3, :3], g[pick, :3, :3], atol=1e-9)
    np.testing.assert_allclose(rot[~pick, :3, :3], e[~pick, :3, :3], atol=1e-9)
    np.testing.assert_allclose(rot[:, :3, 3], e[:, :3, 3], atol=1e-9)

    every = bench.rebuild(bench.rebuild(T_est, T_gt, speeds < 99, "rotation"), T_gt, speeds < 99, "length")
    assert not np.allclose(every[:, :3, 3], T_gt[:, :3, 3], atol=1e-3)  # the directions are still the estimate's
    np.testing.assert_allclose(bench.rebuild(T_est, T_gt, speeds < 0, "length"), T_est, atol=1e-12)


def test_the_oracle_benchmarks_pitch_gate_touches_only_the_pairs_that_pitch_fast():
    """bench_oracle.pitch_gated: a pair over the threshold takes the constant-acceleration motion of the three pairs
    chosen before it (gate10: only where the search leaves it by over 10 %); the pairs under it, and the first four,
    keep the search's motion. No data needed."""
    from conftest import load_benchmark

    bench = load_benchmark("bench_oracle")
    dx = np.array([0.0, 0.50, 0.52, 0.54, 0.56, 0.80, 0.60, 0.61, 0.62])
    dp = np.array([0.0, 0.5, 0.5, 0.5, 0.0, 0.3, 0.3, 0.0, 0.05])
    accel = bench.pitch_gated(dx, dp, 0.2, "accel")
    np.testing.assert_array_equal(accel[[0, 1, 2, 3, 4, 7, 8]], dx[[0, 1, 2, 3, 4, 7, 8]])
    assert accel[5] == pytest.approx(np.mean(dx[2:5]) + (dx[4] - dx[2]) / 2)  # 0.58 for the search's 0.80
    assert accel[6] == pytest.approx(np.mean(accel[3:6]) + (accel[5] - accel[3]) / 2)  # from the motions chosen
    gate = bench.pitch_gated(dx, dp, 0.2, "gate10")
    assert gate[5] == pytest.approx(accel[5])  # 38 % off the prior: replaced
    assert gate[6] == dx[6]  # 0.60 against its prior's 0.58: 3 % off, kept
    np.testing.assert_array_equal(bench.pitch_gated(dx, dp, 0.6, "accel"), dx)  # nothing over the threshold
    near = np.full_like(dx, 0.4)
    np.testing.assert_array_equal(bench.pitch_gated(dx, dp, 0.2, "alternative", near)[[5, 6]], [0.4, 0.4])
