"""``mpcq bench``, ``mpcq quickstart`` and ``mpcq reproduce``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpcq.apps.bench import runner as bench_mod
from mpcq.apps.bench.runner import BenchConfig
from mpcq.apps.paths import bench_dir
from mpcq.apps.pipeline import bench_policies
from mpcq.apps.pipeline import quickstart as run
from mpcq.apps.reproduce import STEPS
from mpcq.apps.reproduce import reproduce as run_all
from mpcq.cli.common import ScenarioOpt, console, note, parse_ints, print_markdown, progress
from mpcq.common.io import command_line
from mpcq.core.loading import load_scenario

__all__ = [
    "BENCH",
    "bench",
    "quickstart",
    "register",
    "reproduce",
]

BENCH = BenchConfig()


def register(app: typer.Typer) -> None:
    app.command()(bench)
    app.command()(quickstart)
    app.command()(reproduce)


def bench(
    horizon: Annotated[
        str, typer.Option("--horizon", "-N", help="Horizon, or several: 1,2,3,5,8,10.")
    ] = ",".join(map(str, BENCH.horizons)),
    scenario: ScenarioOpt = "paper",
    surrogate: Annotated[
        Path | None, typer.Option(help="Surrogate checkpoint (default surrogates/<scenario>-N<h>-default).")
    ] = None,
    train: Annotated[
        bool, typer.Option("--train", help="Generate data and train a surrogate where none exists.")
    ] = False,
    instances: Annotated[int, typer.Option(help="Instances per horizon.")] = BENCH.instances,
    solvers: Annotated[str, typer.Option(help="Comma-separated solvers.")] = ",".join(BENCH.solvers),
    budget: Annotated[float, typer.Option(help="Seconds per slow solver and horizon.")] = BENCH.budget,
    seed: Annotated[int, typer.Option(help="Seed of the instance set.")] = BENCH.seed,
    out: Annotated[
        Path | None, typer.Option(help="Report folder (default benchmarks/results/bench-N<horizons>).")
    ] = None,
) -> None:
    """The surrogate against the exact solvers on one seeded instance set: latency, accuracy, regret."""
    config = BenchConfig(
        horizons=tuple(parse_ints(horizon, "--horizon")),
        solvers=tuple(name.strip() for name in solvers.split(",") if name.strip()),
        instances=instances,
        seed=seed,
        budget=budget,
    )
    sc = load_scenario(scenario)
    policies = bench_policies(scenario, config.horizons, surrogate, train, seed, log=console.print, warn=note)
    with console.status("benchmarking") as status:
        report = bench_mod.run(
            sc, config, policies, command_line(), log=lambda text: status.update(f"benchmarking {text}")
        )
    files = report.write(out or bench_dir(config.horizons))
    print_markdown(report.to_markdown())
    console.print("written: " + ", ".join(str(f) for f in files))


def quickstart(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("benchmarks/results/quickstart"),
) -> None:
    """The whole pipeline on paper: generate 10 000 samples and the test split, train, bench at N = 3."""
    with console.status("quickstart") as status:
        result = run(out, log=lambda text: status.update(text))
    print_markdown(result["bench"].to_markdown())
    console.print(
        f"done in {result['seconds']:.0f} s. Datasets: datasets/, model: {result['model']}, evaluation: "
        f"{out / 'evaluation'}/report.md, benchmark: " + ", ".join(str(f) for f in result["files"])
    )


def reproduce(
    out: Annotated[Path, typer.Option(help="Folder for the figures, report.md, data and models.")] = Path(
        "figures"
    ),
    quick: Annotated[
        bool, typer.Option(help="Tiny sizes to check the pipeline (numbers mean nothing).")
    ] = False,
) -> None:
    """Regenerate every figure of the paper from scratch and a report beside the paper's numbers."""
    with progress() as bar:
        task = bar.add_task("reproducing", total=STEPS, info="")
        state = {"done": 0}

        def step(text: str) -> None:
            bar.update(task, completed=state["done"], info=text)
            state["done"] += 1

        result = run_all(out, step, quick=quick)
    print_markdown(result.table_markdown())
    console.print(
        f"done in {result.numbers['seconds'] / 60:.1f} min: {out / 'report.md'}, figures {out}/fig*.png"
    )
