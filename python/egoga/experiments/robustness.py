"""Robustness experiment: the error of every disturbance of :mod:`egoga.disturb`, relative to the clean run.

One clean run, then one run per disturbance and level (the config's ``disturb`` section set to that
one disturbance), all on the same dataset, LUT, device and KITTI segment lengths (those the clean run
picks). The result is one table, written as ``robustness.md`` (markdown), ``robustness.csv`` and
``summary.json`` (every run's summary and disturbance), all of them or none.

Per-frame errors compare each estimated pair with the ground truth of the same pair; with dropped
frames a pair spans the gap (twice the motion), so its per-frame errors are of longer motions and the
trajectory errors (t_err, r_err, ATE) are the comparable figures.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from egoga import __version__, formats
from egoga.errors import ConfigError
from egoga.progress import ProgressBar

#: The washout's period [source frames]: 2 s at 10 Hz.
WASHOUT_EVERY = 20
#: name -> (config key of the ``disturb`` section, unit, default levels)
DISTURBANCES: dict[str, tuple[str, str, tuple[float, ...]]] = {
    "noise": ("noise_sigma", "sigma [grey levels]", (5.0, 10.0, 20.0)),
    "blur": ("blur_px", "length [px]", (4.0, 8.0, 16.0)),
    "occluders": ("occluder_fraction", "fraction of the frame", (0.1, 0.2, 0.3)),
    "gain": ("gain_jitter", "+- relative gain", (0.05, 0.1, 0.2)),
    "offset": ("offset_jitter", "+- grey levels", (5.0, 10.0, 20.0)),
    "drop": ("drop_every", "every n-th frame dropped", (4, 3, 2)),
    "speedup": ("speedup", "times the speed (every n-th frame, retimed)", (2, 3)),
    "washout": ("washout_frames", f"frames washed out (white) of every {WASHOUT_EVERY}", (2, 4, 8)),
}
#: name -> the other keys of the ``disturb`` section that its runs set (the level sets the first).
FIXED: dict[str, dict[str, Any]] = {"washout": {"washout_every": WASHOUT_EVERY}}

#: Columns of robustness.csv, in order.
COLUMNS = ("disturbance", "level", "frames", "pairs", "dx_mean_abs_m", "dy_mean_abs_m", "dtheta_mean_abs_deg",
           "t_err_pct", "r_err_deg_per_100m", "ate_rmse_m", "flagged_pairs", "textureless", "no_overlap",
           "ratio_dx", "ratio_dy", "ratio_dtheta", "ratio_t_err", "ratio_ate")
_RATIOS = {"ratio_dx": "dx_mean_abs_m", "ratio_dy": "dy_mean_abs_m", "ratio_dtheta": "dtheta_mean_abs_deg",
           "ratio_t_err": "t_err_pct", "ratio_ate": "ate_rmse_m"}


@dataclass
class RobustnessResult:
    """The table (one dict per run, the clean run first), the whole summary and the files written."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    markdown: str
    out_dir: Path | None = None
    files: list[str] = field(default_factory=list)


def parse_levels(text: str) -> dict[str, tuple[float, ...]]:
    """``"noise=5,10;blur=4"`` -> ``{"noise": (5.0, 10.0), "blur": (4.0,)}`` (names of :data:`DISTURBANCES`)."""
    out: dict[str, tuple[float, ...]] = {}
    for part in text.split(";"):
        if not part.strip():
            continue
        name, eq, values = part.partition("=")
        name = name.strip()
        if not eq or name not in DISTURBANCES:
            raise ConfigError(f"levels: expected NAME=v1,v2 with NAME one of {', '.join(DISTURBANCES)}, "
                              f"got {part.strip()!r}")
        try:
            vals = tuple(float(v) for v in values.split(",") if v.strip())
        except ValueError:
            raise ConfigError(f"levels: {name} takes comma-separated numbers, got {values.strip()!r}") from None
        if not vals:
            raise ConfigError(f"levels: {name} has no value")
        if name in out:  # the second would replace the first's levels
            raise ConfigError(f"levels: {name} is given twice; list its levels once, {name}=v1,v2")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"levels: {name} lists a level twice, got {values.strip()!r}")
        out[name] = vals
    if not out:
        raise ConfigError("levels: no disturbance given")
    return out


def _level_value(name: str, level: float):
    if not math.isfinite(float(level)):  # before int(): nan and inf raise a ValueError or OverflowError of their own
        raise ConfigError(f"levels: {name} takes finite numbers ({DISTURBANCES[name][1]}), got {level!r}")
    if DISTURBANCES[name][0] in ("drop_every", "speedup", "washout_frames"):
        if float(level) != int(level):
            raise ConfigError(f"levels: {name} takes integers ({DISTURBANCES[name][1]}), got {level!r}")
        return int(level)
    return float(level)


def run_robustness_experiment(dataset: str = "synthetic", root=None, sequence: str | None = None,
                              out: str | Path | None = None,
                              levels: Mapping[str, Sequence[float]] | None = None, device: str | None = None,
                              max_frames: int | None = None, progress: bool = False,
                              config: dict[str, Any] | None = None, seed: int = 0,
                              segment_lengths: Sequence[float] | None = None) -> RobustnessResult:
    """Run the clean sequence and each disturbance at each level; write the table to ``out``.

    Args:
        dataset, root, sequence, max_frames: the dataset, as for ``egoga run`` (default: synthetic).
        out: result folder (None: write nothing).
        levels: disturbance name -> levels (default :data:`DISTURBANCES`'s); e.g. ``{"noise": (5, 10)}``.
        device: "auto" | "cpu" | "cuda" | "cuda:N" (overrides ``config``'s).
        progress: show a progress bar over the runs.
        config: a resolved base configuration (default: the defaults); its ``disturb`` section is
            replaced by each run's.
        seed: the disturbances' seed.
        segment_lengths: KITTI segment lengths [m] (default: as the clean run picks them).
    """
    from egoga import config as config_mod
    from egoga import disturb
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    base = copy.deepcopy(config) if config is not None else config_mod.default_config()
    if device is not None:
        base["device"] = device
    base["disturb"] = dict(disturb.DEFAULTS, seed=int(seed))
    config_mod.validate(base)
    plan: list[tuple[str, Any]] = [("clean", None)]
    for name, lv in (levels if levels is not None else {k: v[2] for k, v in DISTURBANCES.items()}).items():
        if name not in DISTURBANCES:
            raise ConfigError(f"levels: unknown disturbance {name!r} (known: {', '.join(DISTURBANCES)})")
        plan += [(name, _level_value(name, v)) for v in lv]
    cfgs = []
    for name, level in plan:  # every config checked before the first run
        cfg = copy.deepcopy(base)
        if name != "clean":
            cfg["disturb"].update(FIXED.get(name, {}))
            cfg["disturb"][DISTURBANCES[name][0]] = level
        config_mod.validate(cfg)
        cfgs.append(cfg)

    if out is not None:  # a results folder the table cannot land in, or one in the data, fails now
        formats.check_out_path(out, roots=[root])
        formats.check_results_folder(out)
    ds = open_dataset(dataset, root=root, sequence=sequence, max_frames=max_frames)
    if ds.gt_vehicle_poses is None and ds.gt_T_world_cam is None:
        raise ConfigError(f"the robustness experiment needs ground truth; {ds.name} {ds.sequence} has none")
    for (name, level), cfg in zip(plan, cfgs):  # every run needs a pair to score, known before the first
        n = len(disturb.source_indices(len(ds), cfg["disturb"]))
        if n < 2:
            what = "the clean run" if name == "clean" else f"{name}={level:g}"
            raise ConfigError(f"levels: {what} leaves {n} of the {len(ds)} frames, a run needs at least 2 "
                              "(more frames, --max-frames, or a lower level)")
    t0 = time.perf_counter()
    rows, runs, lut, lengths = [], [], None, tuple(segment_lengths) if segment_lengths else None
    with ProgressBar(progress, len(plan), f"robustness {ds.sequence}", elapsed=True) as bar:
        for (name, level), cfg in zip(plan, cfgs):
            pipe = OdometryPipeline(ds, cfg, segment_lengths=lengths)
            pipe.lut = lut  # one LUT for every run (built by the clean run)
            r = pipe.run()
            if name == "clean":
                lut = pipe.lut
                lengths = tuple(r.summary["kitti"]["lengths"])
                # 'auto' resolved once: one fallback warning, the same device for all (r.device names the
                # card, "cuda:<name>", which is no device setting)
                base_device = config_mod.resolved_device(base["device"], r.device)
                for c in cfgs:
                    c["device"] = base_device
            rows.append(_row(name, level, r.summary))
            runs.append({"disturbance": name, "level": level, "disturb": r.config["disturb"], "summary": r.summary})
            bar.update(advance=1, note=f"{name} {level if level is not None else ''}".strip())
    clean = rows[0]
    for row in rows:
        for k, src in _RATIOS.items():
            row[k] = _ratio(row[src], clean[src])
    md = markdown_table(rows)
    summary = formats.to_jsonable({
        "egoga_version": __version__, "experiment": "robustness", "dataset": ds.name, "sequence": ds.sequence,
        "frames": len(ds), "device": runs[0]["summary"]["device"], "segment_lengths_m": list(lengths),
        "seed": int(seed), "seconds": time.perf_counter() - t0, "config": cfgs[0],
        "units": {name: unit for name, (_, unit, _) in DISTURBANCES.items()},
        "table": rows, "runs": runs,
    })
    result = RobustnessResult(rows=rows, summary=summary, markdown=md)
    if out is not None:
        with formats.staged_folder(Path(out)) as tmp:  # all of them, or none on failure
            formats.atomic_write_text(tmp / "robustness.md", md)
            formats.atomic_write_text(tmp / "robustness.csv", csv_table(rows))
            result.files = formats.write_summary(tmp, summary)
        result.out_dir = Path(out)
    return result


def _row(name: str, level, s: dict[str, Any]) -> dict[str, Any]:
    e, k, a, f = s["per_frame_error"], s["kitti"], s["ate"], s["flagged_pairs"]
    return {"disturbance": name, "level": level, "frames": s["frames"], "pairs": s["pairs"],
            "dx_mean_abs_m": e["dx_mean_abs_m"], "dy_mean_abs_m": e["dy_mean_abs_m"],
            "dtheta_mean_abs_deg": e["dtheta_mean_abs_deg"], "t_err_pct": k["t_err_pct"],
            "r_err_deg_per_100m": k["r_err_deg_per_100m"], "ate_rmse_m": a["rmse_m"],
            "flagged_pairs": f["fallback"], "textureless": f["textureless"], "no_overlap": f["no_overlap"]}


def _ratio(v, ref):
    if v is None or ref is None or not math.isfinite(v) or not math.isfinite(ref) or ref == 0:
        return math.nan
    return v / ref


def _fmt(v, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The table as markdown: errors, flags, and each error's ratio to the clean run's (x)."""
    head = ("| disturbance | level | pairs | dx [m] | dy [m] | yaw [deg] | t_err [%] | r_err [deg/100 m] | "
            "planar ATE [m] | flagged | x dx | x dy | x yaw | x t_err | x ATE |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        level = "-" if r["level"] is None else f"{r['level']:g}"
        lines.append("| " + " | ".join([
            r["disturbance"], level, str(r["pairs"]), _fmt(r["dx_mean_abs_m"], 4), _fmt(r["dy_mean_abs_m"], 4),
            _fmt(r["dtheta_mean_abs_deg"], 4), _fmt(r["t_err_pct"], 2), _fmt(r["r_err_deg_per_100m"], 2),
            _fmt(r["ate_rmse_m"], 3), str(r["flagged_pairs"]), _fmt(r["ratio_dx"], 2), _fmt(r["ratio_dy"], 2),
            _fmt(r["ratio_dtheta"], 2), _fmt(r["ratio_t_err"], 2), _fmt(r["ratio_ate"], 2)]) + " |")
    return "\n".join(lines) + "\n"


def csv_table(rows: list[dict[str, Any]]) -> str:
    """The table as CSV (:data:`COLUMNS`; full precision, empty for a missing value)."""
    lines = [",".join(COLUMNS)]
    for r in rows:
        cells = []
        for c in COLUMNS:
            v = r.get(c)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                cells.append("")
            else:
                cells.append(repr(v) if isinstance(v, float) else str(v))
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


__all__ = ["DISTURBANCES", "RobustnessResult", "csv_table", "markdown_table", "parse_levels",
           "run_robustness_experiment"]
