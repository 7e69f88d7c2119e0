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


def _band(ax, x: np.ndarray, runs: np.ndarray, label: str):
    mean, std = runs.mean(axis=0), runs.std(axis=0)
    (line,) = ax.plot(x, mean, lw=1.5, label=f"{label} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
    if len(runs) > 1:
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.25, lw=0)


def plot_learning_curves(
    returns: dict[str, np.ndarray],
    path: str | Path,
    title: str = "",
    *,
    test_costs: dict[str, np.ndarray] | None = None,
    test_episodes: np.ndarray | None = None,
    yardstick: tuple[str, float] | None = None,
) -> Path:
    """Learning curves, mean over seeds with a ±1 std band, one line per name.

    Left: the training episode return (``returns[name]`` is (seeds, episodes), smoothed by a
    10-episode moving average per seed; it includes exploration). Right, when ``test_costs`` is
    given: the greedy policy's test tracking cost Σ‖e‖² at ``test_episodes`` ((seeds, evals) per
    name), with ``yardstick`` (label, cost) as a dashed line.
    """
    plt = _pyplot()
    panels = 2 if test_costs else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 4), squeeze=False)
    ax = axes[0, 0]
    for name, values in returns.items():
        runs = np.atleast_2d(np.asarray(values, float))
        width = min(10, runs.shape[1])
        kernel = np.ones(width) / width
        smooth = np.array([np.convolve(r, kernel, mode="valid") for r in runs])
        _band(ax, np.arange(width, runs.shape[1] + 1), smooth, name)
    ax.set_xlabel("episode")
    ax.set_ylabel("training return" + (f" ({width}-episode moving average)" if width > 1 else ""))
    ax.set_yscale("symlog", linthresh=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if test_costs:
        ax = axes[0, 1]
        for name, values in test_costs.items():
            _band(ax, np.asarray(test_episodes), np.atleast_2d(np.asarray(values, float)), name)
        if yardstick is not None:
            ax.axhline(yardstick[1], color="k", ls="--", lw=1, label=yardstick[0])
        ax.set_xlabel("episode")
        ax.set_ylabel("greedy test tracking cost Σ‖e‖²")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
