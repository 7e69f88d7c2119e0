"""``mpcq transfer map`` (Lemma 1) and ``mpcq transfer finetune`` (Theorem 1)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpcq.apps.paths import results_dir
from mpcq.apps.pipeline import zero_shot
from mpcq.cli.common import console, parse_matrix, print_markdown, progress, warnings_to_console
from mpcq.common.errors import MpcqInputError
from mpcq.evaluate.transfer import finetune_comparison
from mpcq.learn.checkpoint import load_policy

__all__ = [
    "app",
    "register",
    "transfer_finetune",
    "transfer_map",
]

app = typer.Typer(help="Transfer a learned policy to a related system (Section IV).", no_args_is_help=True)

OOpt = Annotated[str, typer.Option("--O", help="The change of coordinates z = O x, rows split by ';'.")]
AllowOpt = Annotated[
    bool, typer.Option("--allow-nonsimilar", help="Transfer (with a warning) even if H_o is not O H O⁻¹.")
]
TargetOpt = Annotated[str, typer.Option(help="Target scenario: a built-in name or a TOML file.")]


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="transfer")


@app.command("map")
def transfer_map(
    model: Annotated[Path, typer.Argument(help="A policy folder (surrogate or DQN).")],
    transform: OOpt = "0,1;-1,0",
    target: TargetOpt = "paper-rotated",
    mapper: Annotated[str, typer.Option(help="Nearest direction: kdtree or hebb-oja.")] = "kdtree",
    allow_nonsimilar: AllowOpt = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Report folder (default benchmarks/results/transfer-<model>-<target>)."),
    ] = None,
) -> None:
    """Zero-shot transfer (Lemma 1): the policy on the target through O, against the source (Fig. 4, 5)."""
    warnings_to_console()
    with console.status("closed loops on the source and the target"):
        report = zero_shot(
            model, parse_matrix(transform, "--O"), target, mapper=mapper, allow_nonsimilar=allow_nonsimilar
        )
    files = report.write(out or results_dir(f"transfer-{Path(model).name}-{report.target}"))
    print_markdown(report.to_markdown())
    console.print("written: " + ", ".join(str(f) for f in files))


@app.command("finetune")
def transfer_finetune(
    model: Annotated[Path, typer.Argument(help="A DQN folder from train-dqn.")],
    transform: OOpt = "1,0.5;-0.5,1",
    target: TargetOpt = "paper-skewed",
    episodes: Annotated[int, typer.Option(help="Fine-tuning episodes per run.")] = 20,
    seeds: Annotated[int, typer.Option(help="Seeds per arm (0..seeds-1).")] = 5,
    allow_nonsimilar: AllowOpt = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Report folder (default benchmarks/results/finetune-<model>-<target>)."),
    ] = None,
) -> None:
    """Transfer as initialisation (Theorem 1): fine-tune from transferred vs random weights (Fig. 6)."""
    warnings_to_console()
    if episodes < 1 or seeds < 1:
        raise MpcqInputError("--episodes and --seeds must be >= 1")
    policy = load_policy(model)
    with progress() as bar:
        task = bar.add_task("fine-tuning", total=2 * seeds, info="")
        report = finetune_comparison(
            policy,
            parse_matrix(transform, "--O"),
            target,
            episodes=episodes,
            seeds=seeds,
            allow_nonsimilar=allow_nonsimilar,
            progress=lambda done, total: bar.update(task, completed=done, info=f"run {done}/{total}"),
        )
    files = report.write(out or results_dir(f"finetune-{Path(model).name}-{report.target}"))
    print_markdown(report.to_markdown())
    console.print("written: " + ", ".join(str(f) for f in files))
