"""``mpcq solve`` and ``mpcq simulate``: the exact MPC, once and in closed loop."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from mpcq.cli.common import (
    DEFAULT_TIME_LIMIT,
    HorizonOpt,
    ScenarioOpt,
    SolverOpt,
    TimeLimitOpt,
    console,
    count_progress,
    parse_matrix,
    parse_vector,
    print_markdown,
    time_limit_or_none,
    warn,
)
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, write_json
from mpcq.core.loading import load_scenario
from mpcq.core.scenarios.npc_drive import is_drive
from mpcq.core.scenarios.pmsm_drive import is_pmsm_drive
from mpcq.evaluate.drives import simulate_drive, simulate_pmsm_drive
from mpcq.evaluate.output_feedback import output_feedback_report
from mpcq.evaluate.simulation import check_format, simulate_unit_circle
from mpcq.learn.checkpoint import load_policy
from mpcq.loop.dropout import ChannelDropout
from mpcq.loop.mpc import MPC
from mpcq.loop.observer import Observer
from mpcq.solvers.status import TIME_LIMIT

__all__ = [
    "register",
    "simulate",
    "solve",
]


def register(app: typer.Typer) -> None:
    app.command()(solve)
    app.command()(simulate)


def solve(
    x_qs: Annotated[str, typer.Option("--x-qs", help="Quantised state, e.g. 0.9,0")],
    x_ref: Annotated[
        str | None, typer.Option("--x-ref", help="State of the system to emulate, e.g. 1,0.")
    ] = None,
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    solver: SolverOpt = "exact",
    available: Annotated[
        str | None, typer.Option("--available", help="Channel mask, e.g. 1,0,1,1 (1 = available).")
    ] = None,
    time_limit: TimeLimitOpt = DEFAULT_TIME_LIMIT,
    u_prev: Annotated[
        str | None, typer.Option("--u-prev", help="The previous pattern, e.g. 1,0,-1 (default 0).")
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option(
            help="Output reference r_0..r_N, rows split by ';' (default C Φ^j x_ref; tracking: required)."
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the solution as JSON.")] = False,
) -> None:
    """Solve one MPC problem and print the optimal pattern sequence."""
    limit = time_limit_or_none(time_limit)
    mpc = MPC(scenario, horizon=horizon, solver=solver, time_limit=limit)
    mask = None if available is None else parse_vector(available, "--available")
    general = {}
    if u_prev is not None:
        general["u_prev"] = parse_vector(u_prev, "--u-prev")
    if reference is not None:
        general["reference"] = parse_matrix(reference, "--reference")
    sol = mpc.solve(
        parse_vector(x_qs, "--x-qs"),
        None if x_ref is None else parse_vector(x_ref, "--x-ref"),
        available=mask,
        **general,
    )
    if sol.status == TIME_LIMIT:
        warn(
            f"the {limit:g} s time limit was hit: this is the best sequence found, not proven optimal "
            "(raise --time-limit, or 0 for none)"
        )
    if as_json:
        out = {
            "u": sol.u.tolist(),
            "cost": sol.cost,
            "first": sol.first,
            "status": sol.status,
            "solve_time": sol.solve_time,
            "solver": sol.solver,
            "nodes": sol.nodes,
        }
        sys.stdout.write(json.dumps(out) + "\n")
        return
    console.print(f"{mpc!r}: status {sol.status}, J = {sol.cost:.10g}, first move label {sol.first}")
    table = Table()
    table.add_column("step")
    table.add_column("pattern u_j")
    for j, row in enumerate(sol.u):
        table.add_row(str(j), " ".join(f"{v:+d}" for v in row))
    console.print(table)
    console.print(f"solve time {sol.solve_time * 1e3:.3f} ms, {sol.nodes} nodes")


def simulate(
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    solver: SolverOpt = "exact",
    points: Annotated[
        int,
        typer.Option(
            help="Initial points evenly spaced on the unit circle (seeded on the sphere above 2-D)."
        ),
    ] = 8,
    steps: Annotated[int, typer.Option(help="Closed-loop steps per trajectory.")] = 100,
    dropout: Annotated[int, typer.Option(help="Channels dropped at random every step.")] = 0,
    dropout_p: Annotated[float, typer.Option(help="Or: probability that each channel drops.")] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of the dropout draws.")] = 0,
    time_limit: TimeLimitOpt = DEFAULT_TIME_LIMIT,
    fmt: Annotated[str, typer.Option("--format", help="Trajectory file format: parquet or csv.")] = "parquet",
    periods: Annotated[
        int,
        typer.Option(help="npc-drive, pmsm-drive: fundamental periods measured (after one settling period)."),
    ] = 2,
    model: Annotated[
        Path | None,
        typer.Option(help="A trained policy (folder, .onnx) drives the loop instead of the MPC."),
    ] = None,
    measure: Annotated[
        str | None,
        typer.Option(
            help="Output feedback: rows of Cm (e.g. '1,0'); a Kalman filter estimates the state from "
            "y = Cm x + v and the loop runs from its estimates, beside the full-state loop."
        ),
    ] = None,
    measurement_noise: Annotated[
        float, typer.Option(help="--measure: variance of each measurement's noise v.")
    ] = 1e-4,
    process_noise: Annotated[
        float, typer.Option(help="--measure: variance of the process noise on each state, per step.")
    ] = 1e-6,
    known_start: Annotated[
        bool, typer.Option(help="--measure: the observer starts at the true start (else at 0).")
    ] = False,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/simulate"),
) -> None:
    """Run the MPC closed loop from points on the unit circle; write the trajectories and Fig. 2(a).

    Above 2-D the starts are seeded on the unit sphere and the figure shows the emulation error.
    --model runs a trained policy (surrogate, DQN, per-channel heads, ONNX) instead of the MPC.
    On npc-drive and pmsm-drive: the inverter's closed loop over whole fundamental periods, with the
    field's figures (THD, switching frequency, RMS current error, solve times) in DIR/summary.json,
    the trajectory and a figure (pmsm-drive's model turns with the rotor at every step).
    --measure runs the loop from a Kalman filter's estimates of y = Cm x + v (measurement and process
    noise of the given variances) beside the full-state loop under the same process noise:
    DIR/output_feedback.{md,json,png}.
    """
    sc = load_scenario(scenario)
    limit = time_limit_or_none(time_limit)
    if measure is not None:
        _simulate_output_feedback(
            sc, horizon, solver, limit, points, steps, seed, measure, measurement_noise, process_noise,
            known_start, out,
        )  # fmt: skip
        return
    if is_drive(sc) or is_pmsm_drive(sc):
        _simulate_drive(sc.name, horizon, solver, periods, limit, out, model)
        return
    check_format(fmt)  # before any solve
    if model is not None:
        controller = load_policy(model, sc)
    else:
        controller = MPC(sc, horizon=horizon, solver=solver, time_limit=limit)
    with count_progress() as bar:
        task = bar.add_task("simulating", total=points)
        report = simulate_unit_circle(
            sc,
            controller,
            points=points,
            steps=steps,
            dropout=ChannelDropout(count=dropout, p=dropout_p),
            seed=seed,
            progress=lambda done, total: bar.update(task, completed=done),
        )
    data_path, fig_path = report.write(out, fmt)
    print_markdown(report.to_markdown())
    hit = sum(row["time_limit"] for row in report.rows())
    if hit:
        warn(f"{hit} solves hit the {limit:g} s time limit (raise --time-limit, or 0 for none)")
    console.print(f"trajectories: {data_path}\nfigure: {fig_path}")


def _simulate_output_feedback(
    sc,
    horizon,
    solver,
    limit,
    points,
    steps,
    seed,
    measure,
    measurement_noise,
    process_noise,
    known_start,
    out,
) -> None:
    Cm = parse_matrix(measure, "--measure")
    if not (measurement_noise > 0 and process_noise >= 0):
        raise MpcqInputError("--measurement-noise must be > 0 and --process-noise >= 0 (variances)")
    observer = Observer.kalman(sc, Cm, process_noise, measurement_noise)
    controller = MPC(sc, horizon=horizon, solver=solver, time_limit=limit)
    with count_progress() as bar:
        task = bar.add_task("output feedback", total=None)
        report = output_feedback_report(
            sc, controller, observer, points=points, steps=steps, seed=seed,
            measurement_noise=measurement_noise, process_noise=process_noise, known_start=known_start,
        )  # fmt: skip
        bar.update(task, completed=1, total=1)
    out.mkdir(parents=True, exist_ok=True)
    files = [write_json(out / "output_feedback.json", report.summary())]
    with atomic_path(out / "output_feedback.md") as tmp:
        tmp.write_text(report.to_markdown())
    files += [out / "output_feedback.md", report.plot(out / "output_feedback.png")]
    print_markdown(report.to_markdown())
    console.print("written: " + ", ".join(str(f) for f in files))


def _simulate_drive(
    name: str,
    horizon: int,
    solver: str,
    periods: int,
    time_limit: float | None,
    out: Path,
    model: Path | None,
) -> None:
    # on pmsm-drive a policy must decide with the turning model (a surrogate with the Bd feature):
    # the closed loop refuses any other in one line
    options = {} if model is None else {"policy": load_policy(model, name)}
    run = simulate_drive if name == "npc-drive" else simulate_pmsm_drive
    with count_progress() as bar:
        task = bar.add_task(f"{name} closed loop", total=None)
        result = run(
            horizon,
            periods=periods,
            solver=solver,
            time_limit=time_limit,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
            **options,
        )
    files = result.write(out)
    print_markdown(result.to_markdown())
    console.print("written: " + ", ".join(str(f) for f in files))
