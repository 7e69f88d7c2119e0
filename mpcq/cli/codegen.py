"""``mpcq codegen``: dependency-free C99 of the exact branch and bound (docs/design.md §6)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpcq.cli.common import HorizonOpt, ScenarioOpt, console, parse_matrix, parse_vector
from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.deploy.codegen import generate_c
from mpcq.loop.observer import Observer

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
    observer: Annotated[
        str | None,
        typer.Option(
            "--observer",
            help="Add mpcq_correct and mpcq_predict: 'kalman' (with --measure and the noise variances) "
            "or 'luenberger' (with --measure and --poles).",
        ),
    ] = None,
    measure: Annotated[str | None, typer.Option(help="--observer: rows of Cm, e.g. '1,0'.")] = None,
    measurement_noise: Annotated[
        float, typer.Option(help="--observer kalman: variance of each measurement's noise.")
    ] = 1e-4,
    process_noise: Annotated[float, typer.Option(help="--observer kalman: process noise variance.")] = 1e-6,
    poles: Annotated[
        str | None, typer.Option(help="--observer luenberger: the estimate error's poles, e.g. '0.5,0.6'.")
    ] = None,
) -> None:
    """Generate C99 of the exact MPC for one scenario and horizon (libm only, no allocation).

    --time-varying adds mpcq_solve_moving, whose model (each stage's Ad, Bd, w) is an argument of the
    solve, for plants whose model moves (pmsm-drive: the bridge turns with the rotor).
    """
    built = None
    if observer is not None:
        built = _observer(scenario, observer, measure, measurement_noise, process_noise, poles)
    for path in generate_c(
        scenario, horizon, out, node_budget=node_budget, time_varying=time_varying, observer=built
    ):
        console.print(f"written: {path}")


def _observer(
    scenario, kind: str, measure, measurement_noise: float, process_noise: float, poles
) -> Observer:
    """The observer ``--observer`` asks for."""
    if measure is None:
        raise MpcqInputError("--observer needs --measure (the rows of Cm, e.g. '1,0')")
    sc = load_scenario(scenario)
    Cm = parse_matrix(measure, "--measure")
    if kind == "kalman":
        return Observer.kalman(sc, Cm, process_noise, measurement_noise)
    if kind == "luenberger":
        if poles is None:
            raise MpcqInputError("--observer luenberger needs --poles (e.g. '0.5,0.6')")
        return Observer.luenberger(sc, Cm, parse_vector(poles, "--poles"))
    raise MpcqInputError(f"--observer must be kalman or luenberger, got '{kind}'")
