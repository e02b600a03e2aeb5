"""Where the remaining KITTI error sits, by the pairs' speed: egoga's written poses rebuilt with some pairs'
translation length or rotation replaced by the ground truth's, scored by the same devkit metric.

    python benchmarks/bench_oracle.py --root ../shared/data/kitti --runs RUN_00 RUN_07 RUN_06 RUN_01

Each RUN is an ``egoga run`` folder of a KITTI sequence (its ``SEQ_poses_kitti.txt``, camera-0 poses, the
first one the identity). For each threshold of ``--below`` (metres a pair, the ground truth's translation
length), every pair slower than it gets, in one row, the ground truth's translation length (the estimated
direction kept) and, in another, the ground truth's rotation (the estimated translation kept); the poses are
composed again from the first and scored pooled over the runs (devkit segment errors, ``--segments``). A
threshold of 0 is the run itself; one above every pair replaces that component on every pair. What such an
oracle gains is the most a better measurement of those pairs alone could gain: a keyframe scheme for slow
pairs, say, cannot do better than the length oracle below its speed. A last row scales each run's path to the
ground truth's length (one scale per drive).

    python benchmarks/bench_oracle.py --root ../shared/data/kitti --runs RUN_00 ... --pitch-gate 0.25,0.3,0.35,0.4 \
        --alt-runs NEAR_00 ...

``--pitch-gate`` instead tries rules for the pairs whose measured pitch change (frames.csv's ``dpitch``) exceeds each
threshold [deg]: their forward motion replaced by a prior from the pairs before (``GATE_MODES``), or by the
forward motion of another run of the same frames (``--alt-runs``), each pair's translation rescaled to it.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from egoga import formats, metrics, trajectory


def relative(T: np.ndarray) -> np.ndarray:
    """Consecutive relative poses inv(T_k) T_{k+1} of homogeneous poses (N, 4, 4) -> (N-1, 4, 4). The full
    inverse, not the transposed rotation: KITTI's printed rotations are orthonormal to about 1e-6 only, and the
    ground truth's own relative poses, composed again, must give its poses back."""
    return np.einsum("nij,njk->nik", np.linalg.inv(T[:-1]), T[1:])


def compose(first: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Poses from ``first`` (4x4) and consecutive relative poses ``rel`` (N-1, 4, 4): :func:`relative` undone."""
    out = np.empty((len(rel) + 1, 4, 4))
    out[0] = first
    for k in range(len(rel)):
        out[k + 1] = out[k] @ rel[k]
    return out


def rescaled(T_est: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """The estimated poses with each pair's translation scaled by ``factor`` (one per pair), composed again."""
    rel = relative(T_est)
    rel[:, :3, 3] *= np.asarray(factor, float)[:, None]
    return compose(T_est[0], rel)


def rebuild(T_est: np.ndarray, T_gt: np.ndarray, pick: np.ndarray, what: str) -> np.ndarray:
    """The estimated poses with the picked pairs' translation length (``what = "length"``) or rotation
    (``"rotation"``) taken from the ground truth, composed again from the estimate's first pose."""
    rel_e, rel_g = relative(T_est), relative(T_gt)
    if what == "length":
        n_e = np.linalg.norm(rel_e[:, :3, 3], axis=1)
        n_g = np.linalg.norm(rel_g[:, :3, 3], axis=1)
        ratio = np.where(n_e > 1e-9, n_g / np.maximum(n_e, 1e-9), 1.0)
        return rescaled(T_est, np.where(pick, ratio, 1.0))
    if what == "rotation":
        rel_e[pick, :3, :3] = rel_g[pick, :3, :3]
        return compose(T_est[0], rel_e)
    raise ValueError(what)


def load_run(run: Path, root: Path) -> tuple[str, np.ndarray, np.ndarray]:
    files = sorted(run.glob("*_poses_kitti.txt"))
    if len(files) != 1:
        raise SystemExit(f"{run}: expected one *_poses_kitti.txt, found {len(files)}")
    seq = files[0].name.split("_poses_kitti")[0]
    T_est = trajectory.to_homogeneous(formats.read_kitti_poses(files[0]))
    T_gt = trajectory.to_homogeneous(formats.read_kitti_poses(root / "poses" / f"{seq}.txt"))[: len(T_est)]
    if len(T_gt) != len(T_est):
        raise SystemExit(f"{run}: {len(T_est)} poses, but the ground truth of {seq} has {len(T_gt)}")
    return seq, T_est, T_gt


#: what a pair that pitches fast takes in the pitch-gate rows: the constant-acceleration motion of the three
#: pairs before it, the constant velocity, their blend with the search, or the prior only where the search leaves
#: it by over 10 / 15 %
GATE_MODES = ("accel", "velocity", "blend", "gate10", "gate15")


def pitch_gated(dx: np.ndarray, dpitch_deg: np.ndarray, threshold: float, mode: str,
                alternative: np.ndarray | None = None) -> np.ndarray:
    """Each pair's forward motion (``dx``, frames.csv's, pair k from frame k-1 to k) where the pairs whose measured
    pitch change exceeds ``threshold`` [deg] take what ``mode`` says (``"alternative"``: that run's forward motion).
    The priors are built from the motions already chosen, as a causal rule would; the first four pairs stay."""
    out = np.array(dx, float)
    for k in range(4, len(out)):
        if abs(dpitch_deg[k]) <= threshold:
            continue
        accel = float(np.mean(out[k - 3:k]) + (out[k - 1] - out[k - 3]) / 2.0)
        if mode == "accel":
            out[k] = accel
        elif mode == "velocity":
            out[k] = out[k - 1]
        elif mode == "blend":
            out[k] = 0.5 * dx[k] + 0.5 * accel
        elif mode.startswith("gate"):
            if abs(dx[k] - accel) > float(mode[4:]) / 100.0 * accel:
                out[k] = accel
        elif mode == "alternative":
            out[k] = alternative[k]
        else:
            raise ValueError(mode)
    return out


def frames_columns(run: Path, *names: str) -> list[np.ndarray]:
    """Columns of a run's ``*_frames.csv`` as float arrays, one row a frame (pair k: frame k-1 to k)."""
    files = sorted(run.glob("*_frames.csv"))
    if len(files) != 1:
        raise SystemExit(f"{run}: expected one *_frames.csv, found {len(files)}")
    with open(files[0], newline="") as fh:
        rows = list(csv.DictReader(fh))
    missing = [n for n in names if rows and n not in rows[0]]
    if missing:
        raise SystemExit(f"{files[0]}: no column {', '.join(missing)}")
    return [np.array([float(r[n]) for r in rows]) for n in names]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, required=True, help="KITTI root holding poses/")
    ap.add_argument("--runs", type=Path, nargs="+", required=True, help="egoga run folders of KITTI sequences")
    ap.add_argument("--below", default="0,0.3,0.5,0.7,1000", help="pair speeds [m a pair], comma-separated")
    ap.add_argument("--segments", default="10,20,30,40,50", help="KITTI segment lengths [m]")
    ap.add_argument("--pitch-gate", default=None,
                    help="measured pitch changes [deg a pair], comma-separated: the pitch-gate rows instead")
    ap.add_argument("--alt-runs", type=Path, nargs="*", default=[],
                    help="with --pitch-gate: runs of the same sequences (in order) whose forward motion such pairs "
                         "take in one more row, e.g. runs with [bev] x_max = 15")
    ap.add_argument("--json", type=Path, default=None, help="write every figure here")
    args = ap.parse_args(argv)
    lengths = [float(v) for v in args.segments.split(",")]
    runs = [load_run(r, args.root) for r in args.runs]
    seqs = [s for s, _, _ in runs]
    rows = []

    def score(label: str, at: float, picked: int, pairs: list) -> None:
        r = metrics.kitti_segment_errors_pooled(pairs, lengths=lengths)
        per = [(p["t_err_pct"], p["r_err_deg_per_100m"]) for p in r["per_sequence"]]
        rows.append({"replaced": label, "at": at, "pairs": picked, "t_err_pct": r["t_err_pct"],
                     "r_err_deg_per_100m": r["r_err_deg_per_100m"], "per_run": dict(zip(seqs, per))})
        print(f"{label:11} {at:9.2f} {picked:6d}  {r['t_err_pct']:6.2f} / {r['r_err_deg_per_100m']:5.2f}       "
              + "  ".join(f"{t:.2f} / {e:.2f}" for t, e in per))

    head = "below [m]" if args.pitch_gate is None else "over [deg]"
    print(f"{'replaced':11} {head:>9} {'pairs':>6}  pooled t_err / r_err   "
          f"per run t_err / r_err ({', '.join(seqs)})")
    if args.pitch_gate is None:
        for what in ("length", "rotation"):
            for below in (float(v) for v in args.below.split(",")):
                pairs, picked = [], 0
                for _, T_est, T_gt in runs:
                    d = np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1)
                    pick = d < below
                    picked += int(pick.sum())
                    pairs.append((T_gt, rebuild(T_est, T_gt, pick, what)))
                score(what, below, picked, pairs)
        # one scale per run: each path scaled to the ground truth's length
        pairs = []
        for _, T_est, T_gt in runs:
            n_e = np.linalg.norm(relative(T_est)[:, :3, 3], axis=1).sum()
            n_g = np.linalg.norm(relative(T_gt)[:, :3, 3], axis=1).sum()
            pairs.append((T_gt, rescaled(T_est, np.full(len(T_est) - 1, n_g / n_e))))
        score("scale", 0.0, 0, pairs)
    else:
        if args.alt_runs and len(args.alt_runs) != len(args.runs):
            raise SystemExit("--alt-runs needs one run per --runs run, in the same order")
        frames = [frames_columns(r, "dx", "dpitch") for r in args.runs]
        alts = [frames_columns(r, "dx")[0] for r in args.alt_runs]
        modes = GATE_MODES + (("alternative",) if alts else ())
        for threshold in (float(v) for v in args.pitch_gate.split(",")):
            for mode in modes:
                pairs, picked = [], 0
                for i, ((_, T_est, T_gt), (dx, dpitch)) in enumerate(zip(runs, frames)):
                    out = pitch_gated(dx, np.degrees(dpitch), threshold, mode, alts[i] if alts else None)
                    picked += int(np.sum(out[1:] != dx[1:]))
                    factor = np.where(dx[1:] > 1e-6, out[1:] / np.maximum(dx[1:], 1e-6), 1.0)
                    pairs.append((T_gt, rescaled(T_est, factor)))
                score(mode, threshold, picked, pairs)
    if args.json:
        formats.atomic_write_text(args.json, json.dumps({"runs": [str(r) for r in args.runs], "rows": rows},
                                                        indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
