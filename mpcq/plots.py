"""Figures, written to files with a headless backend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mpcq.io import atomic_path

if TYPE_CHECKING:
    from mpcq.simulate import Trajectory


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` atomically (format from the suffix) and close it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", dpi=150, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def plot_emulation(trajectories: Sequence[Trajectory], path: str | Path, title: str = "") -> Path:
    """The paper's Fig. 2(a): LTI trajectories (blue) and quantised trajectories (red)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for i, traj in enumerate(trajectories):
        ax.plot(*traj.x_ref[:, :2].T, color="tab:blue", lw=1.4, label="LTI system" if i == 0 else None)
        ax.plot(
            *traj.x_qs[:, :2].T,
            color="tab:red",
            lw=1.0,
            marker=".",
            ms=2.5,
            label="quantised system" if i == 0 else None,
        )
        ax.plot(*traj.x_ref[0, :2], "ko", ms=3)
    theta = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(theta), np.sin(theta), color="0.8", lw=0.8, ls="--", zorder=0)
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)
