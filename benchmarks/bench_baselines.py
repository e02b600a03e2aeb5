"""The baselines (egoga.baselines) on KITTI sequences: segment errors and speed, one table, one JSON.

    python benchmarks/bench_baselines.py --root ../shared/data/kitti --sequences 00,01,06,07

For each baseline and sequence: KITTI devkit segment errors (t_err %, r_err deg/100 m; 10-50 m segments
by default, as the pipeline uses for the short shared subsets), per-frame errors, fallback count and
pairs/s of estimator time (decode excluded) on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from egoga import config as config_mod
from egoga import metrics, trajectory
from egoga.baselines import BASELINES
from egoga.datasets import open_dataset


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequences", default="00,01,06,07")
    ap.add_argument("--methods", default=",".join(BASELINES))
    ap.add_argument("--lengths", default="10,20,30,40,50", help="segment lengths [m]")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    cfg = config_mod.load_config(args.config)
    lengths = tuple(float(v) for v in args.lengths.split(","))
    rows = []
    for seq in (s.strip() for s in args.sequences.split(",")):
        ds = open_dataset("kitti", root=args.root, sequence=seq, max_frames=args.max_frames)
        T_vc = config_mod.T_vehicle_camera(config_mod.resolve_camera(cfg, ds.camera))
        gt_m = trajectory.kitti_to_vehicle_motions(ds.gt_T_world_cam, T_vc)
        for name in (m.strip() for m in args.methods.split(",")):
            res = BASELINES[name](ds, cfg).run()
            k = metrics.kitti_segment_errors(ds.gt_T_world_cam, trajectory.vehicle_to_kitti(res.poses, T_vc),
                                             lengths=lengths)
            e = metrics.motion_errors(res.motions, gt_m)
            fallbacks = sum("fallback" in f for f in res.flags)
            rows.append({"method": name, "sequence": seq, "frames": len(ds), "t_err_pct": k["t_err_pct"],
                         "r_err_deg_per_100m": k["r_err_deg_per_100m"], "segments": k["segments"],
                         "pairs_per_s": res.pairs_per_s, "seconds": res.seconds, "fallbacks": fallbacks,
                         "per_frame_error": e})
            print(f"{name:10s} {seq}: {len(ds):4d} fr | t_err {k['t_err_pct']:6.2f} % r_err "
                  f"{k['r_err_deg_per_100m']:6.2f} deg/100m | fwd {e['dx_mean_abs_m']:.3f} m lat "
                  f"{e['dy_mean_abs_m']:.3f} m yaw {e['dtheta_mean_abs_deg']:.3f} deg | fallback {fallbacks:3d} | "
                  f"{res.pairs_per_s:6.1f} pairs/s", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": platform.processor()
                                              or platform.machine(), "cpus": os.cpu_count(),
                                              "lengths": lengths, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
