"""Throughput and latency of the estimator on a real sequence, CPU and CUDA in one run.

Frames are decoded into host memory first; the timed region is `register_frame` (frame in host
memory -> pose), one call per frame, over the whole sequence, repeated. Reports per device:
pairs/s (steady state), per-pair latency (median, p99), candidate evaluations/s and BEV cell
samples/s, plus the work per pair (cells x candidates x generations).

The image rotation front end (egoga.rotation, on the CPU, as the pipeline runs it: one thread per
core over the pairs) is timed on its own first; its rotations are then handed to every
register_frame call, as in the pipeline (``--rotation none``: the search finds the rotation too).

    python benchmarks/bench_throughput.py --root ../shared/data/kitti --sequence 07 --out bench.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import egoga
from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline


def rotation_priors(pipe: OdometryPipeline, frames: list, workers: int) -> tuple[list, dict]:
    """The pipeline's image rotations of every pair (None for the first frame and refused pairs), and
    the front end's timing with `workers` threads."""
    from egoga.rotation import pair_threads

    fe = pipe.make_rotation()
    if fe is None:
        return [None] * len(frames), {"front_end": "none"}
    lock = tuple(pipe.config["rotation"]["lock"])
    with pair_threads(workers) as pool:
        t0 = time.perf_counter()
        pairs = pipe.rotation_pairs([f[0] for f in frames])[0][1:]  # as the pipeline pairs them
        ests = fe.estimate_pairs(pairs, pool)  # as the pipeline runs it: gated by rotation.max_sigma_deg
        wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    for ab in pairs[: min(20, len(pairs))]:
        fe.estimate(*ab)
    one = (time.perf_counter() - t0) / min(20, len(pairs))
    priors = [None] + [e.as_prior(lock) if e is not None else None for e in ests]
    return priors, {"front_end": "image", "workers": workers, "front_end_pairs_per_s": len(pairs) / wall,
                    "front_end_ms_per_pair_one_thread": one * 1e3,
                    "pairs_with_rotation": sum(p is not None for p in priors)}


def bench_device(pipe: OdometryPipeline, frames: list, device: str, passes: int, warmup_s: float,
                 priors: list) -> dict:
    pipe.config = config_mod.merge(pipe.config, {"device": device})
    odo = pipe.make_odometry()
    # Warm-up: allocations, module load, and at least `warmup_s` of work so that the clocks have
    # ramped up (a GPU idle during the CPU run starts at its idle clock).
    t_end = time.perf_counter() + warmup_s
    while time.perf_counter() < t_end:
        odo.reset()
        for (img, t), rot in zip(frames[: min(40, len(frames))], priors):
            odo.register_frame(img, t, rot)
    images = [img for img, _ in frames]
    stamps = [t for _, t in frames]
    # Throughput: whole passes through register_frames (the backend overlaps frame k+1's upload
    # and BEV with the search of pair k).
    evals, gens = 0, []
    t_total = 0.0
    for _ in range(passes):
        odo.reset()
        t0 = time.perf_counter()
        results = odo.register_frames(images, stamps, priors)
        t_total += time.perf_counter() - t0
        evals += sum(r.evaluations for r in results[1:])
        gens += [r.generations for r in results[1:]]
    # Latency: one register_frame call per frame (frame in host memory -> pose).
    lat = []
    for _ in range(max(1, passes // 2)):
        odo.reset()
        for k, ((img, t), rot) in enumerate(zip(frames, priors)):
            a = time.perf_counter()
            odo.register_frame(img, t, rot)
            if k > 0:
                lat.append(time.perf_counter() - a)
    pairs = passes * (len(frames) - 1)
    n_cells = odo.n_cells
    # Breakdown: the frame upload + BEV alone, and the search alone (diagnostic entry points, which take
    # an estimator with no stream: load_frame would overwrite its slots).
    odo.reset()
    t_load, t_search = [], []
    for k in range(1, min(len(frames), 60)):
        a = time.perf_counter()
        odo.load_frame(frames[k - 1][0], 0)
        b = time.perf_counter()
        odo.load_frame(frames[k][0], 1)
        c = time.perf_counter()
        odo.search(0, 1, (0.8, 0.0, 0.0), k)
        d = time.perf_counter()
        t_load += [b - a, c - b]
        t_search.append(d - c)
    lat_ms = np.array(lat) * 1e3
    single_pairs_per_s = len(lat) / float(np.sum(lat))
    return {
        "single_frame_pairs_per_s": single_pairs_per_s,
        "device": odo.device,
        "pairs": pairs,
        "seconds": t_total,
        "pairs_per_s": pairs / t_total,
        "latency_ms_median": float(np.median(lat_ms)),
        "latency_ms_p99": float(np.percentile(lat_ms, 99)),
        "latency_ms_min": float(lat_ms.min()),
        "evaluations_per_pair": evals / pairs,
        "generations_per_pair": float(statistics.mean(gens)),
        "candidate_evaluations_per_s": evals / t_total,
        "cell_samples_per_s": evals * n_cells / t_total,
        "reference_cells": n_cells,
        "load_frame_ms_median": float(np.median(t_load) * 1e3),
        "search_ms_median": float(np.median(t_search) * 1e3),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="kitti")
    ap.add_argument("--root", default=None)
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--devices", default="cpu,cuda")
    ap.add_argument("--passes", type=int, default=10, help="passes over the sequence per device")
    ap.add_argument("--cpu-passes", type=int, default=1)
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds of untimed work per device first")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--rotation", default=None, choices=["image", "none"],
                    help="rotation.source (default: the config's, image on KITTI)")
    ap.add_argument("--workers", type=int, default=0, help="front-end threads (0: one per core)")
    args = ap.parse_args(argv)

    ds = open_dataset(args.dataset, root=args.root, sequence=args.sequence, max_frames=args.max_frames)
    cfg = config_mod.load_config(args.config, {"rotation": {"source": args.rotation}} if args.rotation else None)
    pipe = OdometryPipeline(ds, cfg)
    frames = [(ds[i].image, ds[i].timestamp) for i in range(len(ds))]
    results = {"sequence": ds.sequence, "frames": len(frames), "image": [ds.camera.width, ds.camera.height_px],
               "config": cfg, "host": platform.node(), "python": sys.version.split()[0],
               "egoga": egoga.__version__, "date": time.strftime("%Y-%m-%d"), "runs": []}
    import os

    priors, fe = rotation_priors(pipe, frames, args.workers or (os.cpu_count() or 1))
    results["rotation_front_end"] = fe
    if fe["front_end"] == "image":
        print(f"rotation front end: {fe['front_end_pairs_per_s']:.1f} pairs/s with {fe['workers']} threads, "
              f"{fe['front_end_ms_per_pair_one_thread']:.1f} ms per pair on one; {fe['pairs_with_rotation']} of "
              f"{len(frames) - 1} pairs kept its rotation")
    for dev in [d.strip() for d in args.devices.split(",") if d.strip()]:
        if dev.startswith("cuda") and not egoga.has_cuda():
            print(f"skip {dev}: no usable CUDA device", file=sys.stderr)
            continue
        passes = args.cpu_passes if dev == "cpu" else args.passes
        r = bench_device(pipe, frames, dev, passes, args.warmup, priors)
        results["runs"].append(r)
        print(f"{r['device']:>32s}  {r['pairs_per_s']:9.1f} pairs/s (batched; {r['single_frame_pairs_per_s']:.1f}"
              f" one call per frame)  latency median {r['latency_ms_median']:.3f} ms"
              f"  p99 {r['latency_ms_p99']:.3f} ms  {r['candidate_evaluations_per_s']:.3e} cand/s"
              f"  {r['cell_samples_per_s']:.3e} samples/s  ({r['evaluations_per_pair']:.0f} cand/pair,"
              f" {r['generations_per_pair']:.1f} gen/pair, {r['reference_cells']} cells; load_frame"
              f" {r['load_frame_ms_median']:.3f} ms, search {r['search_ms_median']:.3f} ms)")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
