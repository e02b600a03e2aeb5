"""Throughput of the image rotation front end (egoga.rotation) on a real sequence, by how it is spread
over the CPU: Python threads (OpenCV's own threads on or off) or worker processes.

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --sequence 07 --workers 16

One line per variant: pairs/s over every pair of the sequence (frames decoded first), and the result
is checked to be the same rotations in every variant.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.rotation import ImageRotation

_FE = None


def _init(K, R_vc, cv_threads):
    global _FE
    cv2.setNumThreads(cv_threads)
    _FE = ImageRotation(K, R_vc)


def _estimate(ab):
    e = _FE.estimate(*ab)
    return None if e is None else e.as_prior()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    ds = open_dataset("kitti", root=args.root, sequence=args.sequence)
    cfg = config_mod.load_config(None, {"device": "cpu"})
    cam = config_mod.resolve_camera(cfg, ds.camera)
    T_vc = config_mod.T_vehicle_camera(cam)
    fe = ImageRotation.for_camera(cam, T_vc)
    imgs = [ds[i].image for i in range(len(ds))]
    pairs = list(zip(imgs[:-1], imgs[1:]))
    rows, ref = [], None
    default_threads = cv2.getNumThreads()
    variants = [("threads", args.workers, default_threads), ("threads", args.workers, 1),
                ("processes", args.workers, 1), ("threads", 1, default_threads)]
    for kind, workers, cv_threads in variants:
        if kind == "threads":
            cv2.setNumThreads(cv_threads)
            _init(fe.K, fe.R_vc, cv_threads)
            pool = ThreadPoolExecutor(max_workers=workers)
        else:
            pool = ProcessPoolExecutor(max_workers=workers, initializer=_init, initargs=(fe.K, fe.R_vc, cv_threads))
            list(pool.map(_estimate, pairs[: 2 * workers]))  # start the workers (imports) before timing
        with pool:
            t0 = time.perf_counter()
            out = list(pool.map(_estimate, pairs, chunksize=1))
            dt = time.perf_counter() - t0
        cv2.setNumThreads(default_threads)
        same = ref is None or all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(out, ref))
        ref = ref or out
        rows.append({"kind": kind, "workers": workers, "opencv_threads": cv_threads, "pairs_per_s": len(pairs) / dt,
                     "same_rotations": bool(same)})
        print(f"{kind:9s} workers {workers:3d} opencv threads {cv_threads:3d}: {len(pairs) / dt:8.1f} pairs/s"
              f"  (same rotations: {same})", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "sequence": ds.sequence,
                                              "cpus": os.cpu_count(), "runs": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
