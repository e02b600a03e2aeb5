"""The ``egoga`` command line: ``egoga run``, ``lut build``, ``calibrate height | axes | lateral``, ``eval``,
``experiment``, ``synth``, ``info``.

Library errors (:class:`egoga.errors.EgogaError`) become one line on stderr and exit code 2; this
is the only place that turns exceptions into exit codes.
"""

from __future__ import annotations

import functools
import sys
import time
import warnings
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from egoga.errors import EgogaError

# No markup in the help: its square brackets are units ("[m]") and defaults said in words ("[default: ...]"),
# which rich markup dropped as tags.
app = typer.Typer(add_completion=False, no_args_is_help=False, rich_markup_mode=None,
                  help="egoga: planar ego-motion from camera frames by genetic search on a bird's-eye view.")
lut_app = typer.Typer(add_completion=False, help="Build motion lookup tables (Algorithm 1).")
app.add_typer(lut_app, name="lut")
experiment_app = typer.Typer(
    add_completion=False, help="Reproduce the paper's experiments: KITTI tables and plots, indoor suite, robustness.")
app.add_typer(experiment_app, name="experiment")
synth_app = typer.Typer(add_completion=False, help="Generate synthetic datasets with exact ground truth.")
app.add_typer(synth_app, name="synth")
calibrate_app = typer.Typer(add_completion=False,
                            help="Calibrate the camera and the vehicle from ground truth (the effective height, "
                                 "the written poses' axes, the lateral kinematics).")
app.add_typer(calibrate_app, name="calibrate")
console = Console(stderr=True)
out_console = Console(width=None if sys.stdout.isatty() else 110)


def _fail_cleanly(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("default")  # each text once per place: the 16-bit clipping once per folder
                result = fn(*args, **kwargs)
            for w in caught:
                console.print(f"[yellow]warning:[/] {escape(str(w.message))}", soft_wrap=True,
                              highlight=False)
            return result
        except EgogaError as e:
            console.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True, highlight=False)
            raise typer.Exit(code=2) from None

    return wrapper


#: The image folders of a KITTI sequence (`egoga run --camera`): grey left and right, colour left and right.
KITTI_CAMERAS = ("image_0", "image_1", "image_2", "image_3")


@app.command()
@_fail_cleanly
def run(
    dataset: str = typer.Option("synthetic", "--dataset", "-d", help="kitti | folder | synthetic | indoor | replay"),
    root: Optional[Path] = typer.Option(None, "--root", "-r", help="dataset root (kitti: holds sequences/, poses/)"),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="sequence id, e.g. 06"),
    camera: Optional[str] = typer.Option(None, "--camera", help="kitti: the image folder, image_0 (default) to "
                                         "image_3; the written poses stay camera 0's"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="result folder [default: results/<seq>_<time>]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML or JSON config file"),
    device: Optional[str] = typer.Option(None, "--device", help="auto | cpu | cuda | cuda:N (overrides the config)"),
    lut: Optional[Path] = typer.Option(None, "--lut", help="LUT file (default: built leave-one-out)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", "-n", min=1, help="use only the first N frames"),
    segments: Optional[str] = typer.Option(None, "--segments", help="KITTI segment lengths, e.g. 10,20,30"),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="write a trajectory plot"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
) -> None:
    """Estimate a sequence's trajectory and write poses (KITTI, TUM, CSV), config and summary.

    With no arguments: a built-in synthetic road sequence with known motion.
    """
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    overrides = {}
    if device is not None:
        overrides["device"] = device
    if lut is not None:
        overrides["lut"] = {"path": str(lut.resolve())}  # config.json feeds back from any folder
    lengths = None
    if segments:
        try:
            lengths = [float(v) for v in segments.split(",") if v.strip()]
        except ValueError:
            raise typer.BadParameter("--segments takes comma-separated lengths in metres") from None
    options = {}
    if camera is not None:
        if dataset != "kitti":
            raise typer.BadParameter("--camera applies to the kitti dataset only")
        if camera not in KITTI_CAMERAS:
            raise typer.BadParameter(f"--camera takes one of {', '.join(KITTI_CAMERAS)}, got {camera!r}")
        options["camera"] = camera
    ds = open_dataset(dataset, root=root, sequence=sequence, max_frames=max_frames, **options)
    cfg = config_mod.load_config(config, overrides, base=ds.config_defaults)
    if out is None:
        out = Path("results") / f"{ds.sequence}_{time.strftime('%Y%m%d-%H%M%S')}"
    pipe = OdometryPipeline(ds, cfg, out_dir=out, segment_lengths=lengths, progress=progress and sys.stderr.isatty(),
                            plot=plot)
    result = pipe.run()
    out_console.print(summary_table(result.summary))
    out_console.print(f"results in [bold]{escape(str(out))}[/]")


def summary_table(s: dict) -> Table:
    """A short table of a run's summary."""
    t = Table(title=escape(f"egoga - {s['dataset']} {s['sequence']}"), show_header=True)
    t.add_column("metric")

    def row(label: str, value: str) -> None:  # labels carry [units], which are not rich markup
        t.add_row(escape(label), escape(value))

    t.add_column("value", justify="right")
    row("frames", str(s["frames"]))
    row("device", str(s["device"]))
    pps = s.get("pairs_per_s")
    row("pairs/s", f"{pps:.1f}" if pps else "-")
    flagged = sum(s["flagged_pairs"].values())
    if flagged:
        row("flagged pairs", ", ".join(f"{k}: {v}" for k, v in s["flagged_pairs"].items() if v))
    e = s.get("per_frame_error")
    if e:
        row("forward error, mean |.| / rmse [m]", f"{e['dx_mean_abs_m']:.4f} / {e['dx_rmse_m']:.4f}")
        row("lateral error, mean |.| / rmse [m]", f"{e['dy_mean_abs_m']:.4f} / {e['dy_rmse_m']:.4f}")
        row("yaw error, mean |.| / rmse [deg]",
                  f"{e['dtheta_mean_abs_deg']:.4f} / {e['dtheta_rmse_deg']:.4f}")
    k = s.get("kitti")
    if k and k.get("segments"):
        lengths = k["lengths"]
        row(f"KITTI t_err ({lengths[0]:g}-{lengths[-1]:g} m) [%]", f"{k['t_err_pct']:.3f}")
        row("KITTI r_err [deg/100 m]", f"{k['r_err_deg_per_100m']:.3f}")
    a = s.get("ate")
    if a:
        row("ATE rmse (SE(2)-aligned) [m]", f"{a['rmse_m']:.3f}")
    return t


@lut_app.command("build")
@_fail_cleanly
def lut_build(
    root: Path = typer.Option(..., "--root", "-r", help="KITTI root holding poses/ (and times/ or sequences/)"),
    out: Path = typer.Option(..., "--out", "-o", help="LUT file to write (CSV)"),
    exclude: Optional[str] = typer.Option(None, "--exclude", "-x", help="sequence left out (the one evaluated)"),
    alpha: int = typer.Option(6, "--alpha", "-a", min=0, max=12, help="K = 2^alpha representatives"),
    height: Optional[float] = typer.Option(
        None, "--camera-height", help="camera height above the road [m] [default: the effective height for the "
        "excluded sequence, as egoga run]"),
    pitch: Optional[float] = typer.Option(
        None, "--pitch", help="camera pitch, positive down [rad] [default: estimated from the poses, as egoga run]"),
    seed: int = typer.Option(0, "--seed", min=0, max=2**32 - 1, help="k-means seed"),
) -> None:
    """Cluster the ground-truth motions of ROOT/poses into a LUT (leave-one-out with --exclude)."""
    from egoga import config as config_mod
    from egoga import lut as lut_mod
    from egoga.datasets.base import CameraSpec
    from egoga.formats import check_out_path
    from egoga.trajectory import check_road_mounting

    check_out_path(out, roots=[root])  # a LUT in ROOT/poses would be read as a sequence's ground truth
    if exclude is not None and (len(lut_mod.leave_one_out_sources(root / "poses", exclude))
                                == len(lut_mod.leave_one_out_sources(root / "poses", None))):
        warnings.warn(f"--exclude {exclude}: {root / 'poses'} holds no pose file of that sequence, none is left out",
                      UserWarning, stacklevel=2)
    if pitch is None:  # the same mounting as `egoga run --dataset kitti` uses
        from egoga.datasets.kitti import mounting_pitch

        pitch = mounting_pitch(root / "poses", exclude)[0]
    if height is None:  # likewise the height (egoga.calibration.kitti_height)
        from egoga.calibration import kitti_height

        height = kitti_height(exclude)[0]
    check_road_mounting(pitch, height)
    spec = CameraSpec(width=2, height_px=2, fx=1, fy=1, cx=0, cy=0, height=height, pitch=pitch)
    T_vc = config_mod.T_vehicle_camera(spec)
    table = lut_mod.build_lut_from_kitti(root, exclude, 1 << alpha, T_vc, seed=seed)
    table.save(out)
    out_console.print(f"wrote {len(table.motions)} representatives from {len(table.source)} pose files to {out}")


def _print_records(title: str, columns: tuple, rows) -> None:
    """A calibration command's table: one row per run, the sequence left-aligned."""
    t = Table(title=title)
    for c in columns:
        t.add_column(c, justify="left" if c == "sequence" else "right")
    for row in rows:
        t.add_row(*row)
    out_console.print(t)


def _used(records, exclude: Optional[str]) -> str:
    """The sequences of ``records`` left once ``exclude`` is (warned when it names none of them)."""
    from egoga import calibration

    if exclude is not None and not calibration.names_sequence(records, exclude):
        warnings.warn(f"--exclude {exclude}: no run is of that sequence, none is left out", UserWarning, stacklevel=2)
    return ", ".join(r.sequence for r in calibration._other_records(records, exclude))


@calibrate_app.command("height")
@_fail_cleanly
def calibrate_height(
    runs: list[Path] = typer.Argument(..., help="output folders of `egoga run` on sequences with ground truth; "
                                      "several runs of one sequence (GA seeds) count as their mean"),
    exclude: Optional[str] = typer.Option(None, "--exclude", "-x", help="sequence left out (the one evaluated)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="also write the runs' scale table (CSV), the "
                                       "format of egoga/data/kitti_scale.csv"),
) -> None:
    """The camera height at which the runs' path lengths match their ground truth (monocular scale)."""
    from egoga import calibration
    from egoga.formats import check_out_path

    check_out_path(out, runs)  # the table in a run folder would replace or mix with its results
    per_run = [calibration.scale_record(r) for r in runs]
    columns = ("sequence", "pairs", "estimated [m]", "ground truth [m]", "ratio", "height [m]")

    def rows(recs):
        return ((r.sequence, str(r.pairs), f"{r.estimated_path_m:.2f}", f"{r.gt_path_m:.2f}", f"{r.ratio:.4f}",
                 f"{r.height_m:.4f}") for r in recs)

    _print_records("scale per run", columns, rows(per_run))
    records = calibration.merge_scale_records(per_run)  # several runs of a sequence (GA seeds): their mean
    if len(records) < len(per_run):
        _print_records("scale per sequence (the mean of its runs)", columns, rows(records))
    h = calibration.effective_height(records, exclude=exclude)
    if h is None:
        raise EgogaError(f"no run is left once sequence {exclude} is excluded")
    out_console.print(f"effective camera height from {_used(records, exclude)}: {h:.4f} m  "
                      f"(config: {escape('[camera]')} height = {h:.4f})", highlight=False)
    if out is not None:
        calibration.write_scale_table(records, out, comment="egoga scale records: egoga calibrate height")
        out_console.print(f"wrote {len(records)} records to {out}")


@calibrate_app.command("axes")
@_fail_cleanly
def calibrate_axes(
    runs: list[Path] = typer.Argument(..., help="output folders of `egoga run` on sequences with 3-D ground truth"),
    exclude: Optional[str] = typer.Option(None, "--exclude", "-x", help="sequence left out (the one evaluated)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="also write the runs' axes table (CSV), the "
                                       "format of egoga/data/kitti_axes.csv"),
) -> None:
    """The pitch of the ground truth's camera axes against the image's (output.axes_pitch), by least squares."""
    import math

    from egoga import calibration
    from egoga.formats import check_out_path

    check_out_path(out, runs)  # the table in a run folder would replace or mix with its results
    records = [calibration.axes_record(r) for r in runs]
    own = [calibration.axes_pitch([r]) for r in records]
    _print_records("axes per run", ("sequence", "pairs", "sum dtheta² [rad²]", "axes pitch [rad]"),
                   ((r.sequence, str(r.pairs), f"{r.yaw_sq:.4f}", "- (too little turning)" if a is None else f"{a:.5f}")
                    for r, a in zip(records, own)))
    a = calibration.axes_pitch(records, exclude=exclude)
    if a is None:
        raise EgogaError(f"the runs{'' if exclude is None else f' but {exclude}'} turn too little to pin the axes "
                         f"(sum of dtheta² under {calibration.MIN_YAW_SQ} rad²)")
    out_console.print(f"axes pitch from {_used(records, exclude)}: {a:.5f} rad ({math.degrees(a):.3f} deg)  "
                      f"(config: {escape('[output]')} axes_pitch = {a:.5f})", highlight=False)
    if out is not None:
        calibration.write_axes_table(records, out, comment="egoga axes records: egoga calibrate axes")
        out_console.print(f"wrote {len(records)} records to {out}")


@calibrate_app.command("lateral")
@_fail_cleanly
def calibrate_lateral(
    poses: list[Path] = typer.Argument(..., help="KITTI pose files (camera poses) of drives of the vehicle"),
    pitch: Optional[float] = typer.Option(
        None, "--pitch", help="the camera's mounting pitch, positive down [rad] [default: the poses' median "
        "direction of travel]"),
    roll: float = typer.Option(0.0, "--roll", help="the camera's mounting roll [rad]"),
) -> None:
    """The vehicle's lever arm and crab angle (odometry.lateral) by least squares on its ground truth."""
    import numpy as np

    from egoga import formats, trajectory
    from egoga.datasets.kitti import MIN_LATERAL_YAW_SQ, fit_lateral, moving_pairs, travel_pitch
    from egoga.errors import ConfigError

    T = [trajectory.to_homogeneous(formats.read_kitti_poses(p)) for p in poses]
    if pitch is None:
        pitch = travel_pitch(T)
        if pitch is None:
            raise EgogaError("the poses hold no motion over 0.5 m to take the mounting pitch from: give --pitch")
    trajectory.check_road_mounting(pitch, roll=roll)
    T_vc = trajectory.T_vehicle_camera(trajectory.level_mounting_rotation(pitch, roll), 1.65)  # height: no effect
    motions = [trajectory.kitti_to_vehicle_motions(t, T_vc) for t in T]
    t = Table(title=escape(f"lateral kinematics (mounting pitch {pitch:.4f} rad)"))
    for c in ("poses", "pairs", "lever arm [m]", "crab angle [rad]"):
        t.add_column(c, justify="left" if c == "poses" else "right")
    for p, m in zip(poses, motions):
        fit = fit_lateral(m)
        t.add_row(escape(str(p)), str(len(m)), *(("-", "-") if fit is None else (f"{fit[0]:.3f}", f"{fit[1]:.5f}")))
    out_console.print(t)
    fit = fit_lateral(np.concatenate(motions))
    if fit is None:
        moving = moving_pairs(np.concatenate(motions))
        if len(moving) < 10:
            raise ConfigError(f"the poses hold {len(moving)} moving pairs, too few to fit the lever arm (10 or more)")
        raise ConfigError(f"the drive turns too little to fit the lever arm: sum of dtheta² "
                          f"{float(np.sum(moving[:, 2] ** 2)):.3g} rad² over its {len(moving)} moving pairs, "
                          f"under {MIN_LATERAL_YAW_SQ} (a right-angle turn); give poses of a drive with turns")
    out_console.print(f"all: lever arm {fit[0]:.3f} m, crab angle {fit[1]:.5f} rad  (calib.txt: lever_arm: "
                      f"{fit[0]:.3f}, crab_angle: {fit[1]:.5f}; config: {escape('[odometry]')} lever_arm = "
                      f"{fit[0]:.3f}, crab_angle = {fit[1]:.5f})", highlight=False)


# -- evaluation and KITTI experiment (egoga eval, egoga experiment kitti) ---------------------------


def _parse_list(text: Optional[str], what: str, kind=float) -> Optional[list]:
    """Comma-separated values; None or "" gives None, "none" an empty list."""
    if text is None or not text.strip():
        return None
    if text.strip().lower() == "none":
        return []
    try:
        return [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"{what}: expected comma-separated values, got {text!r}") from None


def _fmt(v, digits: int = 2) -> str:
    return "-" if v is None or v != v else f"{v:.{digits}f}"  # v != v: NaN


@app.command("eval")
@_fail_cleanly
def eval_cmd(
    paths: list[Path] = typer.Argument(..., help="GT EST [GT EST ...]: KITTI or TUM pose files, or two folders "
                                       "(each EST/NN.txt scored against GT/NN.txt)"),
    segments: Optional[str] = typer.Option(
        None, "--segments", help="KITTI segment lengths [m], e.g. 10,20,30,40,50 [default: the devkit's 100-800 m "
        "when the longest ground-truth path is at least 200 m, else 10-50 m]"),
    step: int = typer.Option(10, "--step", help="segments start every STEP frames (the devkit: 10)"),
    delta: float = typer.Option(1, "--delta", help="RPE: distance of the frames compared"),
    delta_unit: str = typer.Option("f", "--delta-unit", help="RPE: f (frames) | m (metres of ground-truth path)"),
    pitch: float = typer.Option(0.0, "--pitch", help="camera pitch, positive down [rad], used to turn camera poses "
                                "into planar vehicle poses for ATE/RPE (egoga on KITTI: ~0.0185)"),
    camera_height: float = typer.Option(1.65, "--camera-height", help="camera height above the road [m]"),
    truncate_gt: bool = typer.Option(False, "--truncate-gt",
                                     help="score an estimate of the first N frames against the first N GT poses"),
    fmt: str = typer.Option("auto", "--format", help="auto | kitti | tum"),
    t_max_diff: float = typer.Option(0.01, "--t-max-diff", help="TUM: largest timestamp difference matched [s]"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="also write the report as JSON"),
) -> None:
    """Score trajectories: KITTI devkit t_err / r_err (pooled over all pairs), planar ATE and RPE (SE(2)
    vehicle poses), and the 3-D ATE of the camera positions (rigid alignment, as evo_ape -a)."""
    import json as json_mod

    from egoga import evaluation
    from egoga.formats import atomic_write_text, check_out_path

    check_out_path(json_out, paths, what="--json")  # the report in place of a pose file it scores
    unit = {"f": "frames", "frames": "frames", "m": "m"}.get(delta_unit)
    if unit is None:
        raise typer.BadParameter("--delta-unit is f (frames) or m (metres)")
    report = evaluation.evaluate_files(
        paths, lengths=_parse_list(segments, "--segments"), step=step, rpe_delta=delta, rpe_unit=unit, pitch=pitch,
        camera_height=camera_height, truncate_gt=truncate_gt, fmt=fmt, t_max_diff=t_max_diff)
    rpe = f"planar RPE {delta:g} {'frame' if unit == 'frames' else 'm'}"
    caption = ("ATE and RPE planar: SE(2) vehicle poses (position on the road + yaw), the ATE after a planar "
               "position + yaw alignment; ATE 3-D: camera positions after a rigid (rotation + translation, no "
               "scale) alignment, as evo_ape -a")
    if len(report.sequences) > 1:
        caption = "all: every segment of every sequence (the devkit's average). " + caption
    t = Table(title=escape(report.metric_label), caption=escape(caption))
    for col in ("sequence", "frames", "path [m]", "t_err [%]", "r_err [deg/100 m]", "segments", "planar ATE [m]",
                "ATE 3-D [m]", f"{rpe} trans [m]", f"{rpe} rot [deg]"):
        # the sequence's name is folded, not cut, where the table is wider than the console (a pipe: 110)
        t.add_column(escape(col), justify="left" if col == "sequence" else "right",
                     overflow="fold" if col == "sequence" else "ellipsis")
    for s in report.sequences:
        t.add_row(escape(s.name), str(s.frames), _fmt(s.path_length_m, 1), _fmt(s.kitti["t_err_pct"], 3),
                  _fmt(s.kitti["r_err_deg_per_100m"], 3), str(s.kitti["segments"]), _fmt(s.ate["rmse_m"], 3),
                  _fmt(s.ate_3d["rmse_m"], 3), _fmt(s.rpe["trans_rmse_m"], 4), _fmt(s.rpe["rot_rmse_deg"], 4))
    if len(report.sequences) > 1:
        p = report.pooled
        t.add_row("all", str(p["frames"]), _fmt(p["path_length_m"], 1), _fmt(p["kitti"]["t_err_pct"], 3),
                  _fmt(p["kitti"]["r_err_deg_per_100m"], 3), str(p["kitti"]["segments"]), _fmt(p["ate_rmse_m"], 3),
                  _fmt(p["ate_3d_rmse_m"], 3), _fmt(p["rpe"]["trans_rmse_m"], 4), _fmt(p["rpe"]["rot_rmse_deg"], 4),
                  style="bold")
    out_console.print(t)
    if json_out is not None:
        atomic_write_text(json_out, json_mod.dumps(report.to_dict(), indent=2) + "\n")
        out_console.print(f"report in [bold]{escape(str(json_out))}[/]")


@experiment_app.command("kitti")
@_fail_cleanly
def experiment_kitti(
    root: Path = typer.Option(..., "--root", "-r", help="KITTI root (sequences/NN/image_0, poses/NN.txt)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="results folder [default: results/kitti_<time>]"),
    sequences: Optional[str] = typer.Option(None, "--sequences", "-s",
                                            help="e.g. 00,07 [default: every sequence with images and poses]"),
    lut_sizes: str = typer.Option("16,32,64,128,256,512", "--lut-sizes",
                                  help="LUT sizes K = 2^alpha of the ablation, or none"),
    ablation_population: str = typer.Option(
        "linked", "--ablation-population", help="linked (population = K, as the paper) or a fixed population"),
    baselines: str = typer.Option("orb_vo,ecc_bev,phase_bev", "--baselines",
                                  help="baselines run on the same frames, or none"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", "-n", min=1, help="use only the first N frames"),
    device: Optional[str] = typer.Option(None, "--device",
                                         help="auto | cpu | cuda | cuda:N for egoga (overrides the config)"),
    segments: Optional[str] = typer.Option(
        None, "--segments", help="KITTI segment lengths [m] [default: the devkit's 100-800 m when the longest path is "
        "at least 200 m, else 10-50 m]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML or JSON config file"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
) -> None:
    """Table 2 (egoga per sequence, leave-one-out LUT), Table 3 (baselines), trajectory and error plots,
    the LUT-size ablation: one results folder."""
    from egoga import config as config_mod
    from egoga.experiments.kitti import run_kitti_experiment

    pop = ablation_population.strip().lower()
    if pop != "linked":
        try:
            pop = int(pop)
        except ValueError:
            raise typer.BadParameter("--ablation-population is 'linked' or an integer") from None
    if out is None:
        out = Path("results") / f"kitti_{time.strftime('%Y%m%d-%H%M%S')}"
    res = run_kitti_experiment(
        root, out, sequences=_parse_list(sequences, "--sequences", str) or None,
        lut_sizes=_parse_list(lut_sizes, "--lut-sizes", int) or (), ablation_population=pop,
        baselines=_parse_list(baselines, "--baselines", str) or (), max_frames=max_frames, device=device,
        segments=_parse_list(segments, "--segments"), config=config_mod.load_config(config),
        progress=progress and sys.stderr.isatty())
    t = Table(title=escape(f"KITTI {', '.join(res.sequences)}: {res.metric}"))
    for col in ["method"] + [f"{s} t_err / r_err" for s in res.sequences] + ["all t_err [%]", "all r_err",
                                                                            "all planar ATE [m]", "pairs/s"]:
        t.add_column(escape(col), justify="left" if col == "method" else "right")
    for m in res.methods:
        rep, runs = res.reports[m], res.runs[m]
        by = {s.name: s for s in rep.sequences}
        pairs = sum(r.pairs for r in runs.values())
        secs = sum(r.seconds for r in runs.values())
        p = rep.pooled["kitti"]
        t.add_row(escape(m), *[f"{_fmt(by[s].kitti['t_err_pct'])} / {_fmt(by[s].kitti['r_err_deg_per_100m'])}"
                               for s in res.sequences],
                  _fmt(p["t_err_pct"]), _fmt(p["r_err_deg_per_100m"]), _fmt(rep.pooled["ate_rmse_m"]),
                  _fmt(pairs / secs if secs > 0 else None, 1))
    out_console.print(t)
    if res.ablation:
        a = Table(title="LUT-size ablation (pooled)")
        for col in ("K", "population", "t_err [%]", "r_err [deg/100 m]", "pairs/s"):
            a.add_column(escape(col), justify="right")
        for row in res.ablation:
            k = row.report.pooled["kitti"]
            a.add_row(str(row.lut_size), str(row.population), _fmt(k["t_err_pct"]), _fmt(k["r_err_deg_per_100m"]),
                      _fmt(row.pairs_per_s, 1))
        out_console.print(a)
    tables = "table2.md, table3.md" + (", lut_ablation.md" if res.ablation else "")
    out_console.print(f"results in [bold]{escape(str(out))}[/] ({tables}, plots)")

# -- end evaluation and KITTI experiment -----------------------------------------------------------

# -- indoor suite (egoga synth indoor, egoga experiment indoor) -----------------------------------

def _indoor_suite(sequences: Optional[str], frames: Optional[int], quick: bool):
    """The --sequences / --frames / --quick choice as a list of indoor sequence specs."""
    from egoga.experiments.indoor import resolve_suite

    text = (sequences or "").strip()
    if text.isdigit():
        return resolve_suite(n_sequences=int(text), frames=frames, quick=quick)
    names = [v.strip() for v in text.split(",") if v.strip()]
    return resolve_suite(names or None, frames=frames, quick=quick)


_INDOOR_SEQUENCES_HELP = ("N (the first N of the default suite) or names <motion>[-<texture>][-<seed>], e.g. "
                          "loop,square-brick-3 [default: the 24-sequence suite]")


@synth_app.command("indoor")
@_fail_cleanly
def synth_indoor(
    out: Path = typer.Option(..., "--out", "-o", help="folder to write: one folder dataset per sequence"),
    sequences: Optional[str] = typer.Option(None, "--sequences", "-s", help=_INDOOR_SEQUENCES_HELP),
    frames: Optional[int] = typer.Option(None, "--frames", help="frames per sequence [default: each motion's]"),
    quick: bool = typer.Option(False, "--quick", help="the CI-sized suite (4 short sequences)"),
    noise: float = typer.Option(1.0, "--noise", help="sensor noise [grey levels]"),
    force: bool = typer.Option(False, "--force", help="replace OUT when it exists"),
) -> None:
    """Render indoor sequences (a downward camera over a textured floor moving in x, y and yaw) as
    folder datasets: PNG frames, calib.txt, times.txt, poses.txt, lut.csv, config.json.

    Run one with: egoga run --dataset folder --root OUT/SEQ --lut OUT/SEQ/lut.csv --config OUT/config.json
    """
    from egoga.datasets.indoor import write_indoor_suite

    specs = _indoor_suite(sequences, frames, quick)
    infos = write_indoor_suite(out, specs, overwrite=force, noise=noise)
    t = Table(title=escape(f"indoor suite: {len(infos)} sequences"))
    for col in ("sequence", "motion", "texture", "frames", "closed"):
        t.add_column(col, justify="right" if col == "frames" else "left")
    for i in infos:
        t.add_row(escape(i["sequence"]), i["motion"], i["texture"], str(i["frames"]), "yes" if i["closed"] else "")
    out_console.print(t)
    out_console.print(f"wrote [bold]{escape(str(out))}[/]; run a sequence with "
                      f"egoga run --dataset folder --root {escape(str(out))}/SEQ --lut {escape(str(out))}/SEQ/lut.csv "
                      f"--config {escape(str(out))}/config.json", soft_wrap=True)


@experiment_app.command("indoor")
@_fail_cleanly
def experiment_indoor(
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="results folder [default: results/indoor_<time>]"),
    sequences: Optional[str] = typer.Option(None, "--sequences", "-s", help=_INDOOR_SEQUENCES_HELP),
    frames: Optional[int] = typer.Option(None, "--frames", help="frames per sequence [default: each motion's]"),
    quick: bool = typer.Option(False, "--quick", help="the CI-sized suite (4 short sequences, 84 pairs)"),
    device: str = typer.Option("cpu", "--device", help="auto | cpu | cuda | cuda:N"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="config file merged over the indoor settings"),
    noise: float = typer.Option(1.0, "--noise", help="sensor noise [grey levels]"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
) -> None:
    """The indoor suite (the paper's Fig. 5 analog): per-sequence errors, the loop-closure gap and a
    plot of the loops, in one results folder (indoor.md/.csv, loops.png, summary.json)."""
    from egoga.experiments.indoor import run_indoor_experiment

    specs = _indoor_suite(sequences, frames, quick)
    if out is None:
        out = Path("results") / f"indoor_{time.strftime('%Y%m%d-%H%M%S')}"
    res = run_indoor_experiment(out, specs, device=device, config=config, noise=noise,
                                progress=progress and sys.stderr.isatty())

    def f(v, digits=2):
        return "-" if v is None else f"{v:.{digits}f}"

    t = Table(title=escape(f"indoor suite: {len(res.rows)} sequences, {res.summary['pairs']} pairs"))
    for col in ("sequence", "frames", "path [m]", "dx [mm]", "dy [mm]", "yaw [deg]", "end [mm]", "drift [%]"):
        t.add_column(escape(col), justify="left" if col == "sequence" else "right")
    for r in res.rows:
        t.add_row(escape(r["sequence"] + (" (closed)" if r["closed"] else "")), str(r["frames"]), f(r["path_m"]),
                  f(r["dx_mean_abs_mm"], 3), f(r["dy_mean_abs_mm"], 3), f(r["yaw_mean_abs_deg"], 3),
                  f(r["end_error_mm"], 1), f(r["drift_pct"]))
    out_console.print(t)
    loops = res.summary["loops"]
    if loops["sequences"]:
        out_console.print(f"loop-closure gap: median {f(loops['gap_pct_median'])} %, max {f(loops['gap_pct_max'])} % "
                          f"of the path over {loops['sequences']} closed loops")
    out_console.print(f"results in [bold]{escape(str(out))}[/] (indoor.md, indoor.csv, loops.png, summary.json)")

# -- end indoor suite ------------------------------------------------------------------------------

# -- robustness (egoga experiment robustness) -------------------------------------------------------

@experiment_app.command("robustness")
@_fail_cleanly
def experiment_robustness(
    dataset: str = typer.Option("synthetic", "--dataset", "-d", help="kitti | folder | synthetic | indoor | replay"),
    root: Optional[Path] = typer.Option(None, "--root", "-r", help="dataset root"),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="sequence id, e.g. 06"),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="result folder [default: results/robustness_<seq>_<time>]"),
    levels: Optional[str] = typer.Option(
        None, "--levels", help="e.g. 'noise=5,10;blur=4,8' (noise, blur, occluders, gain, offset, drop, "
                               "speedup, washout: frames of every 20) [default: three levels of each, two of "
                               "speedup]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML or JSON base config file"),
    device: Optional[str] = typer.Option(None, "--device", help="auto | cpu | cuda | cuda:N (overrides the config)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", "-n", min=1, help="use only the first N frames"),
    seed: int = typer.Option(0, "--seed", help="seed of the disturbances"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
) -> None:
    """Error of each disturbance (noise, blur, occluders, gain, offset, dropped frames, a faster vehicle,
    washed-out frames) relative to the clean run, as one table: robustness.md, robustness.csv, summary.json."""
    from egoga import config as config_mod
    from egoga.experiments import robustness

    cfg = config_mod.load_config(config)
    parsed = robustness.parse_levels(levels) if levels is not None else None
    if out is None:
        out = Path("results") / f"robustness_{sequence or dataset}_{time.strftime('%Y%m%d-%H%M%S')}"
    res = robustness.run_robustness_experiment(dataset, root=root, sequence=sequence, out=out, levels=parsed,
                                               device=device, max_frames=max_frames, config=cfg, seed=seed,
                                               progress=progress and sys.stderr.isatty())
    t = Table(title=escape(f"egoga robustness - {res.summary['dataset']} {res.summary['sequence']}"))
    for col in ("disturbance", "level", "dx [m]", "yaw [deg]", "t_err [%]", "planar ATE [m]", "flagged",
                "x t_err", "x ATE"):
        t.add_column(escape(col), justify="left" if col == "disturbance" else "right")
    for r in res.rows:
        t.add_row(r["disturbance"], "-" if r["level"] is None else f"{r['level']:g}",
                  *(robustness._fmt(r[k], d) for k, d in (("dx_mean_abs_m", 4), ("dtheta_mean_abs_deg", 4),
                                                          ("t_err_pct", 2), ("ate_rmse_m", 3))),
                  str(r["flagged_pairs"]), robustness._fmt(r["ratio_t_err"], 2), robustness._fmt(r["ratio_ate"], 2))
    out_console.print(t)
    out_console.print(f"results in [bold]{escape(str(out))}[/]")


# -- end robustness --------------------------------------------------------------------------------


@app.command()
def info() -> None:
    """Version and compute backends."""
    import egoga

    out_console.print(f"egoga {egoga.__version__}")
    out_console.print(f"built with CUDA: {egoga.built_with_cuda()}")
    out_console.print(f"CUDA device usable: {egoga.has_cuda()}")
    out_console.print(f"CUDA devices visible: {egoga.cuda_device_count()}")


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
