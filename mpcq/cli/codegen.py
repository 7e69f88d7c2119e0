"""``mpcq codegen``: dependency-free C99 of the exact branch and bound (docs/design.md §6)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpcq.cli.common import HorizonOpt, ScenarioOpt, console
from mpcq.deploy.codegen import generate_c

__all__ = ["codegen", "register"]


def register(app: typer.Typer) -> None:
    app.command()(codegen)


def codegen(
    out: Annotated[Path, typer.Option("--out", help="Folder for mpcq_solver.h, mpcq_solver.c, README.md.")],
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    node_budget: Annotated[
        int | None,
        typer.Option(
            "--node-budget",
            help="Search nodes per solve, then the best sequence found with status 1 (hard real time).",
        ),
    ] = None,
    time_varying: Annotated[
        bool,
        typer.Option(
            "--time-varying",
            help="Add mpcq_solve_moving: each solve's Ad, Bd, w are arguments (pattern-labelled scenarios).",
        ),
    ] = False,
) -> None:
    """Generate C99 of the exact MPC for one scenario and horizon (libm only, no allocation).

    --time-varying adds mpcq_solve_moving, whose model (each stage's Ad, Bd, w) is an argument of the
    solve, for plants whose model moves (pmsm-drive: the bridge turns with the rotor).
    """
    for path in generate_c(scenario, horizon, out, node_budget=node_budget, time_varying=time_varying):
        console.print(f"written: {path}")
