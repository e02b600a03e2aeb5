"""Scoring trajectories: KITTI devkit segment errors (pooled over sequences), planar ATE and RPE, 3-D ATE.

This module joins the maths of :mod:`egoga.metrics` to the files of :mod:`egoga.formats`; it is what
``egoga eval`` and the KITTI experiment call, so every method is scored by the same code.

* :func:`evaluate` scores in-memory trajectories (KITTI camera poses, optionally with the planar
  vehicle poses the estimator produced).
* :func:`load_pairs` reads ground-truth / estimate files (KITTI or TUM) or folders of them.
* :func:`evaluate_files` is both together: ``egoga eval`` from Python.

The ATE (``ate``) and RPE (``rpe``) are planar: SE(2) on vehicle poses (position on the road and yaw),
the ATE after a planar position + yaw alignment. They need vehicle-frame poses. Files hold camera poses,
which are converted through a camera mounting (``pitch`` down-positive [rad], ``camera_height`` [m]); for
KITTI the pipeline uses the pitch estimated from the other sequences (~0.0185 rad). The KITTI segment
errors are computed on the camera poses themselves, exactly as the devkit does, and do not depend on it;
so is the 3-D ATE (``ate_3d``): the camera positions after a rigid (rotation + translation, no scale)
alignment, what ``evo_ape kitti GT EST -a`` reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egoga import formats, metrics
from egoga.errors import ConfigError, PosesError

__all__ = [
    "KEYS",
    "EvalReport",
    "SequenceEval",
    "TrajectoryPair",
    "DEVKIT_LENGTHS_FROM_M",
    "default_lengths",
    "evaluate",
    "evaluate_files",
    "load_pairs",
]


@dataclass
class TrajectoryPair:
    """One sequence to score: ground truth and estimate, KITTI camera poses (N, 3, 4) each."""

    name: str
    T_gt: np.ndarray
    T_est: np.ndarray
    gt_poses: np.ndarray | None = None  # (N, 3) planar vehicle poses; None: derived through the mounting
    est_poses: np.ndarray | None = None
    source: str = ""


@dataclass
class SequenceEval:
    """Scores of one sequence (see :func:`evaluate`)."""

    name: str
    frames: int
    path_length_m: float
    kitti: dict[str, Any]  # metrics.kitti_segment_errors
    ate: dict[str, Any]  # metrics.ate_se2: planar, SE(2) vehicle poses aligned by position + yaw
    rpe: dict[str, Any]  # metrics.rpe_se2: planar, SE(2) vehicle poses
    ate_3d: dict[str, Any] = field(default_factory=dict)  # metrics.ate_se3: camera positions, rigid 3-D fit
    segments: dict[str, Any] = field(repr=False, default_factory=dict)  # metrics.kitti_segments

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (segment arrays left out): ``kitti``, ``ate`` (planar), ``rpe`` (planar),
        ``ate_3d`` (3-D, ``evo_ape -a``); :data:`KEYS` says what each is."""
        return formats.to_jsonable({"name": self.name, "frames": self.frames, "path_length_m": self.path_length_m,
                          "kitti": self.kitti, "ate": self.ate, "rpe": self.rpe, "ate_3d": self.ate_3d})


@dataclass
class EvalReport:
    """Per-sequence scores and the pooled ("all") row.

    ``pooled["kitti"]`` averages every segment of every sequence (the devkit's overall number);
    ``pooled["ate_rmse_m"]`` (planar) and ``pooled["ate_3d_rmse_m"]`` are RMSEs over all frames of all
    sequences (each sequence aligned on its own), ``pooled["rpe"]`` (planar) the RMSE over all RPE pairs.
    """

    sequences: list[SequenceEval]
    pooled: dict[str, Any]
    lengths: list
    step: int
    rpe_delta: float
    rpe_unit: str

    @property
    def metric_label(self) -> str:
        """How the KITTI numbers were computed, for table captions."""
        return kitti_label(self.lengths, self.step)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report."""
        return formats.to_jsonable({"metric": self.metric_label, "keys": KEYS, "lengths": self.lengths,
                          "step": self.step, "rpe_delta": self.rpe_delta, "rpe_unit": self.rpe_unit,
                          "sequences": [s.to_dict() for s in self.sequences], "pooled": self.pooled})


#: What each score of a report is (written into the JSON report as ``keys``).
KEYS = {
    "kitti": "KITTI devkit segment errors of the camera poses (3-D): t_err [%], r_err [deg/100 m]",
    "ate": "planar ATE: SE(2) vehicle poses (position on the road + yaw) after a planar position + yaw "
           "alignment, position errors [m]",
    "rpe": "planar RPE: SE(2) relative poses of vehicle poses over the frame pairs of rpe_delta / rpe_unit "
           "(picked on the ground truth: evo_rpe --pairs_from_reference), translation [m] and yaw [deg] errors",
    "ate_3d": "3-D ATE: camera positions after a rigid (rotation + translation, no scale) Umeyama fit, "
              "position errors [m] (evo_ape kitti GT EST -a)",
}


def kitti_label(lengths: Sequence[float], step: int = 10) -> str:
    """E.g. "KITTI devkit t_err [%] / r_err [deg/100 m], segments 10–50 m every 10 frames"."""
    ls = list(lengths)
    if len(ls) > 2 and np.allclose(np.diff(ls), ls[1] - ls[0]):
        span = f"{ls[0]:g}–{ls[-1]:g} m"
    else:
        span = ", ".join(f"{v:g}" for v in ls) + " m"
    return f"KITTI devkit t_err [%] / r_err [deg/100 m], segments {span} every {step} frames"


#: The longest ground-truth path [m] from which the default segment lengths are the devkit's 100–800 m.
DEVKIT_LENGTHS_FROM_M = 200.0


def default_lengths(path_lengths_m: Sequence[float]) -> tuple:
    """The default segment lengths of a set of sequences (``egoga eval``, ``egoga run``'s summary, the
    KITTI experiment): the devkit's 100–800 m when the longest path is at least
    :data:`DEVKIT_LENGTHS_FROM_M` (200 m: two of the devkit's lengths fit, so a sequence's figure
    averages over more than one length), else 10–50 m. One set of lengths for all sequences, so that the
    pooled number is a devkit-style average; the devkit itself uses 100–800 m for every sequence, short
    ones included, so whole KITTI sequences (03: ~560 m, 04: ~394 m) are scored as every published figure."""
    from egoga.pipeline import SHORT_LENGTHS, STANDARD_LENGTHS

    longest = max(path_lengths_m) if len(path_lengths_m) else 0.0
    return STANDARD_LENGTHS if longest >= DEVKIT_LENGTHS_FROM_M else SHORT_LENGTHS


def _mounting(pitch: float, camera_height: float) -> np.ndarray:
    from egoga import config as config_mod
    from egoga.datasets.base import CameraSpec

    # any camera egoga runs (a road camera's small pitch, or a floor camera looking straight down, pi / 2):
    # CameraSpec's rules check both
    spec = CameraSpec(width=2, height_px=2, fx=1, fy=1, cx=0, cy=0, height=camera_height, pitch=pitch)
    return config_mod.T_vehicle_camera(spec)


def evaluate(
    pairs: Sequence[TrajectoryPair],
    lengths: Sequence[float] | None = None,
    step: int = 10,
    rpe_delta: float = 1,
    rpe_unit: str = "frames",
    T_vehicle_camera: np.ndarray | None = None,
    pitch: float = 0.0,
    camera_height: float = 1.65,
) -> EvalReport:
    """Score each pair and pool them.

    ``lengths`` None: :func:`default_lengths` of the ground-truth paths. Planar poses missing from a
    pair are derived from its camera poses through ``T_vehicle_camera`` (else a mounting of ``pitch``
    and ``camera_height``). Per sequence: KITTI segment errors, the planar ATE after a position + yaw
    alignment (:func:`metrics.ate_se2`), the planar RPE (:func:`metrics.rpe_se2`), and the 3-D ATE of the
    camera positions after a rigid alignment (:func:`metrics.ate_se3`, ``evo_ape -a``).
    """
    from egoga import trajectory

    pairs = list(pairs)
    if not pairs:
        raise ConfigError("nothing to evaluate: no (ground truth, estimate) pair given")
    T_vc = _mounting(pitch, camera_height) if T_vehicle_camera is None else np.asarray(T_vehicle_camera, float)
    prepared = []
    for p in pairs:
        T_gt, T_est = trajectory.to_homogeneous(p.T_gt), trajectory.to_homogeneous(p.T_est)
        if T_gt.ndim != 3 or T_est.shape != T_gt.shape:
            raise ConfigError(f"{p.name}: ground truth {np.shape(p.T_gt)} and estimate {np.shape(p.T_est)} "
                              "must be pose stacks of the same length")
        if len(T_gt) < 2:
            raise PosesError(p.source or p.name, f"needs at least 2 poses to evaluate, got {len(T_gt)}")
        g = p.gt_poses if p.gt_poses is not None else trajectory.kitti_to_vehicle_poses(T_gt, T_vc)
        e = p.est_poses if p.est_poses is not None else trajectory.kitti_to_vehicle_poses(T_est, T_vc)
        prepared.append((p, T_gt, T_est, np.asarray(g, float), np.asarray(e, float)))
    if lengths is None:
        lengths = default_lengths([float(metrics.trajectory_distances(T_gt)[-1]) for _, T_gt, _, _, _ in prepared])
    lengths_used = metrics.check_segment_lengths(lengths, step)
    seqs: list[SequenceEval] = []
    for p, T_gt, T_est, g, e in prepared:
        seg = metrics.kitti_segments(T_gt, T_est, lengths_used, step)
        seqs.append(SequenceEval(
            name=p.name, frames=len(T_gt), path_length_m=metrics.path_length(g),
            kitti=metrics.summarize_segments(seg), ate=metrics.ate_se2(e, g),
            rpe=metrics.rpe_se2(e, g, rpe_delta, rpe_unit), ate_3d=metrics.ate_se3(T_est, T_gt), segments=seg))
    return EvalReport(sequences=seqs, pooled=pool(seqs, lengths_used), lengths=lengths_used, step=int(step),
                      rpe_delta=rpe_delta, rpe_unit=seqs[0].rpe["unit"])


def pool(seqs: Sequence[SequenceEval], lengths: Sequence[float]) -> dict[str, Any]:
    """The "all" row of several sequences: devkit-pooled segment errors, pooled ATE (planar, 3-D) and
    planar RPE RMSE."""
    segs = {k: np.concatenate([np.asarray(s.segments[k], float) for s in seqs])
            for k in ("t_err", "r_err", "length")}
    segs["lengths"] = list(lengths)
    frames = np.array([s.frames for s in seqs])
    ate = np.array([s.ate["rmse_m"] for s in seqs])
    ate_3d = np.array([s.ate_3d["rmse_m"] if s.ate_3d else math.nan for s in seqs])
    n_rpe = np.array([s.rpe["pairs"] for s in seqs])

    def pooled_rmse(key: str) -> float:
        if n_rpe.sum() == 0:
            return math.nan
        v = np.array([s.rpe[key] if s.rpe["pairs"] else 0.0 for s in seqs])
        return float(np.sqrt(np.sum(n_rpe * v * v) / n_rpe.sum()))

    return {
        "sequences": len(seqs),
        "frames": int(frames.sum()),
        "path_length_m": float(sum(s.path_length_m for s in seqs)),
        "kitti": metrics.summarize_segments(segs),
        "ate_rmse_m": float(np.sqrt(np.sum(frames * ate * ate) / frames.sum())),
        "ate_3d_rmse_m": float(np.sqrt(np.sum(frames * ate_3d * ate_3d) / frames.sum())),
        "rpe": {"pairs": int(n_rpe.sum()), "trans_rmse_m": pooled_rmse("trans_rmse_m"),
                "rot_rmse_deg": pooled_rmse("rot_rmse_deg")},
    }


# -- files ---------------------------------------------------------------------------------------


def _sniff_format(path: Path) -> str:
    """"kitti" (12 numbers a line) or "tum" (8); anything else is a PosesError."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                s = line.strip()
                if s and not s.startswith("#"):
                    n = len(s.split())
                    if n == 12:
                        return "kitti"
                    if n == 8:
                        return "tum"
                    raise PosesError(path, f"first pose line holds {n} numbers: expected 12 (KITTI) or 8 (TUM)")
    except FileNotFoundError:
        raise PosesError(path, "pose file not found") from None
    except IsADirectoryError:
        raise PosesError(path, "is a directory, expected a pose file") from None
    raise PosesError(path, "is empty (no pose lines)")


def _read(path: Path, fmt: str) -> tuple[np.ndarray | None, np.ndarray]:
    from egoga import formats

    kind = _sniff_format(path) if fmt == "auto" else fmt
    if kind == "kitti":
        return None, formats.read_kitti_poses(path)
    if kind == "tum":
        return formats.read_tum(path)
    raise ConfigError(f"format must be auto, kitti or tum, got {metrics.plain(fmt)}")


def _associate(t_gt: np.ndarray, t_est: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (gt, est) pairing each ground-truth stamp with the nearest estimate stamp, within ``max_diff``
    seconds, as evo's ``sync.matching_time_indices``: an estimate at a higher rate than the ground truth
    is scored at the poses nearest the ground truth's stamps.

    A tie (two estimate stamps equally near) goes to the earlier estimate stamp, as in evo. Each estimate
    is used at most once: an estimate nearest to several ground-truth stamps pairs with the nearest of
    them (a tie: the earlier), and the others stay unpaired (evo would pair it with each). The pairs are
    ordered by the ground-truth time (and so by the estimate's). Equal stamps go by file order."""
    t_gt, t_est = np.asarray(t_gt, float), np.asarray(t_est, float)
    empty = np.zeros(0, np.int64)
    if not len(t_gt) or not len(t_est):
        return empty, empty
    og, oe = np.argsort(t_gt, kind="stable"), np.argsort(t_est, kind="stable")
    tg, te = t_gt[og], t_est[oe]
    k = np.searchsorted(te, tg, side="left")  # te[k - 1] < tg <= te[k]
    up = np.minimum(k, len(te) - 1)
    lo = np.searchsorted(te, te[np.maximum(k - 1, 0)], side="left")  # the first of equal stamps
    d_up = np.where(k < len(te), te[up] - tg, np.inf)
    d_lo = np.where(k > 0, tg - te[lo], np.inf)
    ep = np.where(d_lo <= d_up, lo, up)  # nearest estimate of each gt stamp; a tie: the earlier
    d = np.minimum(d_lo, d_up)
    gp = np.flatnonzero(d <= max_diff)
    ep, d = ep[gp], d[gp]
    order = np.lexsort((gp, d, ep))  # by estimate, then the nearest gt stamp first, then the earlier
    first = np.ones(len(order), bool)
    first[1:] = ep[order][1:] != ep[order][:-1]
    keep = np.sort(order[first])  # gt-time order
    return og[gp[keep]].astype(np.int64), oe[ep[keep]].astype(np.int64)


def _kitti_times(path: Path, T: np.ndarray) -> np.ndarray | None:
    """The timestamps of the poses ``T`` of a KITTI pose file (the format holds none), where egoga's layouts
    keep them: an ``egoga run`` estimate ``NN_poses_kitti.txt`` has them in the ``NN_poses_tum.txt``
    written with it (the same positions); a ground truth ``ROOT/poses/NN.txt`` in ``ROOT/times/NN.txt``
    or ``ROOT/sequences/NN/times.txt`` (:func:`egoga.datasets.kitti.full_times`), a folder dataset's
    ``poses.txt`` in the ``times.txt`` beside it. None when none is found that holds one per pose."""
    from egoga.datasets.kitti import full_times

    if path.name.endswith("_poses_kitti.txt"):
        tum = path.with_name(path.name[: -len("_poses_kitti.txt")] + "_poses_tum.txt")
        if tum.is_file():
            t, T_tum = formats.read_tum(tum)
            if len(t) == len(T) and np.allclose(T_tum[:, :, 3], T[:, :, 3], atol=1e-6):
                return t
        return None
    times = full_times(path.parent.parent, path)
    if times is None and path.name == "poses.txt" and (path.parent / "times.txt").is_file():
        times = path.parent / "times.txt"
    t = None if times is None else formats.read_times(times)
    return t if t is not None and len(t) == len(T) else None


def _first_gap(t: np.ndarray) -> int | None:
    """The index of the first timestamp after a skipped frame: a step over 1.5 times the median step."""
    dt = np.diff(t)
    if not len(dt):
        return None
    gaps = np.flatnonzero(dt > 1.5 * np.median(dt))
    return int(gaps[0]) + 1 if gaps.size else None


def _load_pair(gt_path: Path, est_path: Path, name: str, truncate_gt: bool, fmt: str,
               t_max_diff: float) -> TrajectoryPair:
    t_gt, T_gt = _read(gt_path, fmt)
    t_est, T_est = _read(est_path, fmt)
    tum_gt, tum_est = t_gt is not None, t_est is not None
    if not tum_gt:
        t_gt = _kitti_times(gt_path, T_gt)
    if not tum_est:
        t_est = _kitti_times(est_path, T_est)
    if t_gt is not None and t_est is not None:  # both have timestamps: associate by them
        gi, ei = _associate(t_gt, t_est, t_max_diff)
        if len(gi) < 2:
            raise PosesError(est_path, f"fewer than 2 timestamps match {gt_path} within {t_max_diff} s")
        return TrajectoryPair(name=name, T_gt=T_gt[gi], T_est=T_est[ei], source=str(est_path))
    # Pose k with pose k: right only for an estimate of every frame from the first on.
    # A TUM estimate against a ground truth without timestamps: pose by pose where its own timestamps show it
    # skips no frame (the gap check below). A TUM ground truth against an estimate without them cannot be checked.
    if tum_gt:
        raise PosesError(est_path, f"a KITTI pose file without timestamps (none found where egoga keeps them) "
                         f"paired with the TUM trajectory {gt_path}: pairing them pose by pose would be wrong "
                         f"where the estimate skips frames; give both as TUM files")
    gap = None if t_est is None else _first_gap(t_est)
    if gap is not None:
        before, after = metrics.plain(t_est[gap - 1]), metrics.plain(t_est[gap])
        raise PosesError(est_path, f"the estimate skips frames (its timestamps step from {before} to {after} s "
                         f"at pose {gap}) but the ground truth {gt_path} has no timestamps to pair it by: pose "
                         f"by pose would pair every later pose with the wrong frame; give the ground truth's "
                         f"times.txt (ROOT/sequences/NN/times.txt) or a TUM ground truth")
    if len(T_gt) != len(T_est):
        if len(T_gt) > len(T_est) and truncate_gt:
            T_gt = T_gt[: len(T_est)]
        elif len(T_gt) > len(T_est):
            raise PosesError(est_path, f"holds {len(T_est)} poses but the ground truth {gt_path} holds "
                             f"{len(T_gt)}; pass --truncate-gt to score the estimate against the first "
                             f"{len(T_est)} ground-truth poses (an estimate of the first frames only)")
        else:
            raise PosesError(est_path, f"holds {len(T_est)} poses, more than the {len(T_gt)} of the ground "
                             f"truth {gt_path}")
    return TrajectoryPair(name=name, T_gt=T_gt, T_est=T_est, source=str(est_path))


def _sequence_name(p: Path) -> str:
    stem = p.stem
    for suffix in ("_poses_kitti", "_poses_tum"):
        if stem.endswith(suffix):
            return stem[: -len(suffix)]
    return stem


def _folder_estimates(folder: Path) -> list[tuple[str, Path]]:
    """(sequence name, file) of each estimate in a folder: one file per sequence. ``egoga run`` writes
    the same poses twice (``NN_poses_kitti.txt`` and ``NN_poses_tum.txt``): the KITTI file is scored, the
    TUM one left out. Two other files of one sequence are a ConfigError (pair them as files instead):
    scoring both would count that sequence twice in the pooled row."""
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise PosesError(folder, "folder holds no *.txt pose files")
    by_name: dict[str, list[Path]] = {}
    for f in files:
        by_name.setdefault(_sequence_name(f), []).append(f)
    out = []
    for name, fs in by_name.items():
        if len(fs) == 2 and {f.stem for f in fs} == {name + "_poses_kitti", name + "_poses_tum"}:
            fs = [f for f in fs if f.stem.endswith("_poses_kitti")]
        if len(fs) > 1:
            raise ConfigError(f"{folder} holds {len(fs)} estimates of sequence {name} "
                              f"({', '.join(f.name for f in fs)}): pair them with the ground truth as files")
        out.append((name, fs[0]))
    return out


def load_pairs(paths: Sequence[str | Path], truncate_gt: bool = False, fmt: str = "auto",
               t_max_diff: float = 0.01) -> list[TrajectoryPair]:
    """Read ``GT EST [GT EST ...]``: pose files (KITTI, or TUM: auto-detected), or folders.

    For two folders, every ``*.txt`` in the estimate folder is one sequence, named by its stem (minus
    ``_poses_kitti`` / ``_poses_tum``, as ``egoga run`` writes: of its two files of one run the KITTI one),
    paired with ``<name>.txt`` in the ground-truth folder. Poses are associated by timestamp (nearest
    within ``t_max_diff`` seconds) when both sides have timestamps: TUM files, or KITTI files whose
    timestamps egoga's layouts keep beside them (:func:`_kitti_times`: an ``egoga run`` estimate's TUM
    twin, a KITTI ground truth's times.txt), so that an estimate that skips frames is scored against
    the frames it has. Else KITTI files pair pose k with pose k, and a ground truth longer than the
    estimate is an error unless ``truncate_gt`` (then its first poses are used: an estimate of a
    sequence's first frames). Pose by pose is refused where it would pair the wrong frames: a TUM file
    paired with a KITTI file without timestamps, an estimate whose timestamps skip frames.
    """
    ps = [Path(p) for p in paths]
    if not ps or len(ps) % 2:
        raise ConfigError(f"expected pairs of GT EST paths, got {len(ps)} path(s)")
    out: list[TrajectoryPair] = []
    for gt, est in zip(ps[::2], ps[1::2]):
        if gt.is_dir() != est.is_dir():
            raise ConfigError(f"{gt} and {est}: pair two files or two folders")
        if gt.is_dir():
            ests = _folder_estimates(est)
            for name, e in ests:
                g = gt / f"{name}.txt"
                if not g.is_file():
                    raise PosesError(g, f"no ground truth for the estimate {e}")
                out.append(_load_pair(g, e, name, truncate_gt, fmt, t_max_diff))
        else:
            out.append(_load_pair(gt, est, _sequence_name(est), truncate_gt, fmt, t_max_diff))
    names = [p.name for p in out]
    if len(set(names)) != len(names):  # keep rows apart: name them by file instead
        for p in out:
            p.name = p.source
    return out


def evaluate_files(paths: Sequence[str | Path], lengths: Sequence[float] | None = None, step: int = 10,
                   rpe_delta: float = 1, rpe_unit: str = "frames", pitch: float = 0.0,
                   camera_height: float = 1.65, truncate_gt: bool = False, fmt: str = "auto",
                   t_max_diff: float = 0.01) -> EvalReport:
    """``egoga eval`` from Python: :func:`load_pairs` then :func:`evaluate`."""
    pairs = load_pairs(paths, truncate_gt=truncate_gt, fmt=fmt, t_max_diff=t_max_diff)
    return evaluate(pairs, lengths=lengths, step=step, rpe_delta=rpe_delta, rpe_unit=rpe_unit, pitch=pitch,
                    camera_height=camera_height)
