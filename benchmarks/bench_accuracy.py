"""Accuracy (and CPU/GPU speed) of full runs over KITTI sequences: one table, one JSON.

    python benchmarks/bench_accuracy.py --root ../shared/data/kitti --sequences 00,07,06,01 --device cpu
    python benchmarks/bench_accuracy.py --root ../shared/data/kitti --seeds 0,1,2,3     # the GA's seed spread
    python benchmarks/bench_accuracy.py --root ../shared/data/kitti --dataset replay \
        --sequences 00,01,02,03,04,05,06,07,08,09,10 --segments 100,200,300,400,500,600,700,800
        # every KITTI drive, whole, on the synthetic road (egoga.datasets.replay: no images needed)

For each sequence: per-frame errors (forward, lateral, yaw; mean |.| and RMSE), KITTI segment errors
(lengths as the pipeline picks them: 10-50 m for the short shared subsets), planar ATE, pairs/s, the
camera height the run used and where it came from, and the run's scale (estimated over ground-truth
path length). Then the devkit's pooled score over all the sequences (every segment of every sequence
averaged), per GA seed (``--seeds``, each overriding ``ga.seed``), and its mean over the seeds.

Reference trajectories: every ``ROOT/results/KITTI_<seq>_<NAME>.txt`` (another system's KITTI pose file
for the whole sequence, e.g. ORB-SLAM2 stereo) is scored on the same frames and segments three ways:
NAME against the ground truth, egoga against the ground truth, and egoga against NAME. Where two
systems agree much better with each other than either does with the ground truth, the ground truth's
own error dominates that figure. ``path ratio`` is a trajectory's path length over the ground truth's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from egoga import config as config_mod
from egoga import formats, metrics, trajectory
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline


def _path(T: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())


def _axis_rotation_gap(T_a: np.ndarray, T_b: np.ndarray, gap: int = 10) -> list[float]:
    """Mean |rotation difference| [deg] about the camera's x (pitch), y (yaw) and z (roll) axes between
    the motions of two trajectories over `gap` frames."""
    from scipy.spatial.transform import Rotation

    out = []
    for i in range(len(T_a) - gap):
        ra = np.linalg.inv(T_a[i]) @ T_a[i + gap]
        rb = np.linalg.inv(T_b[i]) @ T_b[i + gap]
        out.append(Rotation.from_matrix(rb[:3, :3].T @ ra[:3, :3]).as_rotvec())
    return [float(v) for v in np.degrees(np.abs(np.array(out)).mean(axis=0))]


def reference_rows(root: Path, seq: str, T_gt: np.ndarray, T_est: np.ndarray, lengths) -> list[dict]:
    """Scores against each reference trajectory of `seq` found under ROOT/results (see the module doc)."""
    rows = []
    for ref_file in sorted((root / "results").glob(f"KITTI_{seq}_*.txt")):
        name = ref_file.stem.split("_", 2)[2]
        T_ref = trajectory.to_homogeneous(formats.read_kitti_poses(ref_file))[: len(T_est)]
        if len(T_ref) < len(T_est):
            print(f"  {name}: {len(T_ref)} poses for {len(T_est)} frames, skipped", flush=True)
            continue
        row = {"reference": name, "file": ref_file.name}
        for key, (a, b) in {"ref_vs_gt": (T_gt, T_ref), "egoga_vs_gt": (T_gt, T_est),
                            "egoga_vs_ref": (T_ref, T_est)}.items():
            k = metrics.kitti_segment_errors(a, b, lengths)
            row[key] = {"t_err_pct": k["t_err_pct"], "r_err_deg_per_100m": k["r_err_deg_per_100m"]}
        row["path_ratio"] = {"ref": _path(T_ref) / _path(T_gt), "egoga": _path(T_est) / _path(T_gt)}
        row["rotation_gap10_deg_xyz"] = {"ref_vs_gt": _axis_rotation_gap(T_ref, T_gt),
                                         "egoga_vs_gt": _axis_rotation_gap(T_est, T_gt),
                                         "egoga_vs_ref": _axis_rotation_gap(T_est, T_ref)}
        rows.append(row)
        print(f"  {name:>8s}: vs GT t_err {row['ref_vs_gt']['t_err_pct']:.2f} % r_err "
              f"{row['ref_vs_gt']['r_err_deg_per_100m']:.2f} | egoga vs {name} t_err "
              f"{row['egoga_vs_ref']['t_err_pct']:.2f} % r_err {row['egoga_vs_ref']['r_err_deg_per_100m']:.2f} | "
              f"path ratio to GT: {name} {row['path_ratio']['ref']:.4f}, egoga {row['path_ratio']['egoga']:.4f}",
              flush=True)
        g = row["rotation_gap10_deg_xyz"]
        print("            rotation over 10 frames, mean |diff| about camera x / y / z [deg]: " +
              " | ".join(f"{k} " + " / ".join(f"{v:.3f}" for v in g[k]) for k in g), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequences", default="00,07,06,01")
    ap.add_argument("--dataset", default="kitti", help="kitti | replay (the synthetic road along ROOT/poses)")
    ap.add_argument("--segments", default=None,
                    help="KITTI segment lengths [m], comma-separated [default: as the pipeline picks them]")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--config", default=None)
    ap.add_argument("--seeds", default=None, help="GA seeds, comma-separated [default: the config's ga.seed]")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = config_mod.load_config(args.config, {"device": args.device})
    seeds = [int(v) for v in args.seeds.split(",")] if args.seeds else [int(cfg["ga"]["seed"])]
    segments = [float(v) for v in args.segments.split(",")] if args.segments else None
    rows, pooled = [], []
    for seed in seeds:
        cfg_s = config_mod.load_config(args.config, {"device": args.device, "ga": {"seed": seed}})
        pairs = []
        for seq in (v.strip() for v in args.sequences.split(",")):
            ds = open_dataset(args.dataset, root=args.root, sequence=seq)
            pipe = OdometryPipeline(ds, cfg_s, segment_lengths=segments)
            r = pipe.run()
            s = r.summary
            e, k, a, att = s["per_frame_error"], s["kitti"], s["ate"], s["attitude"]
            rows.append({"seed": seed, "dataset": args.dataset, "sequence": seq, "frames": s["frames"],
                         "path_m": s["path_length_m"], "speed_scan_pairs": s.get("speed_scan_pairs"),
                         "device": s["device"], "pairs_per_s": s["pairs_per_s"], "per_frame_error": e, "kitti": k,
                         "ate": a, "flagged": s["flagged_pairs"], "height_m": att["height_m"],
                         "height_from": att["height_from"], "scale": s["scale"]})
            print(f"seed {seed} {seq}: {s['frames']:4d} fr {s['path_length_m']:6.1f} m | fwd {e['dx_mean_abs_m']:.3f}/"
                  f"{e['dx_rmse_m']:.3f} m | lat {e['dy_mean_abs_m']:.3f}/{e['dy_rmse_m']:.3f} m | yaw "
                  f"{e['dtheta_mean_abs_deg']:.3f}/{e['dtheta_rmse_deg']:.3f} deg | t_err {k['t_err_pct']:.2f} % "
                  f"r_err {k['r_err_deg_per_100m']:.2f} deg/100m ({k['lengths'][0]:g}-{k['lengths'][-1]:g} m) | "
                  f"ATE {a['rmse_m']:.2f} m | height {att['height_m']:.4f} m, scale {s['scale']['ratio']:.4f} | "
                  f"{s['pairs_per_s']:.1f} pairs/s on {s['device']}", flush=True)
            T_gt = trajectory.to_homogeneous(pipe.gt_kitti_poses())
            T_est = trajectory.to_homogeneous(r.T_cam0_cam)
            pairs.append((T_gt, T_est))
            # Other systems' trajectories are of the real images, so only a KITTI run is scored against them.
            rows[-1]["references"] = reference_rows(Path(args.root), seq, T_gt, T_est, k["lengths"]) \
                if args.dataset == "kitti" else []
        lengths = segments or rows[-1]["kitti"]["lengths"]
        p = metrics.kitti_segment_errors_pooled(pairs, lengths=lengths)
        pooled.append({"seed": seed, "t_err_pct": p["t_err_pct"], "r_err_deg_per_100m": p["r_err_deg_per_100m"],
                       "segments": p["segments"]})
        print(f"seed {seed} pooled ({lengths[0]:g}-{lengths[-1]:g} m, {p['segments']} segments): t_err "
              f"{p['t_err_pct']:.2f} % r_err {p['r_err_deg_per_100m']:.2f} deg/100m", flush=True)
    mean = {"t_err_pct": float(np.mean([p["t_err_pct"] for p in pooled])),
            "r_err_deg_per_100m": float(np.mean([p["r_err_deg_per_100m"] for p in pooled]))}
    if len(seeds) > 1:
        print(f"mean over seeds {','.join(map(str, seeds))}: t_err {mean['t_err_pct']:.2f} % r_err "
              f"{mean['r_err_deg_per_100m']:.2f} deg/100m", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "config": cfg, "seeds": seeds,
                                              "runs": rows, "pooled": pooled, "pooled_mean": mean},
                                             indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
