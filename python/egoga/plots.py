"""Plots of a run (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_trajectory(path: str | Path, est: np.ndarray, gt: np.ndarray | None = None, title: str = "") -> None:
    """Top view of the estimated (and ground-truth) trajectory, x forward / y left of frame 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    if gt is not None:
        ax.plot(-gt[:, 1], gt[:, 0], "-", color="tab:blue", lw=2, label="ground truth")
    ax.plot(-est[:, 1], est[:, 0], "-", color="tab:green", lw=1.5, label="egoga")
    ax.plot([-est[0, 1]], [est[0, 0]], "ko", ms=4)
    ax.set_xlabel("right [m]")
    ax.set_ylabel("forward [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
    plt.close(fig)
