"""Figures, written to files with a headless backend."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from mpcq.common.io import atomic_path

__all__ = [
    "Run",
    "plot_directions",
    "plot_emulation",
    "plot_first_layer",
    "plot_learning_curves",
    "plot_partition",
    "plot_two_step_pairs",
    "pyplot",
    "save_figure",
    "two_step_example",
]


class Run(Protocol):
    """What a figure of closed loops reads from each run (a :class:`mpcq.loop.rollout.Trajectory`)."""

    x_ref: np.ndarray
    x_qs: np.ndarray
    errors: np.ndarray


def pyplot():
    """matplotlib's pyplot on the headless Agg backend (imported here, on the first figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` atomically (format from the suffix) and close it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", dpi=150, bbox_inches="tight")
    pyplot().close(fig)
    return path


def plot_emulation(trajectories: Sequence[Run], path: str | Path, title: str = "") -> Path:
    """The paper's Fig. 2(a): LTI trajectories (blue) and quantised trajectories (red). Above 2-D,
    the emulation error ‖x_qs − x_ref‖ of each run over time (log) beside the same picture in the
    first two coordinates."""
    plt = pyplot()
    if trajectories[0].x_qs.shape[1] > 2:
        fig, (ex, ax) = plt.subplots(1, 2, figsize=(11, 4.8))
        for traj in trajectories:  # from step 1: the runs start with no error
            norms = np.linalg.norm(traj.errors[1:], axis=1)
            ex.semilogy(np.arange(1, len(norms) + 1), np.maximum(norms, 1e-12), lw=1.0)
        ex.set_xlabel("step k")
        ex.set_ylabel("‖x_qs − x_ref‖")
        ex.grid(alpha=0.3, which="both")
        ex.set_title(f"emulation error, {len(trajectories)} unit-sphere starts", fontsize=10)
    else:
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
    if len(runs) > 1:  # the band stops at the best run, so it stays drawable on a log axis
        lower = np.maximum(mean - std, runs.min(axis=0))
        ax.fill_between(x, lower, mean + std, color=line.get_color(), alpha=0.25, lw=0)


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
    plt = pyplot()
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


def _arrows(ax, directions: np.ndarray, color: str, label: str, width: float = 0.004) -> None:
    moving = np.any(np.abs(directions) > 1e-12, axis=1)
    d = directions[moving]
    ax.quiver(
        np.zeros(len(d)), np.zeros(len(d)), d[:, 0], d[:, 1],
        angles="xy", scale_units="xy", scale=1, color=color, width=width, label=label,
    )  # fmt: skip


def _direction_plane(fig, ax, lim: float, title: str, path: str | Path, *, grid: bool) -> Path:
    """Finish and save a square plot of the direction plane ``(d_1, d_2)``."""
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    if grid:
        ax.grid(alpha=0.3)
    ax.set_xlabel("$d_1$")
    ax.set_ylabel("$d_2$")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def plot_directions(
    directions: np.ndarray, path: str | Path, *, mapped: np.ndarray | None = None, title: str = ""
) -> Path:
    """The direction alphabet as arrows from the origin (the paper's Fig. 1(a)); with ``mapped``,
    a second alphabet in red over the first in black (Fig. 5(a))."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 5))
    _arrows(ax, np.asarray(directions), "k", "directions Bd u")
    extent = np.abs(directions).max()
    if mapped is not None:
        _arrows(ax, np.asarray(mapped), "tab:red", "new directions", width=0.003)
        extent = max(extent, np.abs(mapped).max())
    ax.plot(0, 0, "ko", ms=3)
    lim = 1.15 * extent
    return _direction_plane(fig, ax, lim, title, path, grid=True)


def plot_partition(directions: np.ndarray, path: str | Path, title: str = "") -> Path:
    """The mapping figure: the plane split into the cells of the nearest non-zero direction.

    Black arrows are the directions, red lines the cell boundaries (the Voronoi diagram of the
    non-zero directions).
    """
    from scipy.spatial import Voronoi, voronoi_plot_2d

    plt = pyplot()
    dirs = np.asarray(directions)
    moving = dirs[np.any(np.abs(dirs) > 1e-12, axis=1)]
    fig, ax = plt.subplots(figsize=(5, 5))
    voronoi_plot_2d(Voronoi(moving), ax=ax, show_points=False, show_vertices=False, line_colors="tab:red")
    _arrows(ax, dirs, "k", "non-zero directions")
    lim = 1.4 * np.abs(moving).max()
    return _direction_plane(fig, ax, lim, title, path, grid=False)


def two_step_example(
    directions: np.ndarray, Phi: np.ndarray, starts: np.ndarray, offsets: np.ndarray
) -> dict:
    """A start where the greedy pair (each step nearest the LTI step) loses to the best pair.

    Over the starts ``x`` (with the quantised state at ``x + offset``), pick the one where the best
    two-step pair (least summed squared distance to ``Φx, Φ²x``) beats the greedy pair by the
    largest margin with a different first step. On an unbounded lattice of directions greedy is
    optimal (the second step's best residual does not depend on the first), so such starts are
    where the bounded alphabet saturates: large LTI steps, with an initial error.
    """
    best = None
    for x, offset in zip(starts, offsets, strict=True):
        targets = (Phi @ x, Phi @ Phi @ x)
        first = x + offset + directions
        d1 = np.sum((first - targets[0]) ** 2, axis=1)
        g1 = int(np.argmin(d1))
        g2 = int(np.argmin(np.sum((first[g1] + directions - targets[1]) ** 2, axis=1)))
        pair = d1[:, None] + np.sum((first[:, None, :] + directions[None, :, :] - targets[1]) ** 2, axis=2)
        b1, b2 = np.unravel_index(int(np.argmin(pair)), pair.shape)
        gain = float(pair[g1, g2] - pair[b1, b2])
        if b1 != g1 and gain > 1e-12 and (best is None or gain > best["gain"]):
            best = dict(x=x, x_qs=x + offset, greedy=(g1, g2), best=(int(b1), int(b2)), gain=gain)
    return best


def plot_two_step_pairs(H: np.ndarray, Phi: np.ndarray, directions: np.ndarray, path: str | Path) -> Path:
    """The paper's Fig. 1(b): greedy (red) vs best (blue) two-step pairs against the LTI flow."""
    plt = pyplot()
    rng = np.random.default_rng(0)
    ex = two_step_example(
        directions, Phi, rng.uniform(-3, 3, (4000, 2)), rng.normal(scale=0.05, size=(4000, 2))
    )
    if ex is None:
        raise ValueError("no start where the greedy pair loses was found for this alphabet")
    x, x_qs = ex["x"], ex["x_qs"]
    lti = np.array([x, Phi @ x, Phi @ Phi @ x])
    pairs = {
        name: np.array([x_qs, x_qs + directions[i], x_qs + directions[i] + directions[j]])
        for name, (i, j) in (("greedy pair", ex["greedy"]), ("best pair", ex["best"]))
    }
    every = np.vstack([lti, *pairs.values()])
    centre = (every.max(axis=0) + every.min(axis=0)) / 2
    span = 0.75 * np.max(every.max(axis=0) - every.min(axis=0))
    fig, ax = plt.subplots(figsize=(5, 5))
    g = np.linspace(-span, span, 25)
    X, Y = np.meshgrid(centre[0] + g, centre[1] + g)
    U, V = np.einsum("ij,jab->iab", H, np.stack([X, Y]))
    ax.streamplot(X, Y, U, V, color="0.75", density=0.8, linewidth=0.8)
    ax.plot(*lti.T, "k-o", ms=3, lw=1.6, label="LTI steps x(k), x(k+1), x(k+2)")
    for (name, steps), color in zip(pairs.items(), ("tab:red", "tab:blue"), strict=True):
        ax.plot(*steps.T, "-o", color=color, ms=3, lw=1.4, label=name)
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title(f"two steps: the best pair has {ex['gain']:.2e} less squared error", fontsize=9)
    return save_figure(fig, path)


def plot_first_layer(before: np.ndarray, after: np.ndarray, path: str | Path) -> Path:
    """The parameter transformation of Theorem 1 (the paper's Q-network figure): first-layer
    weights of the source network and of the target network that absorbed ``diag(O⁻¹, O⁻¹)``."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 4), sharey=True)
    lim = max(np.abs(before).max(), np.abs(after).max())
    for ax, W, name in (
        (axes[0], before, "source $W_1$"),
        (axes[1], after, "target $W_1$ diag($O^{-1}$, $O^{-1}$)"),
    ):
        im = ax.imshow(W[:40], aspect="auto", cmap="coolwarm", vmin=-lim, vmax=lim)
        ax.set_xticks(range(W.shape[1]), ["$e_1$", "$e_2$", "$x_1$", "$x_2$"][: W.shape[1]])
        ax.set_title(name, fontsize=9)
    axes[0].set_ylabel("hidden unit (first 40)")
    fig.colorbar(im, ax=axes, shrink=0.8)
    return save_figure(fig, path)
