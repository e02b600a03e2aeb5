"""Tests of egoga.metrics: KITTI segment errors (against the devkit's reference results), motion
errors, planar ATE and drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egoga import metrics as mt
from egoga import trajectory as tr
from egoga.errors import ConfigError
from egoga.formats import read_kitti_poses

# KITTI devkit results on sequence 00 (shared/data/README.md): t_err %, r_err deg/100 m (double precision)
REFERENCE = {"KITTI_00_ORB.txt": (0.6997, 0.2533), "KITTI_00_SPTAM.txt": (1.4870, 0.5577)}


def _noisy_drive(rng: np.random.Generator, n: int, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """A planar ground-truth drive and a noisy estimate of it, both as KITTI camera poses (N, 4, 4)."""
    motions = np.stack(
        [rng.uniform(0.8, 1.4, n - 1), rng.normal(0, 0.02, n - 1), rng.normal(0, 0.02, n - 1)], 1
    )
    est_motions = motions + rng.normal(0.0, noise, motions.shape)
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.02), 1.65)
    gt = tr.to_homogeneous(tr.vehicle_to_kitti(tr.compose_motions(motions), T_vc))
    est = tr.to_homogeneous(tr.vehicle_to_kitti(tr.compose_motions(est_motions), T_vc))
    return gt, est


def _devkit_loop(gt: np.ndarray, est: np.ndarray, lengths, step: int = 10):
    """Literal transcription of calcSequenceErrors (loops, linear search), for comparison."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dist.append(dist[-1] + float(np.linalg.norm(gt[i - 1, :3, 3] - gt[i, :3, 3])))
    t_errs, r_errs = [], []
    for first in range(0, len(gt), step):
        for L in lengths:
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + L), -1)
            if last == -1:
                continue
            d_gt = np.linalg.inv(gt[first]) @ gt[last]
            d_est = np.linalg.inv(est[first]) @ est[last]
            e = np.linalg.inv(d_est) @ d_gt
            r_errs.append(math.acos(max(min(0.5 * (np.trace(e[:3, :3]) - 1.0), 1.0), -1.0)) / L)
            t_errs.append(float(np.linalg.norm(e[:3, 3])) / L)
    return np.array(t_errs), np.array(r_errs)


@pytest.mark.kitti
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_kitti_segment_errors_match_the_devkit_reference(kitti_root, name):
    gt = read_kitti_poses(kitti_root / "poses" / "00.txt")
    est = read_kitti_poses(kitti_root / "results" / name)
    res = mt.kitti_segment_errors(gt, est)
    t_ref, r_ref = REFERENCE[name]
    assert res["t_err_pct"] == pytest.approx(t_ref, abs=5e-5)
    assert res["r_err_deg_per_100m"] == pytest.approx(r_ref, abs=5e-4)
    assert res["lengths"] == [100, 200, 300, 400, 500, 600, 700, 800]
    assert res["segments"] == sum(v["segments"] for v in res["per_length"].values())
    assert res["segments"] > 3000


def test_vectorised_port_equals_the_literal_loop():
    rng = np.random.default_rng(20)
    gt, est = _noisy_drive(rng, 400)
    lengths = (50, 100, 150, 200)
    res = mt.kitti_segment_errors(gt, est, lengths=lengths, step=7)
    t, r = _devkit_loop(gt, est, lengths, step=7)
    assert res["segments"] == len(t) > 0
    assert res["t_err_pct"] == pytest.approx(t.mean() * 100, rel=1e-12)
    assert res["r_err_deg_per_100m"] == pytest.approx(np.degrees(r.mean()) * 100, rel=1e-12)
    # (N, 3, 4) input gives the same result
    assert (
        mt.kitti_segment_errors(gt[:, :3], est[:, :3], lengths=lengths, step=7)["t_err_pct"]
        == res["t_err_pct"]
    )


def test_segment_errors_of_a_known_scale_error():
    # straight 1 m steps; the estimate is 1 % too long. As in the devkit a segment of length L ends at
    # the first frame strictly beyond L metres (L + 1 here) and its error is divided by L, not L + 1.
    n = 500
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n, dtype=float)
    est = gt.copy()
    est[:, 2, 3] *= 1.01
    res = mt.kitti_segment_errors(gt, est, lengths=(100, 200))
    assert res["per_length"][100]["t_err_pct"] == pytest.approx(1.0 * 101 / 100, rel=1e-9)
    assert res["per_length"][200]["t_err_pct"] == pytest.approx(1.0 * 201 / 200, rel=1e-9)
    assert res["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-5)  # acos(1 - eps) ~ 1e-8 rad
    # first frames 0, 10, ..., 390 have a frame 101 m further on
    assert res["per_length"][100]["segments"] == len(range(0, n - 101, 10))
    perfect = mt.kitti_segment_errors(gt, gt, lengths=(100,))
    assert perfect["t_err_pct"] == pytest.approx(0.0, abs=1e-12)
    assert perfect["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-5)


def test_segment_errors_of_a_short_sequence_are_nan_not_an_error():
    rng = np.random.default_rng(21)
    gt, est = _noisy_drive(rng, 40)  # ~40 m, shorter than 100 m
    res = mt.kitti_segment_errors(gt, est)
    assert res["segments"] == 0
    assert math.isnan(res["t_err_pct"]) and math.isnan(res["r_err_deg_per_100m"])
    assert all(v["segments"] == 0 for v in res["per_length"].values())
    with pytest.raises(ConfigError):
        mt.kitti_segment_errors(gt, est[:-1])
    with pytest.raises(ConfigError):
        mt.kitti_segment_errors(gt, est, lengths=(0,))


def test_motion_errors_statistics_units_and_wrapping():
    n = 100
    gt = np.zeros((n, 3))
    gt[:, 2] = np.radians(179.0)
    est = gt.copy()
    est[:, 0] += np.arange(1, n + 1) * 0.01  # dx errors 0.01 .. 1.00 m
    est[:, 1] -= 0.2  # constant lateral bias
    est[:, 2] = np.radians(-179.0)  # +2 degrees across the seam
    res = mt.motion_errors(est, gt)
    assert res["frames"] == n
    assert res["dx_mean_m"] == pytest.approx(0.505)
    assert res["dx_median_abs_m"] == pytest.approx(0.505)
    assert res["dx_max_abs_m"] == pytest.approx(1.0)
    assert res["dx_p95_abs_m"] == pytest.approx(np.percentile(np.arange(1, n + 1) * 0.01, 95))
    assert res["dx_rmse_m"] == pytest.approx(np.sqrt(np.mean((np.arange(1, n + 1) * 0.01) ** 2)))
    assert res["dy_mean_m"] == pytest.approx(-0.2) and res["dy_mean_abs_m"] == pytest.approx(0.2)
    assert res["dtheta_mean_deg"] == pytest.approx(2.0) and res["dtheta_max_abs_deg"] == pytest.approx(2.0)
    assert not any(k.startswith("dtheta") and k.endswith("_m") for k in res)


def test_motion_errors_mask():
    rng = np.random.default_rng(22)
    gt = rng.normal(size=(50, 3))
    est = gt.copy()
    est[::2, 0] += 1.0  # only even frames wrong
    mask = np.zeros(50, bool)
    mask[1::2] = True
    res = mt.motion_errors(est, gt, mask=mask)
    assert res["frames"] == 25 and res["dx_max_abs_m"] == pytest.approx(0.0, abs=1e-15)
    none = mt.motion_errors(est, gt, mask=np.zeros(50, bool))
    assert none["frames"] == 0 and math.isnan(none["dx_rmse_m"])
    with pytest.raises(ConfigError):
        mt.motion_errors(est, gt, mask=np.arange(50))


def test_path_length():
    square = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0, 0, 0]], float)
    assert mt.path_length(square) == pytest.approx(40.0)
    assert mt.path_length(square[:1]) == 0.0


def test_ate_is_zero_for_a_rigidly_moved_trajectory_and_drift_is_anchored():
    rng = np.random.default_rng(23)
    gt = tr.compose_motions(
        np.stack([rng.uniform(0.5, 1.5, 199), rng.normal(0, 0.1, 199), rng.normal(0, 0.1, 199)], 1)
    )
    # the same trajectory expressed in another planar frame (rotated by 1 rad and shifted)
    T = tr.se2_matrix(5.0, -3.0, 1.0)
    moved = tr.se2_from_matrix(T @ tr.se2_matrix(gt[:, 0], gt[:, 1], gt[:, 2]))
    res = mt.ate_se2(moved, gt)
    assert res["rmse_m"] < 1e-9 and res["max_m"] < 1e-9
    assert res["final_drift_pct"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(mt.align_se2(moved, gt), np.linalg.inv(T), atol=1e-9)


def test_ate_alignment_is_optimal_and_drift_of_a_scale_error():
    rng = np.random.default_rng(24)
    gt = tr.compose_motions(
        np.stack([rng.uniform(0.5, 1.5, 149), rng.normal(0, 0.1, 149), rng.normal(0, 0.05, 149)], 1)
    )
    est = gt.copy()
    est[:, :2] += rng.normal(0, 0.5, (150, 2)) + np.linspace(0, 3, 150)[:, None]
    res = mt.ate_se2(est, gt)
    A = mt.align_se2(est, gt)

    def rmse(T):
        p = est[:, :2] @ T[:2, :2].T + T[:2, 2]
        return np.sqrt(np.mean(np.sum((p - gt[:, :2]) ** 2, axis=1)))

    assert res["rmse_m"] == pytest.approx(rmse(A))
    for dx, dy, dyaw in [(0.05, 0, 0), (0, -0.05, 0), (0, 0, 0.01), (0, 0, -0.01)]:
        assert rmse(tr.se2_matrix(dx, dy, dyaw) @ A) > res["rmse_m"]
    assert res["mean_m"] <= res["rmse_m"] <= res["max_m"]
    # straight 100 m, estimate 2 % long: final drift 2 %
    line = np.zeros((101, 3))
    line[:, 0] = np.arange(101.0)
    long = line * [1.02, 1.0, 1.0]
    assert mt.ate_se2(long, line)["final_drift_pct"] == pytest.approx(2.0)
    assert mt.ate_se2(long, line)["path_length_m"] == pytest.approx(100.0)
