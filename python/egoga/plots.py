"""Plots of runs and experiments (matplotlib, Agg backend: no display needed). PNG files.

* :func:`plot_trajectory`: top view of one or several estimates against ground truth, in metres,
  equal aspect, in the frame of vehicle 0 (forward up, right to the right).
* :func:`plot_error_vs_length`: the KITTI devkit's error plots, t_err and r_err against segment length.
* :func:`plot_lut_ablation`: accuracy and speed against the LUT size.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from egoga.errors import ConfigError

__all__ = ["plot_error_vs_length", "plot_lut_ablation", "plot_trajectory"]

#: Line colours: ground truth, then estimates in order (egoga first).
GT_COLOR = "black"
COLORS = ("tab:green", "tab:orange", "tab:blue", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _poses(name: str, p) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ConfigError(f"plot: {name} must be planar poses of shape (N, 3), N >= 1, got {a.shape}")
    return a


def _save(fig, path: str | Path) -> None:
    plt = _pyplot()
    fig.tight_layout()
    fig.savefig(str(path), format="png")
    plt.close(fig)


def plot_trajectory(path: str | Path, est: np.ndarray | Mapping[str, np.ndarray], gt: np.ndarray | None = None,
                    title: str = "") -> None:
    """Top view of estimated (and ground-truth) planar poses (N, 3), x forward / y left of frame 0.

    ``est`` is one trajectory (labelled "egoga") or a mapping label -> trajectory, drawn in order.
    The plot's horizontal axis is "right [m]" (-y), the vertical "forward [m]" (x), equal aspect.
    """
    plt = _pyplot()
    ests = {"egoga": est} if not isinstance(est, Mapping) else dict(est)
    if not ests:
        raise ConfigError("plot_trajectory: no trajectory to draw")
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    if gt is not None:
        g = _poses("gt", gt)
        ax.plot(-g[:, 1], g[:, 0], "-", color=GT_COLOR, lw=2.2, label="ground truth", zorder=3)
    for k, (label, p) in enumerate(ests.items()):
        e = _poses(label, p)
        ax.plot(-e[:, 1], e[:, 0], "-", color=COLORS[k % len(COLORS)], lw=1.5, label=label, zorder=4 + k)
        ax.plot([-e[-1, 1]], [e[-1, 0]], "o", color=COLORS[k % len(COLORS)], ms=4, zorder=4 + k)
    ax.plot([0.0], [0.0], "k^", ms=7, label="start", zorder=20)
    ax.set_xlabel("right [m]")
    ax.set_ylabel("forward [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    _save(fig, path)


def plot_error_vs_length(path: str | Path, per_method: Mapping[str, Mapping], title: str = "") -> None:
    """The devkit's error plots: mean t_err [%] and r_err [deg/100 m] per segment length [m].

    ``per_method`` maps a label to a ``per_length`` dict of :func:`egoga.metrics.kitti_segment_errors`
    (``{L: {"t_err_pct", "r_err_deg_per_100m", "segments"}}``); lengths without a segment are skipped.
    """
    plt = _pyplot()
    if not per_method:
        raise ConfigError("plot_error_vs_length: no method to draw")
    fig, (ax_t, ax_r) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110)
    drawn = 0
    for k, (label, per_length) in enumerate(per_method.items()):
        pts = sorted((float(L), v) for L, v in per_length.items() if v.get("segments"))
        if not pts:
            continue
        drawn += 1
        L = [p[0] for p in pts]
        style = dict(color=COLORS[k % len(COLORS)], marker="o", ms=4, lw=1.5, label=label)
        ax_t.plot(L, [p[1]["t_err_pct"] for p in pts], **style)
        ax_r.plot(L, [p[1]["r_err_deg_per_100m"] for p in pts], **style)
    ax_t.set_xlabel("path length (segment) [m]")
    ax_t.set_ylabel("translation error t_err [%]")
    ax_r.set_xlabel("path length (segment) [m]")
    ax_r.set_ylabel("rotation error r_err [deg/100 m]")
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
        if drawn:
            ax.legend(loc="best", fontsize=8)
        else:  # e.g. a path shorter than the shortest segment
            ax.text(0.5, 0.5, "no segment of these lengths fits the path", ha="center", va="center",
                    transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_lut_ablation(path: str | Path, sizes: Sequence[int], t_err_pct: Sequence[float],
                      r_err: Sequence[float], pairs_per_s: Sequence[float], title: str = "") -> None:
    """Accuracy (t_err, r_err) and speed (pairs/s) against the LUT size K (log2 axis).

    NaN values (no segment of the lengths fits the path, no time measured) are left out; a panel with
    none left says so, as :func:`plot_error_vs_length` does."""
    plt = _pyplot()
    n = len(sizes)
    if n == 0 or not (len(t_err_pct) == len(r_err) == len(pairs_per_s) == n):
        raise ConfigError("plot_lut_ablation: sizes, errors and speeds must be equally long and non-empty")
    k = np.asarray(sizes, dtype=float)
    fig, (ax_a, ax_s) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110)
    panels = ((ax_a, "error", "no segment of these lengths fits the path",
               ((t_err_pct, "o-", "tab:green", "t_err [%]"), (r_err, "s--", "tab:purple", "r_err [deg/100 m]"))),
              (ax_s, "speed [pairs/s]", "no time measured", ((pairs_per_s, "o-", "tab:blue", "pairs/s"),)))
    for ax, ylabel, empty, lines in panels:
        drawn = 0
        for values, fmt, color, label in lines:
            v = np.asarray(values, dtype=float)
            ok = np.isfinite(v)
            if ok.any():
                drawn += 1
                ax.plot(k[ok], v[ok], fmt, color=color, label=label)
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        # the sizes' own range: a panel without data would keep (0, 1), which a log axis cannot show
        ax.set_xscale("log", base=2)
        ax.set_xlim(k.min() / 1.4, k.max() * 1.4)
        ax.set_xticks(list(sizes))
        ax.set_xticklabels([str(int(s)) for s in sizes])
        ax.set_xlabel("LUT size K (= 2^alpha)")
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(loc="best", fontsize=8)
        else:
            ax.text(0.5, 0.5, empty, ha="center", va="center", transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    _save(fig, path)
