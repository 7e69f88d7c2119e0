"""``mpcq simulate``'s report: a controller's closed loops from unit-circle starts (Fig. 2(a) of the
paper), unit-sphere ones above 2-D, as a table, a Parquet/CSV trajectory file and a figure."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.common.plots import plot_emulation
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.loop.dropout import as_dropout
from mpcq.loop.protocol import start_points
from mpcq.loop.rollout import Trajectory, simulate
from mpcq.solvers.status import OPTIMAL, POLICY, TIME_LIMIT

__all__ = ["SimulationReport", "check_format", "simulate_unit_circle", "trajectory_frame"]


def trajectory_frame(trajectories: list[Trajectory]):
    """Trajectories as a pandas DataFrame: one row per step, vectors as flat ``name_i`` columns."""
    import pandas as pd

    frames = []
    for tid, traj in enumerate(trajectories):
        steps = len(traj.labels)
        cols: dict[str, Any] = {"trajectory": np.full(steps + 1, tid), "step": np.arange(steps + 1)}
        for name, arr in (("x_ref", traj.x_ref), ("x_qs", traj.x_qs), ("e", traj.errors)):
            for i in range(arr.shape[1]):
                cols[f"{name}_{i}"] = arr[:, i]
        # the move taken *from* step k; the final state has none
        cols["label"] = np.append(traj.labels, -1)
        for i in range(traj.patterns.shape[1]):
            cols[f"pattern_{i}"] = np.append(traj.patterns[:, i], 0).astype(np.int8)
        if traj.masks is not None:
            for i in range(traj.masks.shape[1]):
                cols[f"mask_{i}"] = np.append(traj.masks[:, i], True)
        cols["status"] = traj.status + [""]
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def check_format(fmt: str) -> None:
    """Trajectories are written as ``parquet`` or ``csv``."""
    if fmt not in ("parquet", "csv"):
        raise MpcqInputError(f"`fmt` must be parquet or csv, got '{fmt}'")


@dataclass(frozen=True)
class SimulationReport:
    """``mpcq simulate``: a controller's closed loops from unit-circle starts (Fig. 2(a)), or
    unit-sphere ones above 2-D."""

    scenario: str
    title: str
    trajectories: list

    def rows(self) -> list[dict]:
        """Per start: the start, Σ‖e‖², max ‖e‖ and how many steps were not solved to optimality."""
        return [
            {
                "start": traj.x_ref[0].tolist(),
                "tracking_cost": traj.tracking_cost,
                "max_error": float(np.linalg.norm(traj.errors, axis=1).max()),
                # a learned policy's steps ("policy") are not solves
                "not_optimal": int(sum(s not in (OPTIMAL, POLICY) for s in traj.status)),
                "time_limit": int(sum(s == TIME_LIMIT for s in traj.status)),
            }
            for traj in self.trajectories
        ]

    def to_markdown(self) -> str:
        steps = len(self.trajectories[0].labels)
        lines = [
            f"Closed loop ({self.title}), {steps} steps from {len(self.trajectories)} points on the unit "
            + ("circle:" if self.trajectories[0].x_qs.shape[1] == 2 else "sphere:"),
            "",
            "| start | Σ‖e‖² | max ‖e‖ | not optimal |",
            "|---|---|---|---|",
        ]
        for row in self.rows():
            start = " ".join(f"{v:+.3f}" for v in row["start"])
            lines.append(
                f"| {start} | {row['tracking_cost']:.4f} | {row['max_error']:.4f} | {row['not_optimal']} |"
            )
        return "\n".join(lines) + "\n"

    def write(self, out: Any, fmt: str = "parquet") -> list:
        """``trajectories.<fmt>`` (parquet or csv) and ``emulation.png`` into ``out`` (above 2-D the
        figure shows the error norms over time and the first two coordinates)."""
        check_format(fmt)
        out = Path(out)
        frame = trajectory_frame(self.trajectories)
        data_path = out / f"trajectories.{fmt}"
        with atomic_path(data_path) as tmp:
            if fmt == "parquet":
                frame.to_parquet(tmp, index=False)
            else:
                frame.to_csv(tmp, index=False)
        return [data_path, plot_emulation(self.trajectories, out / "emulation.png", title=self.title)]


def simulate_unit_circle(
    scenario: Scenario | str,
    controller: PatternPolicy,
    *,
    points: int = 8,
    steps: int = 100,
    dropout: Any = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationReport:
    """``controller`` (an MPC or a policy) in closed loop from ``points`` starts evenly on the unit
    circle (2-D; seeded on the unit sphere above, :func:`start_points` with ``seed``); start ``i``
    draws its dropout from ``seed + i``. ``progress(done, total)`` after each start."""
    sc = load_scenario(scenario)
    if points < 1:
        raise MpcqInputError(f"`points` must be >= 1, got {points}")
    if sc.tracking:
        raise MpcqInputError(
            f"scenario '{sc.name}' tracks an output reference: run mpcq.simulate(..., reference=...) "
            "from Python, or `mpcq simulate --scenario npc-drive` for the drive"
        )
    drop = as_dropout(dropout)
    trajs = []
    for i, x0 in enumerate(start_points(points, sc.n, seed)):
        trajs.append(simulate(sc, controller, x0, steps, dropout=drop, seed=seed + i))
        if progress is not None:
            progress(i + 1, points)
    extra = f", dropout {drop.count or drop.p}" if drop.active else ""
    return SimulationReport(sc.name, f"{sc.name}: {controller.description}{extra}", trajs)
