"""The indoor experiment: the paper's indoor suite and its loop (Fig. 5), on rendered sequences.

:func:`run_indoor_experiment` runs egoga (:class:`egoga.pipeline.OdometryPipeline`, the indoor search
settings :data:`egoga.datasets.indoor.INDOOR_CONFIG`) on a suite of
:class:`egoga.datasets.indoor.IndoorDataset` sequences (a downward camera over a textured floor moving
in x, y and yaw) and scores each against its exact ground truth.

Per sequence: motion type, texture, frames, ground-truth path length, the per-frame errors of dx, dy
(mm) and yaw (deg), the SE(2)-aligned ATE, and the final drift: the distance between the estimated and
the true last position, as a % of the path length. For a closed loop the true last position is the
start, so the final drift is the loop-closure gap (the paper's Fig. 5 measure).

The results folder (written whole or not at all):

=======================  =========================================================================
``indoor.md`` / ``.csv`` one row per sequence, then one per motion type (means; drift: median)
``loops.png``            the closed loops, estimate against ground truth, metres, equal aspect
``runs/<sequence>/``     each run's outputs as ``egoga run`` writes them (poses, frames, summary)
``config.json``          the resolved configuration
``summary.json``         everything above as numbers, the suite, the machine and the date
=======================  =========================================================================
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egoga.errors import ConfigError

__all__ = ["COLUMNS", "IndoorExperimentResult", "resolve_suite", "run_indoor_experiment"]

#: Columns of ``indoor.csv`` (units in the names).
COLUMNS = ("sequence", "motion", "texture", "seed", "frames", "closed", "path_m",
           "dx_mean_abs_mm", "dy_mean_abs_mm", "yaw_mean_abs_deg", "dx_rmse_mm", "dy_rmse_mm", "yaw_rmse_deg",
           "dx_max_abs_mm", "dy_max_abs_mm", "yaw_max_abs_deg", "ate_rmse_mm", "end_error_mm", "end_yaw_error_deg",
           "drift_pct", "flagged_pairs", "pairs_per_s")


@dataclass
class IndoorExperimentResult:
    """What :func:`run_indoor_experiment` measured (and wrote, when given a folder)."""

    rows: list[dict[str, Any]]
    by_motion: list[dict[str, Any]]
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # sequence -> (estimate, ground truth), (N, 3)
    summary: dict[str, Any]
    config: dict[str, Any]
    out: Path | None = None
    files: list[str] = field(default_factory=list)


def resolve_suite(sequences: Sequence | None = None, n_sequences: int | None = None, frames: int | None = None,
                  quick: bool = False) -> list:
    """The suite to run: ``sequences`` (names ``<motion>[-<texture>][-<seed>]`` or
    :class:`~egoga.datasets.indoor.SequenceSpec`), else the quick suite, else the first
    ``n_sequences`` of the default suite. ``frames`` overrides every sequence's length."""
    from dataclasses import replace

    from egoga.datasets import indoor

    if sequences:
        specs = []
        for s in sequences:
            if isinstance(s, indoor.SequenceSpec):
                specs.append(s)
                continue
            motion, texture, seed = indoor.parse_sequence(s)
            seed = 0 if seed is None else seed
            specs.append(indoor.SequenceSpec(motion, texture or indoor.default_texture(seed), seed))
    elif quick:
        specs = list(indoor.QUICK_SUITE)
    else:
        specs = indoor.default_suite(n_sequences)
    if n_sequences is not None and (sequences or quick):
        specs = specs[: int(n_sequences)]
    if frames is not None:
        specs = [replace(s, frames=int(frames)) for s in specs]
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ConfigError("the indoor suite lists a sequence twice: " + ", ".join(sorted(
            {n for n in names if names.count(n) > 1})))
    return specs


def run_indoor_experiment(out: str | Path | None, sequences: Sequence | None = None, n_sequences: int | None = None,
                          frames: int | None = None, quick: bool = False, device: str = "cpu",
                          config: str | Path | None = None, progress: bool = False,
                          noise: float = 1.0) -> IndoorExperimentResult:
    """Run egoga on an indoor suite, score it and write the tables and the loop plot into ``out``.

    Args:
        out: results folder (None: write nothing).
        sequences, n_sequences, frames, quick: the suite (see :func:`resolve_suite`); by default the
            24 sequences of :func:`egoga.datasets.indoor.default_suite`.
        device: "cpu", "cuda", "cuda:N" or "auto".
        config: a config file merged over the indoor settings.
        progress: show a progress bar per sequence.
        noise: sensor noise of the rendered frames [grey levels].
    """
    from egoga import formats
    from egoga.datasets import indoor
    from egoga.pipeline import OdometryPipeline

    specs = resolve_suite(sequences, n_sequences, frames, quick)
    cfg = indoor.indoor_config(config, {"device": device})
    datasets = [s.dataset(noise=noise) for s in specs]  # bad specs fail before any run
    out = Path(out) if out is not None else None
    with formats.staged_folder(out) if out is not None else contextlib.nullcontext(None) as tmp:
        rows, poses, summaries = [], {}, {}
        t0 = time.perf_counter()
        for ds in datasets:
            run_dir = tmp / "runs" / ds.sequence if tmp is not None else None
            r = OdometryPipeline(ds, cfg, out_dir=run_dir, progress=progress).run()
            rows.append(_row(ds, r))
            poses[ds.sequence] = (r.poses, r.gt_poses)
            summaries[ds.sequence] = r.summary
        seconds = time.perf_counter() - t0
        by_motion = _by_motion(rows)
        resolved = json.loads(json.dumps(cfg))
        summary = _summary(rows, by_motion, specs, datasets, resolved, seconds, noise)
        res = IndoorExperimentResult(rows=rows, by_motion=by_motion, poses=poses, summary=summary, config=resolved)
        if tmp is not None:
            res.files = _write(tmp, res)
            res.out = out
    return res


# -- scoring --------------------------------------------------------------------------------------


def _row(ds, r) -> dict[str, Any]:
    s = r.summary
    e = s["per_frame_error"]
    gt, est = r.gt_poses, r.poses
    path = float(s["path_length_m"])
    end = float(np.hypot(*(est[-1, :2] - gt[-1, :2])))
    dyaw = math.degrees(math.atan2(math.sin(est[-1, 2] - gt[-1, 2]), math.cos(est[-1, 2] - gt[-1, 2])))
    return {
        "sequence": ds.sequence, "motion": ds.motion, "texture": ds.texture_name, "seed": ds.seed,
        "frames": len(ds), "closed": ds.closed, "path_m": path,
        "dx_mean_abs_mm": 1e3 * e["dx_mean_abs_m"], "dy_mean_abs_mm": 1e3 * e["dy_mean_abs_m"],
        "yaw_mean_abs_deg": e["dtheta_mean_abs_deg"],
        "dx_rmse_mm": 1e3 * e["dx_rmse_m"], "dy_rmse_mm": 1e3 * e["dy_rmse_m"], "yaw_rmse_deg": e["dtheta_rmse_deg"],
        "dx_max_abs_mm": 1e3 * e["dx_max_abs_m"], "dy_max_abs_mm": 1e3 * e["dy_max_abs_m"],
        "yaw_max_abs_deg": e["dtheta_max_abs_deg"],
        "ate_rmse_mm": 1e3 * s["ate"]["rmse_m"], "end_error_mm": 1e3 * end, "end_yaw_error_deg": dyaw,
        # a turn on the spot has no path to relate the drift to
        "drift_pct": 100.0 * end / path if path > 0.05 else None,
        "flagged_pairs": int(sum(s["flagged_pairs"].values())), "pairs_per_s": s["pairs_per_s"],
    }


def _by_motion(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from egoga.datasets.indoor import MOTIONS

    out = []
    for m in MOTIONS:
        rs = [r for r in rows if r["motion"] == m]
        if not rs:
            continue
        drift = [r["drift_pct"] for r in rs if r["drift_pct"] is not None]
        agg = {"motion": m, "sequences": len(rs), "frames": int(sum(r["frames"] for r in rs)),
               "path_m": float(sum(r["path_m"] for r in rs))}
        for k in ("dx_mean_abs_mm", "dy_mean_abs_mm", "yaw_mean_abs_deg", "ate_rmse_mm", "end_yaw_error_deg"):
            vals = [abs(r[k]) for r in rs]
            agg[k] = float(np.mean(vals))
        agg["drift_pct_median"] = float(np.median(drift)) if drift else None
        agg["drift_pct_max"] = float(np.max(drift)) if drift else None
        out.append(agg)
    return out


def _summary(rows, by_motion, specs, datasets, cfg, seconds: float, noise: float) -> dict[str, Any]:
    from egoga import __version__
    from egoga.datasets import indoor

    cam = datasets[0].camera
    pairs = sum(r["frames"] - 1 for r in rows)
    closed = [r for r in rows if r["closed"]]
    return {
        "egoga_version": __version__,
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpu_count": os.cpu_count(), "python": platform.python_version()},
        "device": cfg["device"],
        "camera": {k: getattr(cam, k) for k in cam.__dataclass_fields__},
        "frame_interval_s": indoor.DT,
        "noise_grey_levels": noise,
        "suite": [{"sequence": s.name, "motion": s.motion, "texture": s.texture, "seed": s.seed,
                   "frames": len(d)} for s, d in zip(specs, datasets)],
        "sequences": rows,
        "by_motion": by_motion,
        "loops": {"sequences": len(closed),
                  "gap_pct_median": float(np.median([r["drift_pct"] for r in closed])) if closed else None,
                  "gap_pct_max": float(np.max([r["drift_pct"] for r in closed])) if closed else None},
        "pairs": pairs,
        "seconds": seconds,
    }


# -- output ---------------------------------------------------------------------------------------


def _fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _csv_value(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def tables(res: IndoorExperimentResult) -> tuple[str, str]:
    """``indoor.md`` and ``indoor.csv`` of a result."""
    s = res.summary
    cam = s["camera"]
    md = [f"# Indoor suite: {len(res.rows)} sequences, {s['pairs']} frame pairs", "",
          f"Downward camera {cam['width']}x{cam['height_px']} px, {cam['height']} m above the floor, "
          f"{1e3 * cam['floor_res']:.1f} mm per pixel; {1 / s['frame_interval_s']:.0f} Hz; sensor noise "
          f"{s['noise_grey_levels']:g} grey levels; device {s['device']}. Errors per frame pair (mean |.|); "
          "drift: distance between the estimated and the true last position, % of the path "
          "(for a closed loop: the loop-closure gap).", "",
          "| sequence | motion | texture | frames | path [m] | dx [mm] | dy [mm] | yaw [deg] | ATE [mm] "
          "| end [mm] | end yaw [deg] | drift [%] | pairs/s |",
          "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for r in res.rows:
        md.append(f"| {r['sequence']} | {r['motion']}{' (closed)' if r['closed'] else ''} | {r['texture']} "
                  f"| {r['frames']} | {_fmt(r['path_m'])} | {_fmt(r['dx_mean_abs_mm'], 3)} "
                  f"| {_fmt(r['dy_mean_abs_mm'], 3)} | {_fmt(r['yaw_mean_abs_deg'], 3)} | {_fmt(r['ate_rmse_mm'], 1)} "
                  f"| {_fmt(r['end_error_mm'], 1)} | {_fmt(r['end_yaw_error_deg'], 2)} | {_fmt(r['drift_pct'])} "
                  f"| {_fmt(r['pairs_per_s'], 1)} |")
    md += ["", "| motion | sequences | frames | path [m] | dx [mm] | dy [mm] | yaw [deg] | ATE [mm] "
           "| drift median / max [%] |", "|---|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for a in res.by_motion:
        md.append(f"| {a['motion']} | {a['sequences']} | {a['frames']} | {_fmt(a['path_m'])} "
                  f"| {_fmt(a['dx_mean_abs_mm'], 3)} | {_fmt(a['dy_mean_abs_mm'], 3)} "
                  f"| {_fmt(a['yaw_mean_abs_deg'], 3)} | {_fmt(a['ate_rmse_mm'], 1)} "
                  f"| {_fmt(a['drift_pct_median'])} / {_fmt(a['drift_pct_max'])} |")
    loops = s["loops"]
    if loops["sequences"]:
        md += ["", f"Loop-closure gap over {loops['sequences']} closed loops: median "
               f"{_fmt(loops['gap_pct_median'])} %, max {_fmt(loops['gap_pct_max'])} % of the path length."]
    csv = [",".join(COLUMNS)] + [",".join(_csv_value(r[c]) for c in COLUMNS) for r in res.rows]
    return "\n".join(md) + "\n", "\n".join(csv) + "\n"


def plot_loops(path: str | Path, res: IndoorExperimentResult) -> list[str]:
    """Top views of the closed loops (else of every sequence that moves), estimate against ground
    truth, metres, equal aspect; returns the sequences drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["sequence"] for r in res.rows if r["closed"]]
    what = "closed loops"
    if not names:
        names = [r["sequence"] for r in res.rows if r["path_m"] > 0.05] or [r["sequence"] for r in res.rows]
        what = "trajectories (no closed loop in this suite)"
    by_name = {r["sequence"]: r for r in res.rows}
    cols = min(len(names), 3)
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), dpi=110, squeeze=False)
    for ax, name in zip(axes.flat, names):
        est, gt = res.poses[name]
        r = by_name[name]
        # x forward is drawn up and y left is drawn left, as seen from above
        ax.plot(-gt[:, 1], gt[:, 0], "-", color="black", lw=2.0, label="ground truth")
        ax.plot(-est[:, 1], est[:, 0], "-", color="tab:green", lw=1.3, label="egoga")
        ax.plot([0.0], [0.0], "ko", ms=4, label="start")
        ax.plot([-est[-1, 1]], [est[-1, 0]], "x", color="tab:green", ms=7, mew=2, label="egoga end")
        drift = f"{r['drift_pct']:.2f} % of {r['path_m']:.2f} m" if r["drift_pct"] is not None else "-"
        gap = "gap" if r["closed"] else "end error"
        ax.set_title(f"{name}\n{gap} {r['end_error_mm']:.1f} mm ({drift})", fontsize=9)
        ax.set_xlabel("right [m]")
        ax.set_ylabel("forward [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f"egoga indoor suite: {what}", fontsize=11)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
    plt.close(fig)
    return names


def _write(tmp: Path, res: IndoorExperimentResult) -> list[str]:
    """Write the experiment's own files into the staging folder ``tmp``; returns every name it holds."""
    from egoga import formats

    md, csv = tables(res)
    formats.atomic_write_text(tmp / "indoor.md", md)
    formats.atomic_write_text(tmp / "indoor.csv", csv)
    res.summary["plotted"] = plot_loops(tmp / "loops.png", res)
    formats.atomic_write_text(tmp / "config.json", json.dumps(res.config, indent=2) + "\n")
    return formats.write_summary(tmp, res.summary, jsonable=True)
