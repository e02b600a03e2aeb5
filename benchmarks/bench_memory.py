"""Long-run memory: 10 000 synthetic frames through OdometryPipeline, resident memory sampled as it goes.

Frames are rendered as the pipeline asks for them (the pipeline decodes at most two chunks ahead), so
nothing holds the sequence. The resident set size (VmRSS of /proc/self/status, else the peak from
getrusage) is sampled every ``--sample-every`` frames from inside the dataset's ``__getitem__``.

The pipeline keeps one record per frame by design (motion, pose, cost, flags: a dict of ~15 values),
so memory grows linearly with the frame count; the benchmark measures that record's size and
reports the growth after warm-up beside it: measured slope minus the records' slope is what a leak
would add. The record is measured after the run, with the three ground-truth fields the evaluation
adds (72 bytes more than during the loop).

    python benchmarks/bench_memory.py --frames 10000 --out memory.json

Defaults: a 160x48 camera (the synthetic camera scaled by 0.258), a reduced BEV (0.25 m cells,
80 x 32 = 2560 cells) and search (population 32, max_iter 20), CPU, so that 10 000 frames take
minutes on a 2-core machine; ``--bev-res 0.1 --population 64 --max-iter 40`` gives the defaults.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import egoga
from egoga import config as config_mod
from egoga.datasets import SyntheticDataset
from egoga.datasets.base import Dataset
from egoga.datasets.synthetic import DEFAULT_CAMERA
from egoga.pipeline import OdometryPipeline


def rss_bytes() -> int:
    """Current resident set size [bytes] (Linux /proc), else the peak so far (getrusage)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) * (1 if sys.platform == "darwin" else 1024)


class MemoryProbe(Dataset):
    """``base`` unchanged, plus an RSS sample (frame index, bytes, seconds) every ``every`` frames."""

    def __init__(self, base: Dataset, every: int):
        self.base, self.every = base, int(every)
        self.name, self.sequence, self.camera = base.name, base.sequence, base.camera
        self.timestamps, self.gt_vehicle_poses = base.timestamps, base.gt_vehicle_poses
        self.gt_T_world_cam = base.gt_T_world_cam
        self.samples: list[tuple[int, int, float]] = []
        self._t0 = time.perf_counter()

    def __getitem__(self, index: int):
        if index % self.every == 0 or index == len(self) - 1:
            self.samples.append((index, rss_bytes(), time.perf_counter() - self._t0))
        return self.base[index]

    def lut_source(self, T_vehicle_camera):
        return self.base.lut_source(T_vehicle_camera)


def small_camera(width: int):
    """The synthetic camera scaled to ``width`` pixels (intrinsics scaled alike)."""
    s = width / DEFAULT_CAMERA.width
    d = DEFAULT_CAMERA
    return replace(d, width=int(width), height_px=int(round(d.height_px * s)), fx=d.fx * s, fy=d.fy * s,
                   cx=d.cx * s, cy=d.cy * s)


def deep_size(obj: dict) -> int:
    """Bytes a frame record holds: the dict and each value (keys and flag names are shared strings)."""
    return sys.getsizeof(obj) + sum(sys.getsizeof(v) for v in obj.values())


def long_run(frames: int, width: int, config: dict, sample_every: int, warmup: int, out_dir=None,
             supersample: int = 1) -> dict:
    """Run ``frames`` synthetic frames and return the RSS samples and their analysis."""
    ds = SyntheticDataset(frames=frames, camera=small_camera(width), supersample=supersample)
    probe = MemoryProbe(ds, sample_every)
    pipe = OdometryPipeline(probe, config, out_dir=out_dir)
    pipe.lut = pipe.build_lut()  # before the first sample: its k-means temporaries are not the run's
    rss_start = rss_bytes()
    t0 = time.perf_counter()
    r = pipe.run()
    seconds = time.perf_counter() - t0
    rss_after = rss_bytes()
    idx = np.array([s[0] for s in probe.samples], float)
    rss = np.array([s[1] for s in probe.samples], float)
    after = idx >= warmup
    slope = float(np.polyfit(idx[after], rss[after], 1)[0]) if after.sum() >= 2 else float("nan")  # B/frame
    record = float(np.mean([deep_size(f) for f in r.per_frame[1:1001]]))
    warm = rss[after][0] if after.any() else float("nan")
    return {
        "frames": frames, "width": ds.camera.width, "height": ds.camera.height_px, "seconds": seconds,
        "frames_per_s": frames / seconds, "device": r.device, "out_dir": str(out_dir) if out_dir else None,
        "rss_start_mb": rss_start / 1e6, "rss_after_warmup_mb": warm / 1e6, "rss_loop_end_mb": rss[-1] / 1e6,
        "rss_after_run_mb": rss_after / 1e6, "rss_max_mb": rss.max() / 1e6, "warmup_frames": warmup,
        "growth_after_warmup_mb": (rss[-1] - warm) / 1e6,
        "slope_mb_per_1000_frames": slope * 1000 / 1e6,
        "record_bytes": record, "records_slope_mb_per_1000_frames": record * 1000 / 1e6,
        "excess_slope_mb_per_1000_frames": (slope - record) * 1000 / 1e6,
        "flagged_pairs": r.summary["flagged_pairs"],
        "samples": [{"frame": int(i), "rss_mb": b / 1e6, "s": t} for i, b, t in probe.samples],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--width", type=int, default=160, help="camera width [px] (height scaled alike)")
    ap.add_argument("--bev-res", type=float, default=0.25)
    ap.add_argument("--population", type=int, default=32)
    ap.add_argument("--max-iter", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--sample-every", type=int, default=250)
    ap.add_argument("--warmup", type=int, default=1000, help="frames before the growth is measured")
    ap.add_argument("--out-dir", type=Path, default=None, help="also write the run's results there")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    a = ap.parse_args(argv)
    cfg = config_mod.load_config(None, {"device": a.device, "bev": {"res": a.bev_res, "supersample": 2},
                                        "ga": {"population": a.population, "max_iter": a.max_iter}})
    res = long_run(a.frames, a.width, cfg, a.sample_every, a.warmup, a.out_dir)
    res.update({"egoga_version": egoga.__version__, "machine": platform.processor() or platform.machine(),
                "date": time.strftime("%Y-%m-%d"),
                "config": {"bev_res": a.bev_res, "population": a.population, "max_iter": a.max_iter}})
    keys = ("frames", "width", "height", "seconds", "frames_per_s", "rss_start_mb", "rss_after_warmup_mb",
            "rss_loop_end_mb", "rss_after_run_mb", "growth_after_warmup_mb", "slope_mb_per_1000_frames",
            "record_bytes", "records_slope_mb_per_1000_frames", "excess_slope_mb_per_1000_frames", "flagged_pairs")
    for k in keys:
        v = res[k]
        print(f"{k:36s} {v:.3f}" if isinstance(v, float) else f"{k:36s} {v}")
    if a.out:
        a.out.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
