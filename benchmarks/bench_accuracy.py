"""Accuracy (and CPU/GPU speed) of full runs over KITTI sequences: one table, one JSON.

    python benchmarks/bench_accuracy.py --root ../shared/data/kitti --sequences 00,07,06,01 --device cpu

For each sequence: per-frame errors (forward, lateral, yaw; mean |.| and RMSE), KITTI segment errors
(lengths as the pipeline picks them: 10-50 m for the short shared subsets), planar ATE, pairs/s.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequences", default="00,07,06,01")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = config_mod.load_config(args.config, {"device": args.device})
    rows = []
    for seq in args.sequences.split(","):
        ds = open_dataset("kitti", root=args.root, sequence=seq.strip())
        r = OdometryPipeline(ds, cfg).run()
        s = r.summary
        e, k, a = s["per_frame_error"], s["kitti"], s["ate"]
        rows.append({"sequence": seq, "frames": s["frames"], "path_m": s["path_length_m"], "device": s["device"],
                     "pairs_per_s": s["pairs_per_s"], "per_frame_error": e, "kitti": k, "ate": a,
                     "flagged": s["flagged_pairs"]})
        print(f"{seq}: {s['frames']:4d} fr {s['path_length_m']:6.1f} m | fwd {e['dx_mean_abs_m']:.3f}/"
              f"{e['dx_rmse_m']:.3f} m | lat {e['dy_mean_abs_m']:.3f}/{e['dy_rmse_m']:.3f} m | yaw "
              f"{e['dtheta_mean_abs_deg']:.3f}/{e['dtheta_rmse_deg']:.3f} deg | t_err {k['t_err_pct']:.2f} % "
              f"r_err {k['r_err_deg_per_100m']:.2f} deg/100m ({k['lengths'][0]:g}-{k['lengths'][-1]:g} m) | "
              f"ATE {a['rmse_m']:.2f} m | {s['pairs_per_s']:.1f} pairs/s on {s['device']}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "config": cfg, "runs": rows},
                                             indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
