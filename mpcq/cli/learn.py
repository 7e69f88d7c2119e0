"""``mpcq train-surrogate``, ``mpcq evaluate`` and ``mpcq train-dqn``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mpcq.apps.paths import dataset_path, dqn_path, surrogate_path
from mpcq.apps.pipeline import evaluate_model, fit_dqn, fit_surrogate
from mpcq.cli.common import ScenarioOpt, console, parse_ints, print_markdown, progress
from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.data.store import read_metadata
from mpcq.learn.dagger import DaggerConfig
from mpcq.learn.rl.dqn import DQNConfig
from mpcq.learn.surrogate import ARCHITECTURES, TrainConfig

__all__ = [
    "DQN",
    "SURROGATE",
    "evaluate",
    "evaluate_surrogate",
    "register",
    "train_dqn",
    "train_surrogate",
]

DQN = DQNConfig()
SURROGATE = TrainConfig()
DAGGER = DaggerConfig()


def register(app: typer.Typer) -> None:
    app.command("train-surrogate")(train_surrogate)
    app.command("evaluate")(evaluate)
    app.command("evaluate-surrogate", hidden=True)(evaluate_surrogate)
    app.command("train-dqn")(train_dqn)


def train_surrogate(
    data: Annotated[
        Path | None, typer.Option(help="Training dataset (default datasets/<scenario>-N<h>-train.parquet).")
    ] = None,
    test: Annotated[
        Path | None,
        typer.Option(help="Test dataset (default datasets/<scenario>-N<h>-test.parquet if present)."),
    ] = None,
    scenario: Annotated[
        str | None,
        typer.Option(
            "--scenario",
            "-s",
            help="Built-in scenario name or a TOML file (default: the --data set's, else paper); "
            "a --data set made for another scenario is refused.",
        ),
    ] = None,
    horizon: Annotated[
        int | None,
        typer.Option("--horizon", "-N", help="Horizon N of the labels (default: the --data set's, else 3)."),
    ] = None,
    arch: Annotated[
        str, typer.Option(help=f"{' or '.join(ARCHITECTURES)}: default 128x128 MLP, paper 3x1200, 20 epochs.")
    ] = SURROGATE.arch,
    hidden: Annotated[
        str | None, typer.Option(help="Hidden layer widths, e.g. 256,256 (default: the architecture's).")
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Epochs (default: the architecture's).")] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of the split, initialisation and batches.")
    ] = SURROGATE.seed,
    out: Annotated[
        Path | None, typer.Option(help="Checkpoint folder (default surrogates/<scenario>-N<h>-<arch>).")
    ] = None,
    head: Annotated[
        str | None,
        typer.Option(
            help="classes (softmax over directions) or channels (one softmax per channel's levels); "
            "default: channels when the scenario's patterns cannot be enumerated (m > 13), else classes."
        ),
    ] = None,
    decode: Annotated[
        str | None,
        typer.Option(
            help="How channel heads decode: argmax (per channel), search (a level search on the MPC's "
            "cost from the argmax), pairs (that search, then two-variable moves) or drops (pairs, then "
            "restarts with one move dropped); default for the standard class: drops from N = 4 on, "
            "else search."
        ),
    ] = None,
    state: Annotated[
        str,
        typer.Option(
            help="The state the features see: true (x_qs), or estimate (x_hat, a dataset made with "
            "mpcq generate --measure)."
        ),
    ] = SURROGATE.state,
    dagger_rounds: Annotated[
        int,
        typer.Option(
            help="DAgger rounds after the first training: each lets the policy drive fresh trajectories, "
            "labels their states with the exact MPC and trains again on all rows (0: none)."
        ),
    ] = 0,
    dagger_rows: Annotated[int, typer.Option(help="Rows per DAgger round.")] = DAGGER.rows,
) -> None:
    """Train a surrogate of the MPC's optimal first move on a generated dataset (a classifier over
    directions, or per-channel level heads past the alphabet); with --dagger-rounds, then on the
    states its own closed loop visits (DAgger, the rounds' datasets kept under the model folder)."""
    # a dataset knows its scenario and the horizon of its labels
    meta = read_metadata(data) if data is not None else None
    if horizon is None:
        horizon = int(meta["horizon"]) if meta is not None else 3
    if scenario is not None:
        name = load_scenario(scenario).name
    else:
        name = meta["scenario"]["name"] if meta is not None else "paper"
    config = TrainConfig(
        arch=arch,
        hidden=None if hidden is None else tuple(parse_ints(hidden, "--hidden")),
        epochs=epochs,
        seed=seed,
        head=head,
        decode=decode,
        state=state,
    )
    data = data or dataset_path(name, horizon, "train")
    if not data.exists():
        raise MpcqInputError(
            f"no dataset at {data}: make it with `mpcq generate --n 10000"
            f" --scenario {scenario or name} --horizon {horizon}` or pass --data"
        )
    if test is None and dataset_path(name, horizon, "test").exists():
        test = dataset_path(name, horizon, "test")
    with progress() as bar:
        task = bar.add_task("training", total=config.resolved()["epochs"], info="")

        def show(epoch: int, total: int, stats: dict) -> None:
            bar.update(
                task,
                completed=epoch,
                info=f"epoch {epoch}/{total} loss {stats['loss']:.4f} "
                f"train {stats['train']:.2%} val {stats['val']:.2%}",
            )

        fit = fit_surrogate(
            data,
            config,
            out=out or surrogate_path(name, horizon, arch),
            test=test,
            scenario=scenario,
            horizon=horizon,
            progress=show,
            dagger=DaggerConfig(rounds=dagger_rounds, rows=dagger_rows),
            log=console.print,
        )
    print_markdown(fit.to_markdown())


def evaluate(
    model: Annotated[
        Path,
        typer.Argument(help="A policy folder from train-surrogate or train-dqn, or a Stable-Baselines3 zip."),
    ],
    data: Annotated[
        Path | None,
        typer.Option(help="Labelled dataset for a surrogate's decisions (default the model's test split)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Report folder (default benchmarks/results/<model name>).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the closed-loop dropout draws.")] = 0,
    algo: Annotated[
        str | None,
        typer.Option(help="An SB3 zip's algorithm: dqn, ppo, a2c or maskable-ppo (default: detected)."),
    ] = None,
    scenario: Annotated[
        str | None,
        typer.Option(
            "--scenario", "-s", help="Checked against the model's; needed by an SB3 zip that records none."
        ),
    ] = None,
) -> None:
    """Closed loop of any policy from the test points, with and without dropout (Figs. 2b, 3a, 3b).

    A surrogate is also scored decision by decision (accuracy, regret, confusion) on a labelled
    dataset and compared in closed loop with the exact MPC it learned; a DQN is compared with the
    reward-matched exact MPC at N = 3 and the paper-weights one. The model names its scenario. A
    Stable-Baselines3 agent (a zip from `mpcq.learn.rl.sb3.save_model` or `model.save`) is judged like a
    DQN.
    """
    with console.status("evaluating (exact first-move costs, closed loop)"):
        report, folder = evaluate_model(model, data, out, seed, algo=algo, scenario=scenario)
    print_markdown(report.to_markdown())
    console.print(f"report: {folder / 'report.md'}, figures: {folder}/*.png")


def evaluate_surrogate(
    model: Annotated[Path, typer.Argument(help="Checkpoint folder from train-surrogate.")],
    data: Annotated[Path | None, typer.Option(help="Labelled dataset.")] = None,
    out: Annotated[Path | None, typer.Option(help="Report folder.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the closed-loop dropout draws.")] = 0,
) -> None:
    """The former name of `mpcq evaluate`."""
    evaluate(model, data, out, seed)


def train_dqn(
    scenario: ScenarioOpt = DQN.scenario,
    episodes: Annotated[int, typer.Option(help="Training episodes (the paper's M).")] = DQN.episodes,
    dropout: Annotated[
        float, typer.Option(help="Per-channel dropout probability while training (0: none).")
    ] = DQN.dropout,
    loss: Annotated[str, typer.Option(help="cdqn (max of l_DQN and l_MSBE) or dqn.")] = DQN.loss,
    gamma: Annotated[float, typer.Option(help="Discount factor.")] = DQN.gamma,
    seed: Annotated[
        int, typer.Option(help="Seeds the environment, network, exploration, replay.")
    ] = DQN.seed,
    out: Annotated[
        Path | None, typer.Option(help="Checkpoint folder (default surrogates/<scenario>-dqn).")
    ] = None,
) -> None:
    """Train the paper's DQN (Algorithm 1) and compare its closed loop with the exact MPC."""
    config = DQNConfig(
        scenario=scenario, episodes=episodes, dropout=dropout, loss=loss, gamma=gamma, seed=seed
    )
    out = out or dqn_path(load_scenario(scenario).name)
    with progress() as bar:
        task = bar.add_task("training", total=episodes, info="")

        def show(episode: int, total: int, ret: float) -> None:
            bar.update(task, completed=episode, info=f"episode {episode}/{total} return {ret:,.1f}")

        with_status = fit_dqn(config, out, progress=show)
    print_markdown(with_status.to_markdown())
