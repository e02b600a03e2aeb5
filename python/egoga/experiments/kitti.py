"""The KITTI experiment: the paper's Table 2 (cross-validated per-sequence errors), Table 3 (other
methods on the same frames), Fig. 3/4 (trajectories) and the LUT-length study, from one call.

:func:`run_kitti_experiment` runs, on every sequence present under ``ROOT`` (images and ground
truth), egoga with its leave-one-sequence-out LUT (:class:`egoga.pipeline.OdometryPipeline`), each
baseline of :mod:`egoga.baselines` on the same frames, and egoga again for every LUT size of the
ablation. Every method is scored by the same code (:mod:`egoga.evaluation`): its planar poses go
through the dataset's mounting to KITTI camera poses (``trajectory.vehicle_to_kitti``) exactly as the
pipeline does, and the KITTI devkit segment errors use one set of lengths for every sequence and
method, pooled over all segments of all sequences as the devkit's overall number.

The results folder (written whole or not at all):

==============================  ===================================================================
``table2.md`` / ``.csv``        egoga per sequence + pooled: frames, metres, t_err, r_err, ATE, RPE,
                                pairs/s, device
``table3.md`` / ``.csv``        every method x every sequence + pooled: t_err, r_err, ATE, pairs/s
``lut_ablation.md/.csv/.png``   accuracy and speed per LUT size K = 2^alpha
``<seq>_trajectory.png``        top view, ground truth and every method, metres, equal aspect
``<seq>_error_vs_distance.png`` t_err and r_err per segment length, every method (devkit plots)
``all_error_vs_distance.png``   the same over all sequences (pooled segments)
``poses/<method>/<seq>.txt``    KITTI pose files (devkit / evo input); ``poses/gt/`` the ground truth
                                of the frames used
``config.json``                 the resolved egoga configuration of the main run
``summary.json``                everything above as numbers, the machine and the date
==============================  ===================================================================
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egoga.errors import ConfigError, DataError, EgogaError
from egoga.progress import ProgressBar

__all__ = [
    "DEFAULT_BASELINES",
    "DEFAULT_LUT_SIZES",
    "AblationRow",
    "KittiExperimentResult",
    "MethodRun",
    "find_sequences",
    "run_kitti_experiment",
]

#: LUT sizes K of the ablation (the paper's "LUT 100" study spans these).
DEFAULT_LUT_SIZES = (16, 32, 64, 128, 256, 512)
#: Baselines run on the same frames (names in ``egoga.baselines.BASELINES``).
DEFAULT_BASELINES = ("orb_vo", "ecc_bev", "phase_bev")


@dataclass
class MethodRun:
    """One method on one sequence: its trajectory and timing."""

    method: str
    sequence: str
    poses: np.ndarray  # (N, 3) planar vehicle poses, first = 0
    T_cam: np.ndarray  # (N, 3, 4) KITTI camera poses through the dataset's mounting
    seconds: float  # estimator time, decode excluded
    device: str
    flagged: dict[str, int] = field(default_factory=dict)  # flag -> number of pairs

    @property
    def pairs(self) -> int:
        """Frame pairs estimated."""
        return max(len(self.poses) - 1, 0)

    @property
    def pairs_per_s(self) -> float:
        """Estimator throughput (NaN when no time was measured)."""
        return self.pairs / self.seconds if self.seconds > 0 else math.nan


@dataclass
class AblationRow:
    """egoga at one LUT size, over every sequence."""

    lut_size: int
    alpha: int
    population: int
    lut_seeds: int  # LUT entries that seed a search (_core.lut_seed_count)
    report: Any  # egoga.evaluation.EvalReport
    seconds: float
    pairs: int
    reused_main_run: bool = False

    @property
    def pairs_per_s(self) -> float:
        """Throughput over all sequences."""
        return self.pairs / self.seconds if self.seconds > 0 else math.nan


@dataclass
class KittiExperimentResult:
    """What :func:`run_kitti_experiment` measured and wrote."""

    out_dir: Path | None
    sequences: list[str]
    lengths: list
    step: int
    metric: str  # the KITTI metric label used in every table
    methods: list[str]  # "egoga" first, then the baselines
    descriptions: dict[str, str]
    runs: dict[str, dict[str, MethodRun]]  # method -> sequence -> run
    reports: dict[str, Any]  # method -> egoga.evaluation.EvalReport
    ablation: list[AblationRow]
    population: int
    lut_size: int
    summary: dict[str, Any]
    prior_seeds: int = 0  # constant-velocity seeds of every search (then the LUT, then one zero-motion seed)
    gt: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)  # seq -> (T, poses)
    files: list[str] = field(default_factory=list)


# -- discovery ------------------------------------------------------------------------------------


def find_sequences(root: str | Path) -> list[str]:
    """Sequences under a KITTI root that have images (``sequences/NN/image_0``) and ground truth
    (``poses/NN.txt``), sorted by name."""
    root = Path(root)
    seq_dir = root / "sequences"
    if not seq_dir.is_dir():
        raise DataError(seq_dir, "KITTI sequences folder not found (expected ROOT/sequences/NN/image_0)")
    return sorted(p.name for p in seq_dir.iterdir()
                  if (p / "image_0").is_dir() and (root / "poses" / f"{p.name}.txt").is_file())


def _lut_alpha(k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 or k & (k - 1):
        raise ConfigError(f"LUT sizes must be powers of two (K = 2^alpha), got {k!r}")
    return int(k).bit_length() - 1


# -- the experiment -------------------------------------------------------------------------------


def run_kitti_experiment(
    root: str | Path,
    out: str | Path | None,
    sequences: Sequence[str] | None = None,
    lut_sizes: Sequence[int] = DEFAULT_LUT_SIZES,
    baselines: Sequence[str] = DEFAULT_BASELINES,
    max_frames: int | None = None,
    device: str | None = None,
    segments: Sequence[float] | None = None,
    config: dict[str, Any] | None = None,
    progress: bool = False,
    ablation_population: str | int = "linked",
    step: int = 10,
) -> KittiExperimentResult:
    """Run egoga, the baselines and the LUT ablation on every KITTI sequence present; write the tables.

    Args:
        root: KITTI root (``sequences/NN/image_0``, ``poses/NN.txt``).
        out: results folder (None: compute and return, write nothing).
        sequences: sequence names (default: :func:`find_sequences`).
        lut_sizes: LUT sizes K (powers of two) of the ablation; empty: no ablation.
        baselines: names in ``egoga.baselines.BASELINES``; empty: egoga only.
        max_frames: use only the first N frames of each sequence.
        device: "auto" | "cpu" | "cuda" | "cuda:N" for egoga (None: the config's).
        segments: KITTI segment lengths [m] (None: the devkit's 100–800 m when the longest path is at
            least 200 m, else 10–50 m, :func:`egoga.evaluation.default_lengths`; the same lengths for
            every sequence and method).
        config: a resolved egoga config (:func:`egoga.config.load_config`); None: the defaults.
        progress: show a rich progress bar on stderr.
        ablation_population: "linked" (the paper's coupling: population = K = 2^alpha) or a fixed
            population for every LUT size.
        step: first frames of segments are ``step`` apart (the devkit: 10).
    """
    from egoga import config as config_mod

    root = Path(root)
    cfg = config_mod.load_config(None) if config is None else json.loads(json.dumps(config))
    cfg.pop("resolved_camera", None)
    cfg.pop("egoga_version", None)
    if device is not None:
        cfg["device"] = device
    config_mod.validate(cfg)
    if max_frames is not None and (not isinstance(max_frames, (int, np.integer)) or isinstance(max_frames, bool)
                                   or max_frames < 2):
        raise ConfigError(f"max_frames must be an integer >= 2, got {max_frames!r}")
    seqs = list(sequences) if sequences else find_sequences(root)
    if not seqs:
        raise DataError(root, "no sequence with both images (sequences/NN/image_0) and ground truth (poses/NN.txt)")
    if len(set(seqs)) != len(seqs):
        raise ConfigError(f"sequences listed twice: {seqs}")
    for s in seqs:
        if not (root / "poses" / f"{s}.txt").is_file():
            raise DataError(root / "poses" / f"{s}.txt", f"no ground truth for sequence {s}: it cannot be scored")
    sizes = list(lut_sizes)
    ablation_cfgs = _ablation_configs(cfg, sizes, ablation_population)
    sizes = [k for k, *_ in ablation_cfgs]
    baseline_classes = _baseline_classes(baselines)
    from egoga.metrics import check_segment_lengths

    check_segment_lengths([1.0], step)  # a bad step fails now, not after every run
    lengths_arg = check_segment_lengths(segments, step) if segments else None
    if out is not None:  # and so does a results folder the tables cannot land in, or one in the data
        from egoga.formats import check_out_path, check_results_folder

        check_out_path(out, roots=[root])
        check_results_folder(out)

    n_jobs = len(seqs) * (1 + len(baseline_classes) + sum(1 for c in ablation_cfgs if c[3] is not cfg))
    bar = ProgressBar(progress, n_jobs, "KITTI experiment", elapsed=True)
    with warnings.catch_warnings(record=True) as caught, bar:
        warnings.simplefilter("always")
        result = _run(root, seqs, cfg, baseline_classes, ablation_cfgs, max_frames, lengths_arg, step, bar)
    seen = set()
    for w in caught:  # one warning per distinct message (every sequence and run repeats them)
        if str(w.message) not in seen:
            seen.add(str(w.message))
            warnings.warn(str(w.message), w.category, stacklevel=2)
    result.summary["arguments"] = {
        "root": str(root), "sequences": seqs, "lut_sizes": sizes, "baselines": list(baselines),
        "max_frames": max_frames, "device": cfg["device"], "segments": lengths_arg, "step": step,
        "ablation_population": ablation_population}
    if out is not None:
        result.out_dir = Path(out)
        result.files = _write(Path(out), result, cfg)
        result.summary["files"] = result.files
    return result


def _ablation_configs(cfg: dict, sizes: list[int], population: str | int) -> list[tuple[int, int, int, dict]]:
    from egoga import config as config_mod

    if sizes and cfg["lut"]["path"]:
        raise ConfigError("the LUT ablation builds its own LUTs: drop lut.path from the config, or pass no LUT sizes")
    if len(set(sizes)) != len(sizes):
        raise ConfigError(f"LUT sizes listed twice: {sizes}")
    out = []
    for k in sizes:
        alpha = _lut_alpha(k)
        k = 1 << alpha
        if population == "linked":
            pop = k
        elif isinstance(population, (int, np.integer)) and not isinstance(population, bool):
            pop = int(population)
        else:
            raise ConfigError(f"ablation population must be 'linked' or an integer, got {population!r}")
        c = config_mod.merge(cfg, {"lut": {"alpha": alpha}, "ga": {"population": pop}})
        if config_mod.lut_size(cfg) == k and cfg["ga"]["population"] == pop:
            c = cfg  # the main run's settings (alpha None means the same K): reuse its runs
        try:
            config_mod.validate(c)
        except ConfigError as e:
            raise ConfigError(f"LUT size {k} (population {pop}): {e}") from None
        out.append((k, alpha, pop, c))
    return out


def _baseline_classes(names: Sequence[str]) -> dict[str, Any]:
    names = list(names)
    if not names:
        return {}
    try:
        from egoga.baselines import BASELINES
    except ImportError as e:
        raise ConfigError(f"the baselines are not available ({e}); run egoga alone with baselines=() "
                          "(--baselines none)") from None
    unknown = [n for n in names if n not in BASELINES]
    if unknown:
        raise ConfigError(f"unknown baseline(s) {', '.join(unknown)}; choose from {', '.join(sorted(BASELINES))}")
    if len(set(names)) != len(names) or "egoga" in names:
        raise ConfigError(f"baselines must be distinct and not 'egoga', got {names}")
    return {n: BASELINES[n] for n in names}


def _run_egoga(ds, cfg: dict, bar: ProgressBar, label: str) -> MethodRun:
    from egoga.pipeline import OdometryPipeline

    bar.update(label=label)
    r = OdometryPipeline(ds, cfg).run()
    bar.update(advance=1)
    return MethodRun(method="egoga", sequence=ds.sequence, poses=r.poses, T_cam=r.T_cam0_cam, seconds=r.seconds,
                     device=r.device, flagged=dict(r.summary["flagged_pairs"]))


def _run(root, seqs, cfg, baseline_classes, ablation_cfgs, max_frames, lengths_arg, step, bar):
    from egoga import config as config_mod
    from egoga import evaluation, metrics, trajectory
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    runs: dict[str, dict[str, MethodRun]] = {"egoga": {}}
    runs.update({name: {} for name in baseline_classes})
    ablation_runs: dict[int, dict[str, MethodRun]] = {k: {} for k, *_ in ablation_cfgs}
    gt: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    descriptions = {"egoga": (f"genetic search on the BEV, population {cfg['ga']['population']}, "
                              f"LUT K = {config_mod.lut_size(cfg)} leave-one-sequence-out")}
    devices: dict[str, str] = {}
    for seq in seqs:
        ds = open_dataset("kitti", root=root, sequence=seq, max_frames=max_frames)
        # Its mounting and ground truth (no frames are run): of the frames every method sees, the config's
        # disturbed ones (disturb.drop_every, speedup) where it disturbs them.
        pipe = OdometryPipeline(ds, cfg)
        seen = pipe.dataset
        if len(seen) < 2:
            raise DataError(root / "sequences" / seq, f"needs at least 2 frames, has {len(seen)}"
                            + (f" of its {len(ds)} once disturbed" if seen is not ds else ""))
        main = _run_egoga(ds, cfg, bar, f"{seq}: egoga")
        runs["egoga"][seq] = main
        T_vc = pipe.T_vehicle_camera
        gt[seq] = (np.asarray(seen.gt_T_world_cam, float), pipe.gt_vehicle_poses())
        for name, cls in baseline_classes.items():
            bar.update(label=f"{seq}: {name}")
            est = cls(ds, cfg)
            res = est.run(progress=False)
            bar.update(advance=1)
            poses = np.asarray(res.poses, float)
            if poses.shape != (len(seen), 3) or not np.all(np.isfinite(poses)):
                raise EgogaError(f"baseline {name} on {seq}: expected {len(seen)} finite planar poses (N, 3), "
                                 f"got shape {poses.shape}")
            flags = getattr(res, "flags", None) or []
            counts: dict[str, int] = {}
            for pair_flags in flags:
                for f in pair_flags:
                    counts[f] = counts.get(f, 0) + 1
            descriptions[name] = str(getattr(res, "description", "") or name)
            runs[name][seq] = MethodRun(method=name, sequence=seq, poses=poses,
                                        T_cam=trajectory.vehicle_to_kitti(poses, T_vc),
                                        seconds=float(res.seconds), device=str(getattr(res, "device", "cpu")),
                                        flagged=counts)
        for k, _alpha, _pop, c in ablation_cfgs:
            ablation_runs[k][seq] = main if c is cfg else _run_egoga(ds, c, bar, f"{seq}: egoga K={k}")
        devices[seq] = main.device

    # one set of lengths for every sequence and method
    lengths = lengths_arg or list(evaluation.default_lengths(
        [float(metrics.trajectory_distances(T)[-1]) for T, _ in gt.values()]))

    def score(by_seq: dict[str, MethodRun]):
        return evaluation.evaluate(
            [evaluation.TrajectoryPair(name=s, T_gt=gt[s][0], T_est=r.T_cam, gt_poses=gt[s][1], est_poses=r.poses)
             for s, r in by_seq.items()], lengths=lengths, step=step)

    reports = {m: score(by_seq) for m, by_seq in runs.items()}
    ablation = []
    for k, alpha, pop, c in ablation_cfgs:
        by_seq = ablation_runs[k]
        ablation.append(AblationRow(
            lut_size=k, alpha=alpha, population=pop,
            lut_seeds=_lut_seeds(c, k), report=score(by_seq),
            seconds=float(sum(r.seconds for r in by_seq.values())),
            pairs=int(sum(r.pairs for r in by_seq.values())), reused_main_run=c is cfg))
    metric = evaluation.kitti_label(lengths, step)
    result = KittiExperimentResult(
        out_dir=None, sequences=list(seqs), lengths=list(lengths), step=int(step), metric=metric,
        methods=list(runs), descriptions=descriptions, runs=runs, reports=reports, ablation=ablation,
        population=int(cfg["ga"]["population"]), lut_size=config_mod.lut_size(cfg), summary={},
        prior_seeds=int(cfg["ga"]["prior_seeds"]), gt=gt)
    result.summary = _summary(result)
    return result


# -- tables ---------------------------------------------------------------------------------------


def _f(v: float, digits: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def _pooled_speed(runs: dict[str, MethodRun]) -> float:
    pairs = sum(r.pairs for r in runs.values())
    secs = sum(r.seconds for r in runs.values())
    return pairs / secs if secs > 0 else math.nan


def _devices(runs: dict[str, MethodRun]) -> str:
    return "/".join(sorted({r.device for r in runs.values()}))


def _table2(res: KittiExperimentResult) -> tuple[str, str]:
    rep, runs = res.reports["egoga"], res.runs["egoga"]
    head = ["seq", "frames", "path [m]", "t_err [%]", "r_err [deg/100 m]", "segments", "planar ATE [m]",
            "planar RPE trans [m]", "planar RPE rot [deg]", "pairs/s", "device"]
    csv = ["sequence,frames,path_m,t_err_pct,r_err_deg_per_100m,segments,ate_rmse_m,rpe_trans_rmse_m,"
           "rpe_rot_rmse_deg,pairs_per_s,device"]
    rows = []
    for s in rep.sequences:
        r = runs[s.name]
        vals = [s.name, s.frames, s.path_length_m, s.kitti["t_err_pct"], s.kitti["r_err_deg_per_100m"],
                s.kitti["segments"], s.ate["rmse_m"], s.rpe["trans_rmse_m"], s.rpe["rot_rmse_deg"], r.pairs_per_s,
                r.device]
        rows.append(vals)
    p = rep.pooled
    rows.append(["all", p["frames"], p["path_length_m"], p["kitti"]["t_err_pct"], p["kitti"]["r_err_deg_per_100m"],
                 p["kitti"]["segments"], p["ate_rmse_m"], p["rpe"]["trans_rmse_m"], p["rpe"]["rot_rmse_deg"],
                 _pooled_speed(runs), _devices(runs)])
    md = [
        "# Table 2: egoga on KITTI, leave-one-sequence-out LUT",
        "",
        f"Metric: {res.metric}; row \"all\" averages every segment of every sequence (the devkit's overall "
        "number). ATE: RMSE of positions after a planar (position + yaw) alignment, per sequence (\"all\": RMSE "
        f"over all frames). RPE: {_rpe_label(rep)}, RMSE. pairs/s: estimator time, decoding excluded.",
        f"egoga: population {res.population}, LUT K = {res.lut_size} built from the other sequences' poses.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for v in rows:
        md.append("| " + " | ".join([str(v[0]), str(v[1]), _f(v[2], 1), _f(v[3]), _f(v[4]), str(v[5]), _f(v[6]),
                                     _f(v[7], 3), _f(v[8], 3), _f(v[9], 1), str(v[10])]) + " |")
        csv.append(",".join(_csv(x) for x in v))
    return "\n".join(md) + "\n", "\n".join(csv) + "\n"


def _rpe_label(rep) -> str:
    unit = "frame" if rep.rpe_unit == "frames" else "m"
    return f"planar (SE(2)) relative pose error over {rep.rpe_delta:g} {unit}{'s' if rep.rpe_delta != 1 else ''}"


def _csv(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _table3(res: KittiExperimentResult) -> tuple[str, str]:
    head = ["method"] + [f"{s} t_err / r_err" for s in res.sequences] + [
        "all t_err [%]", "all r_err [deg/100 m]", "all planar ATE [m]", "pairs/s", "device", "flagged pairs"]
    md = [
        "# Table 3: egoga and baselines on the same frames",
        "",
        f"Metric: {res.metric}; per sequence t_err [%] / r_err [deg/100 m]; \"all\" pools every segment of "
        "every sequence. ATE: planar (position + yaw) alignment. Every method's planar poses go through the "
        "same camera mounting to KITTI poses and are scored by the same code; pairs/s measured in this run, "
        "on this machine, estimator time only.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    csv = ["method,sequence,frames,t_err_pct,r_err_deg_per_100m,segments,ate_rmse_m,rpe_trans_rmse_m,"
           "rpe_rot_rmse_deg,pairs_per_s,device,flagged_pairs"]
    for m in res.methods:
        rep, runs = res.reports[m], res.runs[m]
        by = {s.name: s for s in rep.sequences}
        cells = [m] + [f"{_f(by[s].kitti['t_err_pct'])} / {_f(by[s].kitti['r_err_deg_per_100m'])}"
                       for s in res.sequences]
        p = rep.pooled
        flagged = {}
        for r in runs.values():
            for k, v in r.flagged.items():
                flagged[k] = flagged.get(k, 0) + v
        flag_txt = ", ".join(f"{k} {v}" for k, v in sorted(flagged.items()) if v) or "0"
        cells += [_f(p["kitti"]["t_err_pct"]), _f(p["kitti"]["r_err_deg_per_100m"]), _f(p["ate_rmse_m"]),
                  _f(_pooled_speed(runs), 1), _devices(runs), flag_txt]
        md.append("| " + " | ".join(cells) + " |")
        for s in res.sequences:
            e, r = by[s], runs[s]
            csv.append(",".join(_csv(x) for x in [
                m, s, e.frames, e.kitti["t_err_pct"], e.kitti["r_err_deg_per_100m"], e.kitti["segments"],
                e.ate["rmse_m"], e.rpe["trans_rmse_m"], e.rpe["rot_rmse_deg"], r.pairs_per_s, r.device,
                "|".join(f"{k}:{v}" for k, v in sorted(r.flagged.items()) if v)]))
        csv.append(",".join(_csv(x) for x in [
            m, "all", p["frames"], p["kitti"]["t_err_pct"], p["kitti"]["r_err_deg_per_100m"], p["kitti"]["segments"],
            p["ate_rmse_m"], p["rpe"]["trans_rmse_m"], p["rpe"]["rot_rmse_deg"], _pooled_speed(runs), _devices(runs),
            "|".join(f"{k}:{v}" for k, v in sorted(flagged.items()) if v)]))
    md += ["", "Methods:", ""] + [f"- **{m}**: {res.descriptions.get(m, m)}" for m in res.methods]
    return "\n".join(md) + "\n", "\n".join(csv) + "\n"


def _table_ablation(res: KittiExperimentResult) -> tuple[str, str]:
    head = ["K", "alpha", "population", "LUT seeds/search", "t_err [%]", "r_err [deg/100 m]", "segments",
            "planar ATE [m]"] + [f"{s} t_err" for s in res.sequences] + ["pairs/s"]
    pops = sorted({row.population for row in res.ablation})
    linked = all(row.population == row.lut_size for row in res.ablation)
    pop_txt = ("population = K (the paper's 2^alpha candidates)" if linked
               else f"population {', '.join(map(str, pops))} for every K")
    md = [
        "# LUT-size ablation (the paper's LUT-length study)",
        "",
        f"egoga with LUT K = 2^alpha (leave-one-sequence-out), {pop_txt}; {res.prior_seeds} of the population "
        "are constant-velocity seeds and one a zero-motion seed, the rest cycle through the LUT (largest clusters "
        "first), so a search is seeded by \"LUT seeds/search\" entries.",
        f"Metric: {res.metric}, pooled over all sequences. pairs/s over all sequences, estimator time only.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    csv = ["lut_size,alpha,population,lut_seeds,sequence,t_err_pct,r_err_deg_per_100m,segments,ate_rmse_m,"
           "pairs_per_s,reused_main_run"]
    for row in res.ablation:
        rep = row.report
        by = {s.name: s for s in rep.sequences}
        p = rep.pooled
        md.append("| " + " | ".join(
            [str(row.lut_size), str(row.alpha), str(row.population), str(row.lut_seeds), _f(p["kitti"]["t_err_pct"]),
             _f(p["kitti"]["r_err_deg_per_100m"]), str(p["kitti"]["segments"]), _f(p["ate_rmse_m"])]
            + [_f(by[s].kitti["t_err_pct"]) for s in res.sequences] + [_f(row.pairs_per_s, 1)]) + " |")
        for s in res.sequences:
            e = by[s]
            csv.append(",".join(_csv(x) for x in [row.lut_size, row.alpha, row.population, row.lut_seeds, s,
                                                  e.kitti["t_err_pct"], e.kitti["r_err_deg_per_100m"],
                                                  e.kitti["segments"], e.ate["rmse_m"], "", row.reused_main_run]))
        csv.append(",".join(_csv(x) for x in [row.lut_size, row.alpha, row.population, row.lut_seeds, "all",
                                              p["kitti"]["t_err_pct"], p["kitti"]["r_err_deg_per_100m"],
                                              p["kitti"]["segments"], p["ate_rmse_m"], row.pairs_per_s,
                                              row.reused_main_run]))
    return "\n".join(md) + "\n", "\n".join(csv) + "\n"


def _summary(res: KittiExperimentResult) -> dict[str, Any]:
    from egoga import __version__
    from egoga.formats import to_jsonable

    return to_jsonable({
        "egoga_version": __version__,
        "date": time.strftime("%Y-%m-%d"),
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpu_count": os.cpu_count()},
        "metric": res.metric,
        "lengths": res.lengths,
        "step": res.step,
        "sequences": res.sequences,
        "population": res.population,
        "lut_size": res.lut_size,
        "methods": {m: {"description": res.descriptions.get(m, m),
                        "pairs_per_s": _pooled_speed(res.runs[m]),
                        "seconds": sum(r.seconds for r in res.runs[m].values()),
                        "devices": {s: r.device for s, r in res.runs[m].items()},
                        "pairs_per_s_per_sequence": {s: r.pairs_per_s for s, r in res.runs[m].items()},
                        "flagged_pairs": {s: r.flagged for s, r in res.runs[m].items()},
                        "evaluation": res.reports[m].to_dict()} for m in res.methods},
        "ablation": [{"lut_size": row.lut_size, "alpha": row.alpha, "population": row.population,
                      "lut_seeds": row.lut_seeds, "pairs_per_s": row.pairs_per_s, "seconds": row.seconds,
                      "reused_main_run": row.reused_main_run, "evaluation": row.report.to_dict()}
                     for row in res.ablation],
    })


# -- output ---------------------------------------------------------------------------------------


def _write(out: Path, res: KittiExperimentResult, cfg: dict) -> list[str]:
    """Write every result file into ``out``: all of them, or none on failure."""
    from egoga import formats, plots

    with formats.staged_folder(out) as tmp:
        t2md, t2csv = _table2(res)
        t3md, t3csv = _table3(res)
        formats.atomic_write_text(tmp / "table2.md", t2md)
        formats.atomic_write_text(tmp / "table2.csv", t2csv)
        formats.atomic_write_text(tmp / "table3.md", t3md)
        formats.atomic_write_text(tmp / "table3.csv", t3csv)
        if res.ablation:
            amd, acsv = _table_ablation(res)
            formats.atomic_write_text(tmp / "lut_ablation.md", amd)
            formats.atomic_write_text(tmp / "lut_ablation.csv", acsv)
            plots.plot_lut_ablation(
                tmp / "lut_ablation.png", [r.lut_size for r in res.ablation],
                [r.report.pooled["kitti"]["t_err_pct"] for r in res.ablation],
                [r.report.pooled["kitti"]["r_err_deg_per_100m"] for r in res.ablation],
                [r.pairs_per_s for r in res.ablation],
                title=f"LUT size vs accuracy and speed ({_short_metric(res)})")
        gt_report = res.reports["egoga"]
        gt_by = {s.name: s for s in gt_report.sequences}
        for seq in res.sequences:
            plots.plot_trajectory(
                tmp / f"{seq}_trajectory.png", {m: res.runs[m][seq].poses for m in res.methods},
                res.gt[seq][1], title=f"KITTI {seq}: {gt_by[seq].frames} frames, {gt_by[seq].path_length_m:.0f} m")
            plots.plot_error_vs_length(
                tmp / f"{seq}_error_vs_distance.png",
                {m: {s.name: s for s in res.reports[m].sequences}[seq].kitti["per_length"] for m in res.methods},
                title=f"KITTI {seq}: error vs segment length ({_short_metric(res)})")
        plots.plot_error_vs_length(
            tmp / "all_error_vs_distance.png",
            {m: res.reports[m].pooled["kitti"]["per_length"] for m in res.methods},
            title=f"KITTI {', '.join(res.sequences)} pooled: error vs segment length ({_short_metric(res)})")
        (tmp / "poses").mkdir()
        for m in ["gt"] + res.methods:
            (tmp / "poses" / m).mkdir()
            for seq in res.sequences:
                T = res.gt[seq][0] if m == "gt" else res.runs[m][seq].T_cam
                formats.write_kitti_poses(tmp / "poses" / m / f"{seq}.txt", T)
        formats.atomic_write_text(tmp / "config.json", json.dumps(cfg, indent=2) + "\n")
        names = formats.write_summary(tmp, res.summary)
    return names


def _lut_seeds(cfg: dict, lut_size: int) -> int:
    """LUT entries that seed one search under ``cfg`` (the core's own count)."""
    from egoga import _core
    from egoga import config as config_mod

    g = _core.GaConfig()
    config_mod._set_fields(g, cfg["ga"], "ga")
    return int(_core.lut_seed_count(g, int(lut_size)))


def _short_metric(res: KittiExperimentResult) -> str:
    ls = res.lengths
    return f"segments {ls[0]:g}–{ls[-1]:g} m"



