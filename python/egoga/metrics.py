"""Evaluation maths: KITTI segment errors (one sequence or pooled), per-frame motion errors, planar ATE
and drift, planar RPE, and the 3-D ATE of camera poses (``evo_ape -a``).

No file I/O here (see :mod:`egoga.formats`). Radians inside; the returned dicts report angles in
degrees (keys ending ``_deg``) and lengths in metres (keys ending ``_m``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from egoga.errors import ConfigError
from egoga.trajectory import _as_poses2, to_homogeneous

__all__ = [
    "KITTI_LENGTHS",
    "align_se2",
    "align_se3",
    "ate_se2",
    "ate_se3",
    "check_segment_lengths",
    "kitti_segment_errors",
    "kitti_segment_errors_pooled",
    "kitti_segments",
    "motion_errors",
    "path_length",
    "rpe_pairs",
    "rpe_se2",
    "summarize_segments",
    "trajectory_distances",
]

#: Segment lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)


def plain(v: object) -> str:
    """``repr`` for messages, numpy scalars and arrays as Python numbers and lists (numpy 2's repr of a
    scalar is ``np.float64(5.08)``)."""
    from egoga import _values

    return repr(_values.plain(v))


def _as_pose_stack(T: ArrayLike, name: str) -> np.ndarray:
    if np.ndim(T) != 3:
        raise ConfigError(f"{name}: expected poses of shape (N, 3, 4) or (N, 4, 4), got {np.shape(T)}")
    return to_homogeneous(T)


def trajectory_distances(T: ArrayLike) -> np.ndarray:
    """Cumulative path length (N,) along 3-D poses (N, 3, 4|4, 4), as the devkit's trajectoryDistances."""
    m = _as_pose_stack(T, "T")
    steps = np.linalg.norm(np.diff(m[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def check_segment_lengths(lengths: Sequence[float], step: int = 10) -> list:
    """Segment lengths as a list (integral ones as int), checked positive, finite and distinct; step checked >= 1."""
    if int(step) != step or step < 1:
        raise ConfigError(f"step must be a positive integer, got {step}")
    try:
        lengths_used = [int(L) if float(L).is_integer() else float(L) for L in lengths]
    except (TypeError, ValueError):
        raise ConfigError(f"lengths must be numbers (metres), got {plain(lengths)}") from None
    if not lengths_used or any(not (L > 0 and math.isfinite(L)) for L in lengths_used):
        raise ConfigError(f"lengths must be positive and finite, got {plain(list(lengths))}")
    if len(set(lengths_used)) != len(lengths_used):  # a length twice would count its segments twice
        raise ConfigError(f"lengths listed twice: {plain(list(lengths))}")
    return lengths_used


def kitti_segments(
    T_gt: ArrayLike,
    T_est: ArrayLike,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
) -> dict:
    """Every KITTI devkit segment of one sequence, unaveraged (calcSequenceErrors).

    For every ``first_frame`` in ``range(0, N, step)`` and every segment length ``L`` (in that order of
    loops, lengths innermost as in the devkit), ``last_frame`` is the first frame whose ground-truth
    path distance exceeds that of ``first_frame`` by more than ``L`` (lastFrameFromSegmentLength);
    segments that run past the end are skipped. Then

        pose_error = inv(inv(est[first]) est[last]) inv(gt[first]) gt[last]
        t_err = |translation(pose_error)| / L,  r_err = acos(clip((trace(R_error) - 1) / 2)) / L

    Returns arrays of equal length: ``first``, ``last`` (frame indices), ``length`` [m], ``t_err``
    [fraction, m/m] and ``r_err`` [rad/m], plus ``lengths`` (the lengths asked for). Pool several
    sequences by concatenating these arrays (:func:`kitti_segment_errors_pooled`).
    """
    gt = _as_pose_stack(T_gt, "T_gt")
    est = _as_pose_stack(T_est, "T_est")
    if len(gt) != len(est):
        raise ConfigError(f"ground truth has {len(gt)} poses but the estimate has {len(est)}")
    lengths_used = check_segment_lengths(lengths, step)

    dist = trajectory_distances(gt)
    first_frames = np.arange(0, len(gt), int(step))
    inv_gt, inv_est = np.linalg.inv(gt), np.linalg.inv(est)  # general inverse, as the devkit's Matrix::inv

    cols: dict[str, list[np.ndarray]] = {"first": [], "last": [], "length": [], "t_err": [], "r_err": []}
    order: list[np.ndarray] = []
    for j, L in enumerate(lengths_used):
        # lastFrameFromSegmentLength: first i >= first with dist[i] > dist[first] + L (dist is sorted)
        last = np.searchsorted(dist, dist[first_frames] + L, side="right")
        ok = last < len(gt)
        f, la = first_frames[ok], last[ok]
        delta_gt = inv_gt[f] @ gt[la]
        delta_est = inv_est[f] @ est[la]
        err = np.linalg.inv(delta_est) @ delta_gt
        d = 0.5 * (err[:, 0, 0] + err[:, 1, 1] + err[:, 2, 2] - 1.0)
        cols["first"].append(f)
        cols["last"].append(la)
        cols["length"].append(np.full(len(f), float(L)))
        cols["t_err"].append(np.linalg.norm(err[:, :3, 3], axis=1) / L)
        cols["r_err"].append(np.arccos(np.clip(d, -1.0, 1.0)) / L)
        order.append(f * len(lengths_used) + j)
    # the devkit's order: by first frame, then by length
    idx = np.argsort(np.concatenate(order), kind="stable")
    out: dict = {k: np.concatenate(v)[idx] for k, v in cols.items()}
    out["first"] = out["first"].astype(np.int64)
    out["last"] = out["last"].astype(np.int64)
    out["lengths"] = lengths_used
    return out


def summarize_segments(segments: dict, lengths: Sequence[float] | None = None) -> dict:
    """Devkit averages of segments from :func:`kitti_segments` (one sequence or several concatenated).

    ``t_err_pct`` is the mean of ``t_err`` over all segments times 100 and ``r_err_deg_per_100m`` the
    mean of ``r_err`` in deg/m times 100 (saveStats); ``per_length`` holds the same per segment length
    (the devkit's error-vs-path-length plot). Returns the dict of :func:`kitti_segment_errors`.
    """
    lengths_used = list(segments["lengths"] if lengths is None else lengths)
    t, r, seg_len = (np.asarray(segments[k], float) for k in ("t_err", "r_err", "length"))
    out = _summary(t, r)
    out["lengths"] = lengths_used
    out["per_length"] = {L: _summary(t[seg_len == float(L)], r[seg_len == float(L)]) for L in lengths_used}
    return out


def kitti_segment_errors(
    T_gt: ArrayLike,
    T_est: ArrayLike,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
) -> dict:
    """KITTI odometry segment errors: a double-precision port of the devkit's evaluate_odometry.cpp.

    The segments are those of :func:`kitti_segments`; their errors are averaged over all segments (and
    per length). The devkit scores only whole sequences; this function takes any pair of equally long
    trajectories.

    Returns ``{"t_err_pct", "r_err_deg_per_100m", "segments", "lengths", "per_length": {L: {...}}}``.
    When no segment fits (a trajectory shorter than the shortest length) ``segments`` is 0 and the
    errors are NaN.
    """
    return summarize_segments(kitti_segments(T_gt, T_est, lengths, step))


def kitti_segment_errors_pooled(
    pairs: Sequence[tuple[ArrayLike, ArrayLike]],
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
) -> dict:
    """The devkit's overall score of several sequences: every segment of every sequence, averaged.

    ``pairs`` is a sequence of ``(T_gt, T_est)``, one per sequence. As evaluate_odometry.cpp appends each
    sequence's segment errors to one list before saveStats, a long sequence weighs by its number of
    segments (not one vote per sequence). Returns the dict of :func:`kitti_segment_errors` plus
    ``sequences`` (the number of pairs) and ``per_sequence`` (each pair's own summary, in order).
    """
    pairs = list(pairs)
    if not pairs:
        raise ConfigError("kitti_segment_errors_pooled needs at least one (T_gt, T_est) pair")
    lengths_used = check_segment_lengths(lengths, step)
    segs = [kitti_segments(g, e, lengths_used, step) for g, e in pairs]
    pooled = {k: np.concatenate([s[k] for s in segs]) for k in ("first", "last", "length", "t_err", "r_err")}
    pooled["lengths"] = lengths_used
    out = summarize_segments(pooled)
    out["sequences"] = len(pairs)
    out["per_sequence"] = [summarize_segments(s) for s in segs]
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


def align_se3(est_positions: ArrayLike, gt_positions: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Best rigid transform ``(R, t)`` (no scale) mapping 3-D est positions (N, 3) onto gt: minimises
    ``sum |R p_est + t - p_gt|^2`` (Umeyama 1991 without the scale; Horn's absolute orientation), as
    evo's ``align`` (``evo_ape -a``)."""
    e, g = np.asarray(est_positions, float), np.asarray(gt_positions, float)
    if e.ndim != 2 or e.shape[1:] != (3,) or e.shape != g.shape or len(e) == 0:
        raise ConfigError(f"est {np.shape(e)} and gt {np.shape(g)}: need (N, 3) positions each, N >= 1")
    mu_e, mu_g = e.mean(axis=0), g.mean(axis=0)
    H = (e - mu_e).T @ (g - mu_g)  # cross-covariance, est -> gt
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])  # no reflection
    R = Vt.T @ D @ U.T
    return R, mu_g - R @ mu_e


def ate_se3(T_est: ArrayLike, T_gt: ArrayLike) -> dict:
    """Absolute trajectory error of 3-D poses (N, 3, 4 | 4, 4): the positions (translation columns) after
    the rigid alignment of :func:`align_se3` (rotation + translation, no scale). What ``evo_ape kitti GT
    EST -a`` reports (its default pose relation, the translation part): ``rmse_m``, ``mean_m``,
    ``median_m``, ``max_m`` of the position errors [m]."""
    e = _as_pose_stack(T_est, "T_est")[:, :3, 3]
    g = _as_pose_stack(T_gt, "T_gt")[:, :3, 3]
    R, t = align_se3(e, g)
    d = np.linalg.norm(e @ R.T + t - g, axis=1)
    return {"rmse_m": float(np.sqrt(np.mean(d * d))), "mean_m": float(np.mean(d)),
            "median_m": float(np.median(d)), "max_m": float(np.max(d))}


def _in_first_frame(p: np.ndarray) -> np.ndarray:
    """Position of the last pose in the frame of the first (inv(P_0) * P_end)."""
    c, s = math.cos(p[0, 2]), math.sin(p[0, 2])
    d = p[-1, :2] - p[0, :2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def rpe_pairs(gt_poses: ArrayLike, delta: float = 1, unit: str = "frames", all_pairs: bool = False) -> np.ndarray:
    """Index pairs ``(i, j)`` (M, 2) of the relative pose error, chosen on the ground truth as evo does.

    * ``unit="frames"``: ``(0, d), (d, 2d), ...`` (evo's default); with ``all_pairs`` every ``(i, i + d)``.
      ``delta`` must be a positive integer.
    * ``unit="m"``: frame 0 is taken, then, walking the ground-truth positions, each frame at which the
      path travelled since the last frame taken reaches ``delta`` metres; consecutive taken frames form
      the pairs ``(0, j1), (j1, j2), ...`` (evo's ``filter_pairs_by_path`` with ``all_pairs=False``).
      The pairs are picked along the ground truth's path, which is ``evo_rpe --pairs_from_reference``
      (evo's default walks the estimate's path); the path is that of the planar positions given here
      (evo walks the 3-D positions: the same pairs on flat ground). ``all_pairs`` is not offered.
    """
    g = _as_poses2(gt_poses, "gt_poses")
    n = len(g)
    if unit in ("frames", "f"):
        # finite first: int() of nan or inf raises a ValueError or an OverflowError of its own
        if isinstance(delta, bool) or not math.isfinite(float(delta)) or float(delta) != int(delta) or int(delta) < 1:
            raise ConfigError(f"RPE delta in frames must be a positive integer, got {plain(delta)}")
        d = int(delta)
        if all_pairs:
            i = np.arange(0, max(n - d, 0))
        else:
            i = np.arange(0, n, d)
            i = i[i + d < n]
        return np.stack([i, i + d], axis=1).astype(np.int64).reshape(-1, 2)
    if unit in ("m", "meters", "metres"):
        if all_pairs:
            raise ConfigError("RPE with delta in metres uses consecutive pairs only (all_pairs=False)")
        if not (isinstance(delta, numbers.Real) and not isinstance(delta, (bool, np.bool_))
                and math.isfinite(delta) and delta > 0):
            raise ConfigError(f"RPE delta in metres must be positive and finite, got {plain(delta)}")
        steps = np.concatenate([[0.0], np.linalg.norm(np.diff(g[:, :2], axis=0), axis=1)])
        ids, acc = [0], 0.0  # evo: the first pose is always taken
        for k in range(1, n):
            acc += steps[k]
            if acc >= delta:
                ids.append(k)
                acc = 0.0
        ids_a = np.asarray(ids, dtype=np.int64)
        if len(ids_a) < 2:
            return np.zeros((0, 2), np.int64)
        return np.stack([ids_a[:-1], ids_a[1:]], axis=1)
    raise ConfigError(f"RPE unit must be 'frames' or 'm', got {plain(unit)}")


def rpe_se2(est_poses: ArrayLike, gt_poses: ArrayLike, delta: float = 1, unit: str = "frames",
            all_pairs: bool = False) -> dict:
    """Relative pose error of planar poses (N, 3) over pairs of frames ``delta`` apart (evo-style).

    For each pair ``(i, j)`` of :func:`rpe_pairs`, ``E = inv(inv(G_i) G_j) inv(P_i) P_j`` in SE(2)
    (G ground truth, P estimate). The translation error is ``|t(E)|`` [m], the rotation error
    ``|yaw(E)|`` [deg]. Relative poses do not change when a whole trajectory is moved rigidly, so the
    RPE needs no alignment (a planar position + yaw alignment would leave it unchanged).

    Returns ``trans_rmse_m``, ``trans_mean_m``, ``trans_median_m``, ``trans_max_m``, ``rot_rmse_deg``,
    ``rot_mean_deg``, ``rot_median_deg``, ``rot_max_deg``, ``pairs`` (the number of pairs), ``delta`` and
    ``unit``; with no pair the statistics are NaN.
    """
    e = _as_poses2(est_poses, "est_poses")
    g = _as_poses2(gt_poses, "gt_poses")
    if e.shape != g.shape:
        raise ConfigError(f"est has {len(e)} poses but gt has {len(g)}")
    ij = rpe_pairs(g, delta, unit, all_pairs)
    i, j = ij[:, 0], ij[:, 1]

    def rel(p):  # inv(P_i) P_j as (dx, dy, dyaw)
        d = p[j, :2] - p[i, :2]
        c, s = np.cos(p[i, 2]), np.sin(p[i, 2])
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], p[j, 2] - p[i, 2]], axis=1)

    rg, re_ = rel(g), rel(e)
    # E = inv(Rg) Re: translation R(-yaw_g) (t_e - t_g), yaw yaw_e - yaw_g
    c, s = np.cos(rg[:, 2]), np.sin(rg[:, 2])
    dt = re_[:, :2] - rg[:, :2]
    t_err = np.hypot(c * dt[:, 0] + s * dt[:, 1], -s * dt[:, 0] + c * dt[:, 1])
    r_err = np.degrees(np.abs(np.arctan2(np.sin(re_[:, 2] - rg[:, 2]), np.cos(re_[:, 2] - rg[:, 2]))))
    out: dict = {"pairs": int(len(ij)), "delta": delta, "unit": "m" if unit in ("m", "meters", "metres") else "frames"}
    for name, unit_s, v in (("trans", "m", t_err), ("rot", "deg", r_err)):
        n = len(v)
        out[f"{name}_rmse_{unit_s}"] = float(np.sqrt(np.mean(v * v))) if n else math.nan
        out[f"{name}_mean_{unit_s}"] = float(np.mean(v)) if n else math.nan
        out[f"{name}_median_{unit_s}"] = float(np.median(v)) if n else math.nan
        out[f"{name}_max_{unit_s}"] = float(np.max(v)) if n else math.nan
    return out
