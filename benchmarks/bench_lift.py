"""The 3-D lift over whole KITTI sequences: what summing the measured pitch and roll changes does to the
devkit's 100-800 m errors, and what the roll leak (``output.roll_leak_per_m``) buys.

    python benchmarks/bench_lift.py --root ../shared/data/kitti
    python benchmarks/bench_lift.py --root ../shared/data/kitti --runs RUN_00 RUN_01 RUN_06 RUN_07

The shared subsets are 52-117 m long: too short for the devkit's segments, and too short for a bias
of the measured attitude changes to show. So the lift is isolated on the ground truth of every
sequence under ROOT/poses (00-10, full length): each sequence's true planar motions, lifted
(:func:`egoga.trajectory.lift_to_kitti`) by its true pitch and roll changes plus an error per pair,
a bias (deg per pair) and white noise (``--noise-deg``), are scored with the devkit metric, pooled
over the sequences. The planar motion is exact throughout, so every figure is the lift's own share
of t_err and r_err. Rows: the flat output (no lift), the true changes, and each (pitch bias, roll
bias) of ``--biases``; columns: the roll leaks of ``--leaks``.

``--tilt`` then scores the axes of the written poses (``output.axes_pitch``): the image's rotations
simulated as the ground truth's seen in axes pitched by ``--tilt`` (KITTI's -0.0075 rad), with the
same white noise, written in the image's axes (0) and in the ground truth's (``axes_pitch = tilt``).

``--runs`` first prints what egoga's runs measured: each run's pitch, roll and yaw change errors per
pair against its sequence's ground truth (mean = bias, std, lag-1 autocorrelation), the source of
the biases and noise to try.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from egoga import config as config_mod
from egoga import formats, metrics, trajectory
from egoga.datasets.base import CameraSpec
from egoga.datasets.kitti import KITTI_CAMERA_HEIGHT, KITTI_MOUNTING_PITCH

#: (pitch, roll) bias per pair [deg]: none, the subsets' pooled, and the range of single subsets.
DEFAULT_BIASES = "0:0,0.002:-0.001,0.005:0,0:0.015,0.005:-0.015,-0.003:0.008"


def true_motions(T_world_cam: np.ndarray, T_vc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planar motions (N-1, 3) and (yaw, pitch, roll) changes (N-1, 3) of the vehicle between frames."""
    return (trajectory.kitti_to_vehicle_motions(T_world_cam, T_vc),
            trajectory.kitti_to_vehicle_rotations(T_world_cam, T_vc))


def measured_errors(run_dir: Path, root: Path) -> dict:
    """A run's per-pair attitude-change errors against its sequence's ground truth [deg]."""
    summary = json.loads((run_dir / "summary.json").read_text())
    cfg = json.loads((run_dir / "config.json").read_text())
    seq = summary["sequence"]
    T_vc = config_mod.T_vehicle_camera(CameraSpec(**cfg["resolved_camera"]))
    lines = (run_dir / f"{seq}_frames.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    est = np.array([[float(r[k]) for k in ("dtheta", "dpitch", "droll")] for r in rows[1:]])
    poses = formats.read_kitti_poses(root / "poses" / f"{seq}.txt")[: len(rows)]
    _, gt = true_motions(poses, T_vc)
    err = np.degrees(est - gt)
    out = {"sequence": seq, "pairs": len(err)}
    for i, name in enumerate(("yaw", "pitch", "roll")):
        e = err[:, i]
        out[name] = {"bias": float(e.mean()), "std": float(e.std()), "lag1": float(np.corrcoef(e[:-1], e[1:])[0, 1])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="KITTI root holding poses/")
    ap.add_argument("--sequences", default=None, help="comma-separated (default: every ROOT/poses/*.txt)")
    ap.add_argument("--leaks", default="0,0.0005,0.001,0.002,0.004", help="roll leaks to try [1/m]")
    ap.add_argument("--biases", default=DEFAULT_BIASES, help="pitch:roll bias pairs [deg per pair]")
    ap.add_argument("--noise-deg", type=float, default=0.03, help="white noise per pair on both [deg]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=Path, nargs="*", default=[], help="egoga run folders to measure first")
    ap.add_argument("--tilt", type=float, default=-0.0075,
                    help="pitch of the ground truth's axes against the image's [rad] for the axes table")
    ap.add_argument("--json", type=Path, default=None, help="write every figure here")
    a = ap.parse_args(argv)

    report: dict = {"runs": [measured_errors(r, a.root) for r in a.runs]}
    for r in report["runs"]:
        parts = [f"{k} bias {r[k]['bias']:+.4f} std {r[k]['std']:.4f} lag1 {r[k]['lag1']:+.2f}"
                 for k in ("yaw", "pitch", "roll")]
        print(f"run {r['sequence']} ({r['pairs']} pairs), error per pair [deg]: " + "; ".join(parts))

    seqs = a.sequences.split(",") if a.sequences else sorted(p.stem for p in (a.root / "poses").glob("*.txt"))
    T_vc = trajectory.T_vehicle_camera(trajectory.level_mounting_rotation(KITTI_MOUNTING_PITCH), KITTI_CAMERA_HEIGHT)
    data = {}
    for s in seqs:
        P = formats.read_kitti_poses(a.root / "poses" / f"{s}.txt")
        data[s] = (P, *true_motions(P, T_vc))
    leaks = [float(x) for x in a.leaks.split(",")]
    biases = [tuple(float(v) for v in b.split(":")) for b in a.biases.split(",")]

    def score(dp_dr) -> dict:
        pairs = []
        for s, (P, m, ang) in data.items():
            dp, dr, leak, *rest = dp_dr(s, m, ang)
            axes, yaw = (rest + [0.0, None])[:2]
            if yaw is not None:
                m = np.column_stack([m[:, :2], yaw])
            pairs.append((P, trajectory.lift_to_kitti(m, dp, dr, T_vc, roll_leak_per_m=leak, axes_pitch=axes)))
        r = metrics.kitti_segment_errors_pooled(pairs)
        return {"t_err": r["t_err_pct"], "r_err": r["r_err_deg_per_100m"],
                "per_sequence": {s: [x["t_err_pct"], x["r_err_deg_per_100m"]] for s, x in zip(data, r["per_sequence"])}}

    def fmt(r):
        return f"{r['t_err']:.2f} / {r['r_err']:.3f}"

    report["flat"] = score(lambda s, m, ang: (0 * ang[:, 1], 0 * ang[:, 2], 0.0))
    report["true"] = score(lambda s, m, ang: (ang[:, 1], ang[:, 2], 0.0))
    print(f"\n{len(data)} sequences ({', '.join(data)}), pooled t_err [%] / r_err [deg/100 m], 100-800 m segments")
    print(f"flat output: {fmt(report['flat'])}; lifted by the true changes: {fmt(report['true'])}")
    print("\n| pitch / roll bias [deg/pair] | " + " | ".join(f"leak {x:g} /m" for x in leaks) + " |")
    print("|---" * (len(leaks) + 1) + "|")
    report["grid"] = []
    for bp, br in biases:
        noise = {s: (np.random.default_rng([a.seed, i, 0]).normal(size=len(m)),
                     np.random.default_rng([a.seed, i, 1]).normal(size=len(m)))
                 for i, (s, (P, m, ang)) in enumerate(data.items())}
        cells = []
        for leak in leaks:
            def dp_dr(s, m, ang, leak=leak, bp=bp, br=br, noise=noise):
                n_p, n_r = noise[s]
                return (ang[:, 1] + np.radians(bp + a.noise_deg * n_p), ang[:, 2] + np.radians(br + a.noise_deg * n_r),
                        leak)
            r = score(dp_dr)
            cells.append(r)
            report["grid"].append({"pitch_bias_deg": bp, "roll_bias_deg": br, "leak_per_m": leak, **r})
        print(f"| {bp:+g} / {br:+g} | " + " | ".join(fmt(r) for r in cells) + " |")
    # The axes: the image's rotations are the ground truth's in axes pitched by -tilt (writing them with
    # axes_pitch = tilt gives the ground truth's back), plus the same white noise on pitch and roll.
    print(f"\n| image's rotations, axes pitch {a.tilt:g} rad | " + " | ".join(f"leak {x:g} /m" for x in leaks) + " |")
    print("|---" * (len(leaks) + 1) + "|")
    noise = {s: (np.random.default_rng([a.seed, i, 0]).normal(size=len(m)),
                 np.random.default_rng([a.seed, i, 1]).normal(size=len(m)))
             for i, (s, (P, m, ang)) in enumerate(data.items())}
    report["axes"] = []
    for label, written in (("written in the image's axes (0)", 0.0),
                           (f"written in the ground truth's ({a.tilt:g})", a.tilt)):
        cells = []
        for leak in leaks:
            def dp_dr(s, m, ang, leak=leak, written=written):
                th, dp, dr = trajectory.align_axes(m[:, 2], ang[:, 1], ang[:, 2], -a.tilt)
                n_p, n_r = noise[s]
                return (dp + np.radians(a.noise_deg * n_p), dr + np.radians(a.noise_deg * n_r), leak, written, th)
            r = score(dp_dr)
            cells.append(r)
            report["axes"].append({"tilt": a.tilt, "axes_pitch": written, "leak_per_m": leak, **r})
        print(f"| {label} | " + " | ".join(fmt(r) for r in cells) + " |")
    if a.json:
        a.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
