"""Cost of one GA generation on a device: median search time at a fixed number of generations.

The slope of time against generations (stall rule off) is the per-generation latency; the intercept
is the seed generation plus launch and synchronisation.

    python benchmarks/bench_generations.py --root ../shared/data/kitti --sequence 07 --device cuda
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--generations", default="0,10,20,40")
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args(argv)
    ds = open_dataset("kitti", root=args.root, sequence=args.sequence, max_frames=12)
    frames = [ds[i].image for i in range(len(ds))]
    rows = []
    for g in [int(v) for v in args.generations.split(",")]:
        cfg = config_mod.load_config(None, {"device": args.device, "ga": {"max_iter": g, "stall_generations": 0}})
        odo = OdometryPipeline(ds, cfg).make_odometry()
        odo.load_frame(frames[5], 0)
        odo.load_frame(frames[6], 1)
        for _ in range(50):
            odo.search(0, 1, (0.8, 0.0, 0.0), 1)
        ts = []
        for i in range(args.repeat):
            a = time.perf_counter()
            r = odo.search(0, 1, (0.8, 0.0, 0.0), i)
            ts.append(time.perf_counter() - a)
        assert r["generations"] == g
        rows.append((g, float(np.median(ts)) * 1e6))
        print(f"{odo.device}: {g:3d} generations: search {rows[-1][1]:8.1f} us (median of {args.repeat})", flush=True)
    if len(rows) >= 2:
        g = np.array([r[0] for r in rows], float)
        t = np.array([r[1] for r in rows])
        slope, icpt = np.polyfit(g, t, 1)
        print(f"per generation {slope:.2f} us, fixed {icpt:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
