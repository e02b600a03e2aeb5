"""Throughput of the per-candidate cost alone (eq. 8-10): `Odometry.evaluate` of N candidates on one
real KITTI pair, as the GA's candidates look (7 genes around a 0.4-1.0 m forward motion).

No search, no front end, no frame loading in the timed region, so two builds can be compared on a
shared machine more steadily than whole runs allow. Reports the best of --repeat calls, in ms and
in samples (candidate x valid reference cell) per second, and a checksum of the costs, which two
builds that agree bit for bit print identically. Set OMP_NUM_THREADS for the CPU's thread count.

    OMP_NUM_THREADS=1 python benchmarks/bench_cost.py --root ../shared/data/kitti --device cpu
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

import numpy as np

from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--frame", type=int, default=40, help="the pair is (frame, frame + 1)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--candidates", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    ds = open_dataset("kitti", root=args.root, sequence=args.sequence, max_frames=args.frame + 2)
    cfg = config_mod.merge(config_mod.load_config(None, None), {"device": args.device})
    odo = OdometryPipeline(ds, cfg).make_odometry()
    odo.load_frame(ds[args.frame].image, 0)
    odo.load_frame(ds[args.frame + 1].image, 1)
    rng = np.random.default_rng(args.seed)
    n = args.candidates
    genes = [rng.uniform(0.4, 1.0, n), rng.uniform(-0.05, 0.05, n), rng.uniform(-0.02, 0.02, n)]
    genes += [rng.uniform(-0.005, 0.005, n) for _ in range(4)]  # pitch, dpitch, roll, droll [rad]
    cands = np.column_stack(genes).astype(np.float32)
    cost, overlap = odo.evaluate(0, 1, cands)  # warm-up, and the reference for the repeats
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        again, _ = odo.evaluate(0, 1, cands)
        times.append(time.perf_counter() - t0)
        if not np.array_equal(again, cost):
            raise SystemExit("the same candidates gave different costs on a repeat")
    best = min(times)
    samples = float(np.sum(overlap, dtype=np.float64))
    print(json.dumps({
        "device": odo.device, "sequence": args.sequence, "frame": args.frame, "candidates": n,
        "reference_cells": odo.n_cells, "best_ms": best * 1e3, "median_ms": float(np.median(times)) * 1e3,
        "samples_per_s": samples / best,
        "cost_sha256": hashlib.sha256(np.ascontiguousarray(cost).tobytes()).hexdigest()[:16],
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
