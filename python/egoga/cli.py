"""The ``egoga`` command line: ``egoga run``, ``lut build``, ``eval``, ``experiment``, ``synth``, ``info``.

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

app = typer.Typer(add_completion=False, no_args_is_help=False, rich_markup_mode="rich",
                  help="egoga: planar ego-motion from camera frames by genetic search on a bird's-eye view.")
lut_app = typer.Typer(add_completion=False, help="Build and inspect motion lookup tables (Algorithm 1).")
app.add_typer(lut_app, name="lut")
experiment_app = typer.Typer(add_completion=False,
                             help="Reproduce the paper's experiments: KITTI tables and plots, indoor suite, robustness.")
app.add_typer(experiment_app, name="experiment")
synth_app = typer.Typer(add_completion=False, help="Generate synthetic datasets with exact ground truth.")
app.add_typer(synth_app, name="synth")
console = Console(stderr=True)
out_console = Console(width=None if sys.stdout.isatty() else 110)


def _fail_cleanly(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = fn(*args, **kwargs)
            for w in caught:
                console.print(f"[yellow]warning:[/] {escape(str(w.message))}", soft_wrap=True,
                              highlight=False)
            return result
        except EgogaError as e:
            console.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True, highlight=False)
            raise typer.Exit(code=2) from None

    return wrapper


@app.command()
@_fail_cleanly
def run(
    dataset: str = typer.Option("synthetic", "--dataset", "-d", help="kitti | folder | synthetic"),
    root: Optional[Path] = typer.Option(None, "--root", "-r", help="dataset root (kitti: holds sequences/, poses/)"),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="sequence id, e.g. 06"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="result folder [default: results/<seq>_<time>]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML or JSON config file"),
    device: Optional[str] = typer.Option(None, "--device", help="auto | cpu | cuda (overrides the config)"),
    lut: Optional[Path] = typer.Option(None, "--lut", help="LUT file (default: built leave-one-out)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", "-n", help="use only the first N frames"),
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
        overrides["lut"] = {"path": str(lut)}
    cfg = config_mod.load_config(config, overrides)
    lengths = None
    if segments:
        try:
            lengths = [float(v) for v in segments.split(",") if v.strip()]
        except ValueError:
            raise typer.BadParameter("--segments takes comma-separated lengths in metres") from None
    ds = open_dataset(dataset, root=root, sequence=sequence, max_frames=max_frames)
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
    alpha: int = typer.Option(6, "--alpha", "-a", help="K = 2^alpha representatives"),
    height: float = typer.Option(1.65, "--camera-height", help="camera height above the road [m]"),
    pitch: Optional[float] = typer.Option(
        None, "--pitch", help="camera pitch, positive down [rad] [default: estimated from the poses, as egoga run]"),
    seed: int = typer.Option(0, "--seed", help="k-means seed"),
) -> None:
    """Cluster the ground-truth motions of ROOT/poses into a LUT (leave-one-out with --exclude)."""
    from egoga import config as config_mod
    from egoga import lut as lut_mod
    from egoga.datasets.base import CameraSpec

    if pitch is None:  # the same mounting as `egoga run --dataset kitti` uses
        from egoga.datasets.kitti import estimate_pitch

        pitch = estimate_pitch(root / "poses", exclude)
    spec = CameraSpec(width=2, height_px=2, fx=1, fy=1, cx=0, cy=0, height=height, pitch=pitch)
    T_vc = config_mod.T_vehicle_camera(spec)
    table = lut_mod.build_lut_from_kitti(root, exclude, 1 << alpha, T_vc, seed=seed)
    table.save(out)
    out_console.print(f"wrote {len(table.motions)} representatives from {len(table.source)} pose files to {out}")


# -- evaluation and KITTI experiment (egoga eval, egoga experiment kitti) ---------------------------

# -- end evaluation and KITTI experiment -----------------------------------------------------------

# -- indoor suite (egoga synth indoor, egoga experiment indoor) -----------------------------------

# -- end indoor suite ------------------------------------------------------------------------------

# -- robustness (egoga experiment robustness) -------------------------------------------------------

@experiment_app.command("robustness")
@_fail_cleanly
def experiment_robustness(
    dataset: str = typer.Option("synthetic", "--dataset", "-d", help="kitti | folder | synthetic"),
    root: Optional[Path] = typer.Option(None, "--root", "-r", help="dataset root"),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="sequence id, e.g. 06"),
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="result folder [default: results/robustness_<seq>_<time>]"),
    levels: Optional[str] = typer.Option(
        None, "--levels", help="e.g. 'noise=5,10;blur=4,8' (noise, blur, occluders, gain, offset, drop) "
                               "[default: three levels of each]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML or JSON base config file"),
    device: Optional[str] = typer.Option(None, "--device", help="auto | cpu | cuda (overrides the config)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", "-n", help="use only the first N frames"),
    seed: int = typer.Option(0, "--seed", help="seed of the disturbances"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
) -> None:
    """Error of each disturbance (noise, blur, occluders, gain, offset, dropped frames) relative to the clean
    run, as one table: robustness.md, robustness.csv, summary.json."""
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
    for col in ("disturbance", "level", "dx [m]", "yaw [deg]", "t_err [%]", "ATE [m]", "flagged", "x t_err",
                "x ATE"):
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


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
