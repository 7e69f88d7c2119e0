"""``mpcq generate`` and ``mpcq dataset info``."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

import mpcq.data as ds
from mpcq.apps.paths import dataset_path
from mpcq.cli.common import (
    DEFAULT_TIME_LIMIT,
    HorizonOpt,
    ScenarioOpt,
    SolverOpt,
    TimeLimitOpt,
    console,
    parse_matrix,
    time_limit_or_none,
)
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import command_line

__all__ = [
    "app",
    "dataset_info",
    "generate",
    "register",
]

app = typer.Typer(help="Inspect datasets.", no_args_is_help=True)


def register(root: typer.Typer) -> None:
    root.command()(generate)
    root.add_typer(app, name="dataset")


def generate(
    n: Annotated[int | None, typer.Option("--n", help="Rows (default 10000; 840 for --split test).")] = None,
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    solver: SolverOpt = "exact",
    seed: Annotated[int, typer.Option(help="Seed of initial points, dropout and perturbations.")] = 0,
    split: Annotated[
        str, typer.Option(help="train (starts in the unit disk) or test (on the unit circle).")
    ] = "train",
    steps: Annotated[int | None, typer.Option(help="Steps per trajectory (default 50; 70 for test).")] = None,
    perturb: Annotated[
        float | None,
        typer.Option(
            help="Add an off-path row per step, x_qs + N(0, σ²) (default 0.02 for train, 0 for test)."
        ),
    ] = None,
    dropout: Annotated[int, typer.Option(help="Channels dropped at random every step.")] = 0,
    time_limit: TimeLimitOpt = DEFAULT_TIME_LIMIT,
    keep_unsolved: Annotated[
        bool, typer.Option(help="Keep rows whose solve was not optimal (label -1).")
    ] = False,
    measure: Annotated[
        str | None,
        typer.Option(
            help="Rows of Cm (e.g. '1,0'): rows also carry x_hat, a Kalman filter's estimate from "
            "y = Cm x + v (with --measurement-noise)."
        ),
    ] = None,
    measurement_noise: Annotated[
        float, typer.Option(help="--measure: variance of each measurement's noise v.")
    ] = 0.0,
    process_noise: Annotated[
        float, typer.Option(help="Variance of the noise added to each state after each step.")
    ] = 0.0,
    workers: Annotated[
        int | None,
        typer.Option(help="Worker processes (default: one per core; small exact jobs in-process)."),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(help="Dask scheduler address (tcp://host:8786), or 'local' for a LocalCluster."),
    ] = None,
    dask: Annotated[bool, typer.Option("--dask", help="Shorthand for --scheduler local.")] = False,
    resume: Annotated[bool, typer.Option(help="Continue an interrupted run with the same options.")] = False,
    out: Annotated[
        Path | None, typer.Option(help="Output file (default datasets/<scenario>-N<h>-<split>.parquet).")
    ] = None,
) -> None:
    """Generate a labelled dataset of optimal MPC moves from closed-loop emulations."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    # the split's defaults (n, steps, perturb) are GenerationConfig's: None takes them
    config = ds.GenerationConfig(
        n=n,
        scenario=scenario,
        horizon=horizon,
        solver=solver,
        seed=seed,
        split=split,
        steps=steps,
        perturb=perturb,
        dropout=dropout,
        time_limit=time_limit_or_none(time_limit),
        keep_unsolved=keep_unsolved,
        measure=None if measure is None else tuple(map(tuple, parse_matrix(measure, "--measure"))),
        measurement_noise=measurement_noise,
        process_noise=process_noise,
    )
    name = config.scenario_object().name
    target = out or dataset_path(name, horizon, split, config.perturb, dropout, measure is not None)
    if target.suffix != ".parquet":
        raise MpcqInputError(f"--out must end in .parquet, got '{target}'")
    start = time.perf_counter()
    columns = (
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("generating", total=config.n, rate="")

        def show(done: int, total: int) -> None:
            rate = done / max(time.perf_counter() - start, 1e-9)
            bar.update(task, completed=min(done, total), rate=f"{rate:,.0f} samples/s")

        try:
            report = ds.generate(
                config,
                target,
                workers=workers,
                scheduler="local" if dask else scheduler,
                resume=resume,
                progress=show,
                command=command_line(),
            )
        except KeyboardInterrupt:
            bar.stop()
            print(
                f"mpcq: interrupted; finished chunks are kept in {ds.parts_dir(target)}: "
                "rerun the same command with --resume to continue",
                file=sys.stderr,
            )
            raise typer.Exit(130) from None
    rate = report.rows / report.seconds if report.seconds else float("nan")
    console.print(f"{report.rows:,} rows in {report.seconds:.2f} s ({rate:,.0f} samples/s) -> {report.path}")
    if report.dropped:
        limit = "" if config.time_limit is None else f" (time limit {config.time_limit:g} s per solve)"
        console.print(
            f"{report.dropped} rows whose solve was not optimal{limit} were "
            + ("kept with label -1" if keep_unsolved else "dropped")
        )
    if report.chunks_reused:
        console.print(f"resumed: {report.chunks_reused} of {config.chunks} chunks were already done")


@app.command("info")
def dataset_info(path: Annotated[Path, typer.Argument(help="A dataset written by mpcq generate.")]) -> None:
    """Print a dataset's provenance, row counts and label histogram."""
    summary = ds.info(path)
    meta = summary["meta"]
    table = Table(title=f"{path}", show_header=False)
    rows = [
        ("rows", f"{summary['rows']:,} from {summary['trajectories']} trajectories"),
        ("scenario", f"{meta['scenario']['name']} (fingerprint {meta['scenario_fingerprint']})"),
        ("horizon", str(meta["horizon"])),
        (
            "solver",
            f"{meta['solver']['name']} ({meta['solver']['method']}), "
            f"time limit {meta['solver']['time_limit']}",
        ),
        ("split / seed", f"{meta['split']} / {meta['seed']}, {meta['steps']} steps per trajectory"),
        ("initial points", meta["initial_points"]),
        ("perturb / dropout", f"{meta['perturb']} / {meta['dropout']}"),
        ("status", ", ".join(f"{k}: {v}" for k, v in summary["status_counts"].items())),
        ("created", f"{meta['created']} by mpcq {meta['package_version']} (schema {meta['schema_version']})"),
        ("command", str(meta.get("command"))),
        ("columns", ", ".join(summary["columns"])),
    ]
    for key, value in rows:
        table.add_row(key, value)
    console.print(table)
    hist = summary["label_histogram"]
    if not meta["alphabet"].get("enumerable", True):
        console.print(
            "no label histogram: the patterns cannot be enumerated (the pattern column is the label)"
        )
        return
    top = max(hist) or 1
    directions = meta["alphabet"]["directions"]
    histogram = Table(title="label histogram")
    for col in ("label", "direction", "rows", ""):
        histogram.add_column(col)
    for label, count in enumerate(hist):
        if count:
            histogram.add_row(
                str(label),
                " ".join(f"{v:+.3g}" for v in directions[label]),
                str(count),
                "█" * max(1, round(30 * count / top)),
            )
    console.print(histogram)
