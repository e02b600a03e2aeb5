"""Evaluation maths: KITTI segment errors, per-frame motion errors, planar ATE and drift.

No file I/O here (see :mod:`egoga.formats`). Radians inside; the returned dicts report angles in
degrees (keys ending ``_deg``) and lengths in metres (keys ending ``_m``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from egoga.errors import ConfigError
from egoga.trajectory import _as_poses2, to_homogeneous

__all__ = [
    "KITTI_LENGTHS",
    "align_se2",
    "ate_se2",
    "kitti_segment_errors",
    "motion_errors",
    "path_length",
    "trajectory_distances",
]

#: Segment lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)


def _as_pose_stack(T: ArrayLike, name: str) -> np.ndarray:
    if np.ndim(T) != 3:
        raise ConfigError(f"{name}: expected poses of shape (N, 3, 4) or (N, 4, 4), got {np.shape(T)}")
    return to_homogeneous(T)


def trajectory_distances(T: ArrayLike) -> np.ndarray:
    """Cumulative path length (N,) along 3-D poses (N, 3, 4|4, 4), as the devkit's trajectoryDistances."""
    m = _as_pose_stack(T, "T")
    steps = np.linalg.norm(np.diff(m[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def kitti_segment_errors(
    T_gt: ArrayLike,
    T_est: ArrayLike,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
) -> dict:
    """KITTI odometry segment errors: a double-precision port of the devkit's evaluate_odometry.cpp.

    For every ``first_frame`` in ``range(0, N, step)`` and every segment length ``L``, ``last_frame`` is
    the first frame whose ground-truth path distance exceeds that of ``first_frame`` by more than ``L``
    (lastFrameFromSegmentLength); segments that run past the end are skipped. Then

        pose_error = inv(inv(est[first]) est[last]) inv(gt[first]) gt[last]
        t_err = |translation(pose_error)| / L,  r_err = acos(clip((trace(R_error) - 1) / 2)) / L

    and the results are averaged over all segments (and per length). The devkit scores only whole
    sequences; this function takes any pair of equally long trajectories.

    Returns ``{"t_err_pct", "r_err_deg_per_100m", "segments", "lengths", "per_length": {L: {...}}}``.
    When no segment fits (a trajectory shorter than the shortest length) ``segments`` is 0 and the
    errors are NaN.
    """
    gt = _as_pose_stack(T_gt, "T_gt")
    est = _as_pose_stack(T_est, "T_est")
    if len(gt) != len(est):
        raise ConfigError(f"ground truth has {len(gt)} poses but the estimate has {len(est)}")
    if int(step) != step or step < 1:
        raise ConfigError(f"step must be a positive integer, got {step}")
    lengths_used = [int(L) if float(L).is_integer() else float(L) for L in lengths]
    if not lengths_used or any(not (L > 0 and math.isfinite(L)) for L in lengths_used):
        raise ConfigError(f"lengths must be positive and finite, got {list(lengths)}")

    dist = trajectory_distances(gt)
    first_frames = np.arange(0, len(gt), int(step))
    inv_gt, inv_est = np.linalg.inv(gt), np.linalg.inv(est)  # general inverse, as the devkit's Matrix::inv

    per_length: dict = {}
    all_t: list[np.ndarray] = []
    all_r: list[np.ndarray] = []
    for L in lengths_used:
        # lastFrameFromSegmentLength: first i >= first with dist[i] > dist[first] + L (dist is sorted)
        last = np.searchsorted(dist, dist[first_frames] + L, side="right")
        ok = last < len(gt)
        f, la = first_frames[ok], last[ok]
        delta_gt = inv_gt[f] @ gt[la]
        delta_est = inv_est[f] @ est[la]
        err = np.linalg.inv(delta_est) @ delta_gt
        t_err = np.linalg.norm(err[:, :3, 3], axis=1) / L
        d = 0.5 * (err[:, 0, 0] + err[:, 1, 1] + err[:, 2, 2] - 1.0)
        r_err = np.arccos(np.clip(d, -1.0, 1.0)) / L
        all_t.append(t_err)
        all_r.append(r_err)
        per_length[L] = _summary(t_err, r_err)
    out = _summary(np.concatenate(all_t), np.concatenate(all_r))
    out["lengths"] = lengths_used
    out["per_length"] = per_length
    return out


def _summary(t_err: np.ndarray, r_err: np.ndarray) -> dict:
    n = int(t_err.size)
    return {
        "t_err_pct": float(np.mean(t_err)) * 100.0 if n else math.nan,
        "r_err_deg_per_100m": float(np.mean(r_err)) * 180.0 / math.pi * 100.0 if n else math.nan,
        "segments": n,
    }


def motion_errors(est: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None) -> dict:
    """Per-component statistics of the error ``est - gt`` of planar motions (M, 3) ``(dx, dy, dtheta)``.

    The dtheta error is wrapped to [-pi, pi]. For each component ``c`` in dx, dy (metres, suffix
    ``_m``) and dtheta (degrees, suffix ``_deg``) the dict holds ``c_mean_abs``, ``c_rmse``,
    ``c_median_abs``, ``c_p95_abs``, ``c_max_abs`` and ``c_mean`` (the bias), plus ``frames``, the number
    of motions counted. ``mask`` (M,) booleans selects the motions to count; with none selected the
    statistics are NaN.
    """
    e_ = _as_poses2(est, "est")
    g_ = _as_poses2(gt, "gt")
    if e_.shape != g_.shape:
        raise ConfigError(f"est has {len(e_)} motions but gt has {len(g_)}")
    err = e_ - g_
    err[:, 2] = np.arctan2(np.sin(err[:, 2]), np.cos(err[:, 2]))
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != bool or m.shape != (len(err),):
            raise ConfigError(f"mask: expected {len(err)} booleans, got dtype {m.dtype} shape {m.shape}")
        err = err[m]
    out: dict = {"frames": int(len(err))}
    for j, (name, unit, scale) in enumerate(
        (("dx", "m", 1.0), ("dy", "m", 1.0), ("dtheta", "deg", 180.0 / math.pi))
    ):
        e = err[:, j] * scale
        a = np.abs(e)
        n = len(e)
        out[f"{name}_mean_abs_{unit}"] = float(np.mean(a)) if n else math.nan
        out[f"{name}_rmse_{unit}"] = float(np.sqrt(np.mean(e * e))) if n else math.nan
        out[f"{name}_median_abs_{unit}"] = float(np.median(a)) if n else math.nan
        out[f"{name}_p95_abs_{unit}"] = float(np.percentile(a, 95)) if n else math.nan
        out[f"{name}_max_abs_{unit}"] = float(np.max(a)) if n else math.nan
        out[f"{name}_mean_{unit}"] = float(np.mean(e)) if n else math.nan
    return out


def path_length(poses: ArrayLike) -> float:
    """Length (m) of the polyline through the positions of planar poses (N, 3)."""
    p = _as_poses2(poses, "poses")
    return float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))


def align_se2(est_poses: ArrayLike, gt_poses: ArrayLike) -> np.ndarray:
    """Best planar rigid transform ``T_gt_est`` (3x3 SE(2), no scale) mapping est positions onto gt.

    2-D Kabsch/Umeyama on the positions: minimises ``sum |R p_est + t - p_gt|^2`` over rotations about z
    (a yaw) and translations.
    """
    e = _as_poses2(est_poses, "est_poses")[:, :2]
    g = _as_poses2(gt_poses, "gt_poses")[:, :2]
    if e.shape != g.shape or len(e) == 0:
        raise ConfigError(f"est has {len(e)} poses and gt {len(g)}: need the same number, at least one")
    mu_e, mu_g = e.mean(axis=0), g.mean(axis=0)
    H = (e - mu_e).T @ (g - mu_g)  # cross-covariance, est -> gt
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])  # no reflection
    R = Vt.T @ D @ U.T
    T = np.eye(3)
    T[:2, :2] = R
    T[:2, 2] = mu_g - R @ mu_e
    return T


def ate_se2(est_poses: ArrayLike, gt_poses: ArrayLike) -> dict:
    """Absolute trajectory error of planar poses (N, 3) after a planar rigid alignment, and final drift.

    ``rmse_m``, ``mean_m``, ``max_m``: position errors after :func:`align_se2` (position + yaw, no
    scale). ``final_drift_pct``: without alignment, the position error of the last pose, both
    trajectories expressed relative to their own first pose, in percent of the ground-truth path length
    (NaN for a path of zero length). ``path_length_m``: that ground-truth path length.
    """
    e = _as_poses2(est_poses, "est_poses")
    g = _as_poses2(gt_poses, "gt_poses")
    T = align_se2(e, g)
    aligned = e[:, :2] @ T[:2, :2].T + T[:2, 2]
    d = np.linalg.norm(aligned - g[:, :2], axis=1)
    length = path_length(g)
    end_est, end_gt = _in_first_frame(e), _in_first_frame(g)
    drift = float(np.linalg.norm(end_est - end_gt))
    return {
        "rmse_m": float(np.sqrt(np.mean(d * d))),
        "mean_m": float(np.mean(d)),
        "max_m": float(np.max(d)),
        "final_drift_pct": drift / length * 100.0 if length > 0 else math.nan,
        "path_length_m": length,
    }


def _in_first_frame(p: np.ndarray) -> np.ndarray:
    """Position of the last pose in the frame of the first (inv(P_0) * P_end)."""
    c, s = math.cos(p[0, 2]), math.sin(p[0, 2])
    d = p[-1, :2] - p[0, :2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
