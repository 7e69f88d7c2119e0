"""The ``mpcq`` command line (Typer). Bad input ends with exit code 2 and one line on stderr."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from mpcq.errors import MpcqInputError
from mpcq.rl.dqn import DQNConfig

DQN_DEFAULTS = DQNConfig()

app = typer.Typer(
    help="Model predictive control of neuromimetic quantised systems.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
scenario_app = typer.Typer(help="Inspect scenarios.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")

console = Console()

ScenarioOpt = Annotated[
    str,
    typer.Option("--scenario", "-s", help="Built-in scenario name (paper, paper-rotated) or a TOML file."),
]
HorizonOpt = Annotated[int, typer.Option("--horizon", "-N", help="Prediction horizon N >= 1.")]
SolverOpt = Annotated[str, typer.Option("--solver", help="exact, enumerate, scip, highs or osqp-bnb.")]
TimeLimitOpt = Annotated[
    float | None, typer.Option("--time-limit", help="Seconds per solve (status 'time_limit' if hit).")
]


def parse_vector(text: str, name: str) -> np.ndarray:
    """Parse ``"0.9,0"`` into a float vector."""
    try:
        return np.array([float(part) for part in text.replace(" ", "").split(",") if part != ""])
    except ValueError:
        raise MpcqInputError(f"{name} must be comma-separated numbers, e.g. 0.9,0; got '{text}'") from None


def _matrix_table(title: str, mat: np.ndarray) -> Table:
    table = Table(title=title, show_header=False, box=None, pad_edge=False)
    for row in np.atleast_2d(mat):
        table.add_row(*(f"{v: .6g}" for v in row))
    return table


# ---------------------------------------------------------------------- scenario
@scenario_app.command("show")
def scenario_show(
    name: Annotated[str | None, typer.Argument(help="Scenario name or TOML file.")] = None,
    scenario: ScenarioOpt = "paper",
    toml: Annotated[bool, typer.Option("--toml", help="Print as a TOML scenario file.")] = False,
) -> None:
    """Show a scenario: matrices, discretisation and direction alphabet."""
    from mpcq.alphabet import MAX_ENUMERATED_CHANNELS
    from mpcq.scenario import load_scenario

    sc = load_scenario(name or scenario)
    if toml:
        sys.stdout.write(sc.to_toml())
        return
    console.print(f"[bold]{sc.describe()}[/bold]")
    for key in ("A", "B", "H", "P", "Q", "R", "Ad", "Bd", "Phi"):
        console.print(_matrix_table(key, getattr(sc, key)))
    if sc.m > MAX_ENUMERATED_CHANNELS:
        console.print(f"alphabet: 3^{sc.m} patterns, too many to enumerate")
        return
    al = sc.alphabet()
    console.print(
        f"alphabet: {len(al)} directions from {3**sc.m} patterns; zero direction = label {al.zero_label}"
    )
    if len(al) <= 125:
        table = Table(title="direction alphabet")
        for col in ("label", "direction Bd u", "cheapest pattern u", "u'Ru"):
            table.add_column(col)
        for k in range(len(al)):
            table.add_row(
                str(k),
                " ".join(f"{v: .4g}" for v in al.directions[k]),
                " ".join(f"{v:+d}" for v in al.patterns[k]),
                f"{al.costs[k]:.4g}",
            )
        console.print(table)


# ---------------------------------------------------------------------- solve
@app.command()
def solve(
    x_qs: Annotated[str, typer.Option("--x-qs", help="Quantised state, e.g. 0.9,0")],
    x_ref: Annotated[str, typer.Option("--x-ref", help="Reference state, e.g. 1,0")],
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    solver: SolverOpt = "exact",
    available: Annotated[
        str | None, typer.Option("--available", help="Channel mask, e.g. 1,0,1,1 (1 = available).")
    ] = None,
    time_limit: TimeLimitOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the solution as JSON.")] = False,
) -> None:
    """Solve one MPC problem and print the optimal pattern sequence."""
    from mpcq.mpc import MPC

    mpc = MPC(scenario, horizon=horizon, solver=solver, time_limit=time_limit)
    mask = None if available is None else parse_vector(available, "--available")
    sol = mpc.solve(parse_vector(x_qs, "--x-qs"), parse_vector(x_ref, "--x-ref"), available=mask)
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


# ---------------------------------------------------------------------- simulate
@app.command()
def simulate(
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    solver: SolverOpt = "exact",
    points: Annotated[int, typer.Option(help="Initial points evenly spaced on the unit circle.")] = 8,
    steps: Annotated[int, typer.Option(help="Closed-loop steps per trajectory.")] = 100,
    dropout: Annotated[int, typer.Option(help="Channels dropped at random every step.")] = 0,
    dropout_p: Annotated[float, typer.Option(help="Or: probability that each channel drops.")] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of the dropout draws.")] = 0,
    time_limit: TimeLimitOpt = None,
    fmt: Annotated[str, typer.Option("--format", help="Trajectory file format: parquet or csv.")] = "parquet",
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/simulate"),
) -> None:
    """Run the MPC closed loop from points on the unit circle; write the trajectories and Fig. 2(a)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from mpcq.io import atomic_path
    from mpcq.mpc import MPC
    from mpcq.plots import plot_emulation
    from mpcq.scenario import load_scenario
    from mpcq.simulate import ChannelDropout, trajectory_frame, unit_circle_points
    from mpcq.simulate import simulate as run

    if fmt not in ("parquet", "csv"):
        raise MpcqInputError(f"--format must be parquet or csv, got '{fmt}'")
    if points < 1:
        raise MpcqInputError(f"--points must be >= 1, got {points}")
    sc = load_scenario(scenario)
    if sc.n != 2:
        raise MpcqInputError(f"simulate draws unit-circle starts in 2-D; scenario '{sc.name}' has n={sc.n}")
    drop = ChannelDropout(count=dropout, p=dropout_p)
    mpc = MPC(sc, horizon=horizon, solver=solver, time_limit=time_limit)
    trajs = []
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as progress:
        task = progress.add_task("simulating", total=points)
        for i, x0 in enumerate(unit_circle_points(points)):
            trajs.append(run(sc, mpc, x0, steps, dropout=drop, seed=seed + i))
            progress.advance(task)
    frame = trajectory_frame(trajs)
    data_path = out / f"trajectories.{fmt}"
    with atomic_path(data_path) as tmp:
        if fmt == "parquet":
            frame.to_parquet(tmp, index=False)
        else:
            frame.to_csv(tmp, index=False)
    title = f"{sc.name}: N={horizon}, {solver}" + (f", dropout {dropout or dropout_p}" if drop.active else "")
    fig_path = plot_emulation(trajs, out / "emulation.png", title=title)
    table = Table(title=f"closed loop, {steps} steps from {points} unit-circle points")
    for col in ("start", "Σ‖e‖²", "max ‖e‖", "not optimal"):
        table.add_column(col)
    for traj in trajs:
        err = np.linalg.norm(traj.errors, axis=1)
        table.add_row(
            " ".join(f"{v:+.3f}" for v in traj.x_ref[0]),
            f"{traj.tracking_cost:.4f}",
            f"{err.max():.4f}",
            str(sum(s != "optimal" for s in traj.status)),
        )
    console.print(table)
    console.print(f"trajectories: {data_path}\nfigure: {fig_path}")


# ---------------------------------------------------------------------- datasets
dataset_app = typer.Typer(help="Inspect datasets.", no_args_is_help=True)
app.add_typer(dataset_app, name="dataset")


def default_dataset_path(
    scenario: str, horizon: int, split: str, perturb: float | None = None, dropout: int = 0
) -> Path:
    """``datasets/<scenario>-N<h>-<split>[-perturb<σ>][-dropout<k>].parquet`` (σ only if not the default)."""
    from mpcq import dataset as ds

    name = f"{scenario}-N{horizon}-{split}"
    default_perturb = ds.DEFAULT_TRAIN_PERTURB if split == "train" else 0.0
    if perturb is not None and perturb != default_perturb:
        name += f"-perturb{perturb:g}"
    if dropout:
        name += f"-dropout{dropout}"
    return Path("datasets") / f"{name}.parquet"


@app.command()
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
    time_limit: TimeLimitOpt = None,
    keep_unsolved: Annotated[
        bool, typer.Option(help="Keep rows whose solve was not optimal (label -1).")
    ] = False,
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

    from mpcq import dataset as ds
    from mpcq.scenario import load_scenario

    test = split == "test"
    if perturb is None:
        perturb = 0.0 if test else ds.DEFAULT_TRAIN_PERTURB
    config = ds.GenerationConfig(
        n=n if n is not None else (ds.TEST_N if test else 10_000),
        scenario=scenario,
        horizon=horizon,
        solver=solver,
        seed=seed,
        split=split,
        steps=steps if steps is not None else (ds.TEST_STEPS if test else 50),
        perturb=perturb,
        dropout=dropout,
        time_limit=time_limit,
        keep_unsolved=keep_unsolved,
    )
    name = load_scenario(scenario).name
    target = out or default_dataset_path(name, horizon, split, perturb, dropout)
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
                command=ds.command_line(),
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
        console.print(
            f"{report.dropped} rows whose solve was not optimal were "
            + ("kept with label -1" if keep_unsolved else "dropped")
        )
    if report.chunks_reused:
        console.print(f"resumed: {report.chunks_reused} of {config.chunks} chunks were already done")


@dataset_app.command("info")
def dataset_info(path: Annotated[Path, typer.Argument(help="A dataset written by mpcq generate.")]) -> None:
    """Print a dataset's provenance, row counts and label histogram."""
    from mpcq import dataset as ds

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


# ---------------------------------------------------------------------- surrogates
@app.command("train-surrogate")
def train_surrogate_cmd(
    data: Annotated[
        Path | None, typer.Option(help="Training dataset (default datasets/<scenario>-N<h>-train.parquet).")
    ] = None,
    test: Annotated[
        Path | None,
        typer.Option(help="Test dataset (default datasets/<scenario>-N<h>-test.parquet if present)."),
    ] = None,
    scenario: ScenarioOpt = "paper",
    horizon: HorizonOpt = 3,
    arch: Annotated[
        str, typer.Option(help="default (128x128 MLP) or paper (3x1200, 20 epochs).")
    ] = "default",
    epochs: Annotated[int | None, typer.Option(help="Epochs (default: the architecture's).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the split, initialisation and batches.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Checkpoint folder (default surrogates/<scenario>-N<h>-<arch>).")
    ] = None,
) -> None:
    """Train a classifier of the MPC's optimal first move on a generated dataset."""
    from mpcq.scenario import load_scenario
    from mpcq.surrogate import TrainConfig, latency, train_surrogate

    name = load_scenario(scenario).name
    data = data or default_dataset_path(name, horizon, "train")
    if not data.exists():
        raise MpcqInputError(
            f"no dataset at {data}: make it with `mpcq generate --n 10000"
            f" --scenario {scenario} --horizon {horizon}` or pass --data"
        )
    if test is None and default_dataset_path(name, horizon, "test").exists():
        test = default_dataset_path(name, horizon, "test")
    out = out or Path("surrogates") / f"{name}-N{horizon}-{arch}"
    from mpcq.dataset import load_dataset

    load_dataset(data, scenario=scenario, horizon=horizon)  # refuse a mismatched dataset before training
    config = TrainConfig(arch=arch, epochs=epochs, seed=seed)
    config.resolved()
    with _progress() as bar:
        task = bar.add_task("training", total=config.resolved()["epochs"], info="")

        def show(epoch: int, total: int, stats: dict) -> None:
            bar.update(
                task,
                completed=epoch,
                info=f"epoch {epoch}/{total} loss {stats['loss']:.4f} "
                f"train {stats['train']:.2%} val {stats['val']:.2%}",
            )

        policy, history = train_surrogate(data, config, progress=show)
    if test is not None:
        from mpcq.dataset import vectors
        from mpcq.evaluate import decision_quality

        table, _ = load_dataset(test, scenario=policy.scenario, horizon=policy.horizon)
        labels = table.column("label").to_numpy()
        quality = decision_quality(
            policy, policy.scenario, policy.horizon, vectors(table, "x_qs"), vectors(table, "x_ref"), labels
        )
        policy.meta["metrics"]["test"] = {
            "path": str(test),
            **{
                k: quality[k]
                for k in (
                    "rows",
                    "exact_label_accuracy",
                    "optimal_aware_accuracy",
                    "mean_regret",
                    "max_regret",
                )
            },
        }
    policy.meta["metrics"]["latency"] = latency(policy)
    policy.save(out)
    m = policy.meta["metrics"]
    summary = Table(title=f"{policy!r} -> {out}", show_header=False)
    summary.add_row("epochs", f"{len(history.loss)} (best {history.best_epoch + 1}), {history.seconds:.1f} s")
    summary.add_row("train / val accuracy", f"{m['train_accuracy']:.2%} / {m['val_accuracy']:.2%}")
    if "test" in m:
        t = m["test"]
        summary.add_row(
            "test (optimal-aware)", f"{t['optimal_aware_accuracy']:.2%} on {t['rows']} rows of {test}"
        )
        summary.add_row("test regret mean / max", f"{t['mean_regret']:.4%} / {t['max_regret']:.2%}")
    lat = m["latency"]
    summary.add_row(
        "latency",
        f"{lat['single_median_us']:.1f} µs per decision, {lat['batch_per_s']:,.0f} decisions/s batched",
    )
    console.print(summary)


def _evaluate(model: Path, data: Path | None, out: Path | None, seed: int) -> None:
    from mpcq import load_policy
    from mpcq.evaluate import evaluate_policy

    policy = load_policy(model)
    if data is None and policy.horizon > 0:
        default = default_dataset_path(policy.scenario.name, policy.horizon, "test")
        if not default.exists():
            raise MpcqInputError(
                f"no dataset at {default}: make it with `mpcq generate --split test` or pass --data"
            )
        data = default
    out = out or Path("benchmarks") / "results" / model.name
    with console.status("evaluating (exact first-move costs, closed loop)"):
        report = evaluate_policy(policy, data, out, seed=seed)
    if report["decisions"]:
        table = Table(title=f"{model} on {data}")
        for col in ("rows", "exact-label", "optimal-aware", "mean regret", "max regret", "feasible"):
            table.add_column(col)
        for name, q in report["decisions"].items():
            table.add_row(
                f"{name} {q['rows']}",
                f"{q['exact_label_accuracy']:.2%}",
                f"{q['optimal_aware_accuracy']:.2%}",
                f"{q['mean_regret']:.4%}",
                f"{q['max_regret']:.2%}",
                f"{q['feasible']:.0%}",
            )
        console.print(table)
    if "closed_loop" in report:
        console.print(closed_loop_table(report["closed_loop"], report["kind"]))
    console.print(f"report: {out / 'report.md'}, figures: {out}/*.png")


@app.command("evaluate")
def evaluate_cmd(
    model: Annotated[Path, typer.Argument(help="A policy folder from train-surrogate or train-dqn.")],
    data: Annotated[
        Path | None,
        typer.Option(help="Labelled dataset for a surrogate's decisions (default the model's test split)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Report folder (default benchmarks/results/<model name>).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the closed-loop dropout draws.")] = 0,
) -> None:
    """Closed loop of any policy from the test points, with and without dropout (Figs. 2b, 3a, 3b).

    A surrogate is also scored decision by decision (accuracy, regret, confusion) on a labelled
    dataset and compared in closed loop with the exact MPC it learned; a DQN is compared with the
    reward-matched exact MPC at N = 3 and the paper-weights one.
    """
    _evaluate(model, data, out, seed)


@app.command("evaluate-surrogate", hidden=True)
def evaluate_surrogate_cmd(
    model: Annotated[Path, typer.Argument(help="Checkpoint folder from train-surrogate.")],
    data: Annotated[Path | None, typer.Option(help="Labelled dataset.")] = None,
    out: Annotated[Path | None, typer.Option(help="Report folder.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the closed-loop dropout draws.")] = 0,
) -> None:
    """The former name of `mpcq evaluate`."""
    _evaluate(model, data, out, seed)


# ---------------------------------------------------------------------- DQN
@app.command("train-dqn")
def train_dqn_cmd(
    scenario: ScenarioOpt = "paper",
    episodes: Annotated[int, typer.Option(help="Training episodes (the paper's M).")] = DQN_DEFAULTS.episodes,
    dropout: Annotated[
        float, typer.Option(help="Per-channel dropout probability while training (0: none).")
    ] = DQN_DEFAULTS.dropout,
    loss: Annotated[str, typer.Option(help="cdqn (max of l_DQN and l_MSBE) or dqn.")] = DQN_DEFAULTS.loss,
    gamma: Annotated[float, typer.Option(help="Discount factor.")] = DQN_DEFAULTS.gamma,
    seed: Annotated[int, typer.Option(help="Seeds the environment, network, exploration, replay.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Checkpoint folder (default surrogates/<scenario>-dqn).")
    ] = None,
) -> None:
    """Train the paper's DQN (Algorithm 1) and compare its closed loop with the exact MPC."""
    from mpcq.evaluate import closed_loop_report
    from mpcq.plots import plot_learning_curves
    from mpcq.rl.dqn import DQNConfig, train_dqn
    from mpcq.scenario import load_scenario

    sc = load_scenario(scenario)
    config = DQNConfig(
        scenario=scenario, episodes=episodes, dropout=dropout, loss=loss, gamma=gamma, seed=seed
    )
    config.check()
    out = out or Path("surrogates") / f"{sc.name}-dqn"
    with _progress() as bar:
        task = bar.add_task("training", total=episodes, info="")

        def show(episode: int, total: int, ret: float) -> None:
            bar.update(task, completed=episode, info=f"episode {episode}/{total} return {ret:,.1f}")

        policy, history = train_dqn(config, progress=show, scenario=sc)
    yardstick = None
    if sc.n == 2:
        with console.status("closed loop against the exact MPC"):
            loop, _ = closed_loop_report(policy)
        policy.meta["metrics"]["closed_loop"] = loop
        name, cost = next(iter(loop["dropout0"]["yardsticks"].items()))
        yardstick = (name, cost)
    policy.save(out)
    plot_learning_curves(
        {config.loss: np.array(history.returns)},
        out / "learning_curve.png",
        title=f"{config.loss} on {sc.name}, seed {seed}",
        test_costs={config.loss: np.array(history.eval_costs)} if history.eval_costs else None,
        test_episodes=np.array(history.eval_episodes),
        yardstick=yardstick,
    )
    console.print(
        f"trained {episodes} episodes in {history.seconds:.1f} s -> {out} (learning curve: "
        f"{out / 'learning_curve.png'})"
    )
    if "closed_loop" in policy.meta["metrics"]:
        console.print(closed_loop_table(policy.meta["metrics"]["closed_loop"], "DQN"))


def closed_loop_table(loop: dict, who: str) -> Table:
    """A rich table of :func:`mpcq.evaluate.closed_loop_report`'s result."""
    keys = [k for k in loop if k.startswith("dropout") and k != "dropout_ratio"]
    names = list(loop[keys[0]]["yardsticks"])
    table = Table(title=f"closed loop Σ‖e‖², {loop['starts']} unit-circle starts × {loop['steps']} steps")
    for col in ("dropped / step", who, *names, "ratio to first", "feasible"):
        table.add_column(col)
    for key in keys:
        c = loop[key]
        table.add_row(
            str(c["dropout"]),
            f"{c['policy_tracking_cost']:.4f}",
            *(f"{c['yardsticks'][n]:.4f}" for n in names),
            f"{c['ratio']:.3f}",
            f"{c['feasible_fraction']:.0%}",
        )
    if "dropout_ratio" in loop:
        table.caption = f"{who} cost with dropout / without: {loop['dropout_ratio']:.3f}"
    return table


def _progress():
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


# ---------------------------------------------------------------------- transfer
transfer_app = typer.Typer(
    help="Transfer a learned policy to a related system (Section IV).", no_args_is_help=True
)
app.add_typer(transfer_app, name="transfer")

OOpt = Annotated[str, typer.Option("--O", help="The change of coordinates z = O x, rows split by ';'.")]
AllowOpt = Annotated[
    bool, typer.Option("--allow-nonsimilar", help="Transfer (with a warning) even if H_o is not O H O⁻¹.")
]


def parse_matrix(text: str, name: str) -> np.ndarray:
    """Parse ``"0,1;-1,0"`` into a matrix."""
    rows = [parse_vector(row, name) for row in text.split(";") if row.strip()]
    if not rows or len({len(r) for r in rows}) != 1:
        raise MpcqInputError(f"{name} must be rows of equal length split by ';', e.g. 0,1;-1,0; got '{text}'")
    return np.array(rows)


def ensure_test_split(scenario, horizon: int, path: Path) -> Path:
    """``path`` if it exists, else the paper's test split (840 rows) generated there for ``scenario``."""
    from mpcq import dataset as ds

    if path.exists():
        return path
    from mpcq.io import atomic_path
    from mpcq.scenario import BUILTIN_SCENARIOS, load_scenario

    spec = scenario.name
    if spec not in BUILTIN_SCENARIOS or ds.scenario_fingerprint(
        load_scenario(spec)
    ) != ds.scenario_fingerprint(scenario):
        spec_path = path.with_suffix(".scenario.toml")
        with atomic_path(spec_path) as tmp:
            tmp.write_text(scenario.to_toml())
        spec = str(spec_path)
    config = ds.test_split_config(spec, horizon)
    with console.status(f"generating the test split of {scenario.name} (exact MPC, N={horizon}) -> {path}"):
        ds.generate(config, path, command=ds.command_line())
    return path


def _warnings_to_console():
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        console.print(f"[yellow]warning:[/yellow] {message}")

    warnings.showwarning = show


@transfer_app.command("map")
def transfer_map_cmd(
    model: Annotated[Path, typer.Argument(help="A policy folder (surrogate or DQN).")],
    transform: OOpt = "0,1;-1,0",
    target: Annotated[
        str, typer.Option(help="Target scenario: a built-in name or a TOML file.")
    ] = "paper-rotated",
    mapper: Annotated[str, typer.Option(help="Nearest direction: kdtree or hebb-oja.")] = "kdtree",
    allow_nonsimilar: AllowOpt = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Report folder (default benchmarks/results/transfer-<model>-<target>)."),
    ] = None,
) -> None:
    """Zero-shot transfer (Lemma 1): the policy on the target through O, against the source (Fig. 4, 5)."""
    from mpcq import load_policy
    from mpcq.scenario import load_scenario
    from mpcq.transfer import write_zero_shot, zero_shot_report

    _warnings_to_console()
    policy = load_policy(model)
    tgt = load_scenario(target)
    O_mat = parse_matrix(transform, "--O")
    out = out or Path("benchmarks") / "results" / f"transfer-{model.name}-{tgt.name}"
    data = {}
    if policy.horizon > 0:
        from mpcq.transfer import check_transfer

        check_transfer(policy.scenario, O_mat, tgt, allow_nonsimilar=allow_nonsimilar)  # refuse before work
        data = dict(
            source_data=ensure_test_split(
                policy.scenario,
                policy.horizon,
                default_dataset_path(policy.scenario.name, policy.horizon, "test"),
            ),
            target_data=ensure_test_split(
                tgt, policy.horizon, default_dataset_path(tgt.name, policy.horizon, "test")
            ),
        )
    with console.status("closed loops on the source and the target"):
        report, extras = zero_shot_report(
            policy, O_mat, tgt, mapper=mapper, allow_nonsimilar=allow_nonsimilar, **data
        )
    files = write_zero_shot(report, extras, out)
    console.print("\n".join(_zero_shot_summary(report)))
    console.print("written: " + ", ".join(str(f) for f in files))


def _zero_shot_summary(report: dict) -> list[str]:
    c = report["check"]
    lines = [
        f"similar: {c['similar']} (eigenvalues H {', '.join(c['source_eigenvalues'])}; H_o "
        f"{', '.join(c['target_eigenvalues'])}); channels {c['channels']}; alphabet invariant "
        f"{c['alphabet_invariant']}; exact snap {c['exact_snap']}"
    ]
    if "decisions" in report:
        d = report["decisions"]
        lines.append(
            f"optimal-aware accuracy: source {d['source']['optimal_aware_accuracy']:.2%}, target "
            f"{d['target']['optimal_aware_accuracy']:.2%}"
        )
    loop = report["closed_loop"]
    lines.append(
        f"closed loop Σ‖e‖²: source {loop['source']['dropout0']['policy_tracking_cost']:.4f}, target "
        f"{loop['target']['dropout0']['policy_tracking_cost']:.4f} (ratio {loop['cost_ratio']:.4f}); "
        f"target yardsticks: "
        + ", ".join(f"{k} {v:.4f}" for k, v in loop["target"]["dropout0"]["yardsticks"].items())
    )
    return lines


@transfer_app.command("finetune")
def transfer_finetune_cmd(
    model: Annotated[Path, typer.Argument(help="A DQN folder from train-dqn.")],
    transform: OOpt = "1,0.5;-0.5,1",
    target: Annotated[
        str, typer.Option(help="Target scenario: a built-in name or a TOML file.")
    ] = "paper-skewed",
    episodes: Annotated[int, typer.Option(help="Fine-tuning episodes per run.")] = 20,
    seeds: Annotated[int, typer.Option(help="Seeds per arm (0..seeds-1).")] = 5,
    allow_nonsimilar: AllowOpt = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Report folder (default benchmarks/results/finetune-<model>-<target>)."),
    ] = None,
) -> None:
    """Transfer as initialisation (Theorem 1): fine-tune from transferred vs random weights (Fig. 6)."""
    from mpcq import load_policy
    from mpcq.scenario import load_scenario
    from mpcq.transfer import finetune_comparison, finetune_lines, write_finetune

    _warnings_to_console()
    if episodes < 1 or seeds < 1:
        raise MpcqInputError("--episodes and --seeds must be >= 1")
    policy = load_policy(model)
    tgt = load_scenario(target)
    out = out or Path("benchmarks") / "results" / f"finetune-{model.name}-{tgt.name}"
    with _progress() as bar:
        task = bar.add_task("fine-tuning", total=2 * seeds, info="")
        report, extras = finetune_comparison(
            policy,
            parse_matrix(transform, "--O"),
            tgt,
            episodes=episodes,
            seeds=seeds,
            allow_nonsimilar=allow_nonsimilar,
            progress=lambda done, total: bar.update(task, completed=done, info=f"run {done}/{total}"),
        )
    files = write_finetune(report, extras, out)
    console.print("\n".join(finetune_lines(report)[4:]))
    console.print("written: " + ", ".join(str(f) for f in files))


# ---------------------------------------------------------------------- bench
def _parse_horizons(text: str) -> list[int]:
    try:
        values = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise MpcqInputError(
            f"--horizon must be integers separated by commas, e.g. 1,2,3; got '{text}'"
        ) from None
    if not values or min(values) < 1:
        raise MpcqInputError(f"--horizon values must be >= 1, got '{text}'")
    return values


def _train_for(scenario: str, horizon: int, seed: int) -> Path:
    """generate -> generate --split test -> train-surrogate for one horizon (the defaults)."""
    from mpcq import dataset as ds
    from mpcq.scenario import load_scenario
    from mpcq.surrogate import TrainConfig, train_surrogate

    name = load_scenario(scenario).name
    train = ds.GenerationConfig(
        n=10_000, scenario=scenario, horizon=horizon, steps=50, perturb=ds.DEFAULT_TRAIN_PERTURB, seed=0
    )
    for config in (train, ds.test_split_config(scenario, horizon, seed=0)):
        path = default_dataset_path(name, horizon, config.split)
        if not path.exists():
            console.print(f"generating {path}")
            ds.generate(config, path, command=ds.command_line())
    out = Path("surrogates") / f"{name}-N{horizon}-default"
    console.print(f"training {out}")
    policy, _ = train_surrogate(default_dataset_path(name, horizon, "train"), TrainConfig(seed=seed))
    policy.save(out)
    return out


@app.command()
def bench(
    horizon: Annotated[str, typer.Option("--horizon", "-N", help="Horizon, or several: 1,2,3,5,8,10.")] = "3",
    scenario: ScenarioOpt = "paper",
    surrogate: Annotated[
        Path | None, typer.Option(help="Surrogate checkpoint (default surrogates/<scenario>-N<h>-default).")
    ] = None,
    train: Annotated[
        bool, typer.Option("--train", help="Generate data and train a surrogate where none exists.")
    ] = False,
    instances: Annotated[int, typer.Option(help="Instances per horizon.")] = 1000,
    solvers: Annotated[str, typer.Option(help="Comma-separated solvers.")] = ",".join(
        ("exact", "scip", "highs", "osqp-bnb", "gurobi", "daqp")
    ),
    budget: Annotated[float, typer.Option(help="Seconds per slow solver and horizon.")] = 10.0,
    seed: Annotated[int, typer.Option(help="Seed of the instance set.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Report folder (default benchmarks/results/bench-N<horizons>).")
    ] = None,
) -> None:
    """The surrogate against the exact solvers on one seeded instance set: latency, accuracy, regret."""
    from mpcq import bench as bench_mod
    from mpcq.dataset import command_line
    from mpcq.scenario import load_scenario
    from mpcq.solvers import SOLVERS
    from mpcq.surrogate import load_surrogate

    horizons = _parse_horizons(horizon)
    out = out or Path("benchmarks") / "results" / ("bench-N" + "-".join(map(str, horizons)))
    names = [name.strip() for name in solvers.split(",") if name.strip()]
    unknown = [name for name in names if name not in SOLVERS]
    if unknown:
        raise MpcqInputError(f"unknown solver '{unknown[0]}'; choose from {', '.join(SOLVERS)}")
    if instances < 4:
        raise MpcqInputError(f"--instances must be >= 4, got {instances}")
    if surrogate is not None and len(horizons) > 1:
        raise MpcqInputError(
            "--surrogate names one model: give one --horizon, or let bench find "
            "surrogates/<scenario>-N<h>-default for each"
        )
    sc = load_scenario(scenario)
    policies = {}
    for N in horizons:
        path = surrogate or Path("surrogates") / f"{sc.name}-N{N}-default"
        if not (path / "model.json").exists() and train and surrogate is None:
            path = _train_for(scenario, N, seed)
        if (path / "model.json").exists():
            policy = load_surrogate(path, scenario=sc)
            if policy.horizon != N:
                raise MpcqInputError(f"{path} learned the N={policy.horizon} law, not N={N}")
            policy.meta["path"] = str(path)
            policies[N] = policy
        else:
            if surrogate is not None:
                raise MpcqInputError(f"no surrogate at {surrogate}")
            console.print(
                f"[yellow]no surrogate for N={N} at {path}[/yellow]: train one with `mpcq generate "
                f"--n 10000 --horizon {N} && mpcq generate --split test --horizon {N} && mpcq "
                f"train-surrogate --horizon {N}`, or rerun with --train; benchmarking the solvers only"
            )
    with console.status("benchmarking") as status:
        report = bench_mod.run(
            sc,
            horizons,
            names,
            policies,
            instances,
            seed,
            budget,
            command_line(),
            log=lambda text: status.update(f"benchmarking {text}"),
        )
    files = bench_mod.write_report(report, out)
    table = Table(title=f"mpcq bench {sc.name}: median latency per decision (ratio to exact)")
    table.add_column("")
    for N in horizons:
        table.add_column(f"N={N}", justify="right")
    for name in report["horizons"][str(horizons[0])]["solvers"]:
        table.add_row(name, *(bench_mod.cell(report["horizons"][str(N)]["solvers"][name]) for N in horizons))
    surs = [report["horizons"][str(N)].get("surrogate", {}) for N in horizons]
    table.add_row(
        "surrogate", *("no model" if s.get("missing") else f"{s['median_us']:.1f} µs" for s in surs)
    )
    table.add_row(
        "  optimal-aware acc.",
        *("–" if s.get("missing") else f"{s['optimal_aware_accuracy']:.2%}" for s in surs),
    )
    table.add_row("  mean regret", *("–" if s.get("missing") else f"{s['mean_regret']:.4%}" for s in surs))
    table.add_row(
        "  closed loop / MPC",
        *(
            "–"
            if s.get("missing") or not s["closed_loop"]
            else f"{s['closed_loop']['dropout0']['ratio']:.3f}"
            for s in surs
        ),
    )
    console.print(table)
    console.print("written: " + ", ".join(str(f) for f in files))


@app.command()
def quickstart(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("benchmarks/results/quickstart"),
) -> None:
    """The whole pipeline on paper: generate 10 000 samples and the test split, train, bench at N = 3."""
    from mpcq import bench as bench_mod
    from mpcq.dataset import command_line
    from mpcq.evaluate import evaluate_policy
    from mpcq.scenario import load_scenario
    from mpcq.surrogate import load_surrogate

    start = time.perf_counter()
    path = _train_for("paper", 3, 0)
    policy = load_surrogate(path)
    policy.meta["path"] = str(path)
    sc = load_scenario("paper")
    with console.status("evaluating"):
        evaluate_policy(policy, default_dataset_path("paper", 3, "test"), out / "evaluation")
    with console.status("benchmarking") as status:
        report = bench_mod.run(
            sc,
            [3],
            list(bench_mod.DEFAULT_SOLVERS),
            {3: policy},
            1000,
            0,
            10.0,
            command_line(),
            log=lambda text: status.update(f"benchmarking {text}"),
        )
    files = bench_mod.write_report(report, out)
    console.print((out / "bench.md").read_text())
    console.print(
        f"done in {time.perf_counter() - start:.0f} s. Datasets: datasets/, model: {path}, evaluation: "
        f"{out / 'evaluation'}/report.md, benchmark: " + ", ".join(str(f) for f in files)
    )


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option(help="Folder for the figures, report.md, data and models.")] = Path(
        "figures"
    ),
    quick: Annotated[
        bool, typer.Option(help="Tiny sizes to check the pipeline (numbers mean nothing).")
    ] = False,
) -> None:
    """Regenerate every figure of the paper from scratch and a report beside the paper's numbers."""
    from mpcq.reproduce import STEPS
    from mpcq.reproduce import reproduce as run_all

    with _progress() as bar:
        task = bar.add_task("reproducing", total=STEPS, info="")
        state = {"done": 0}

        def step(text: str) -> None:
            bar.update(task, completed=state["done"], info=text)
            state["done"] += 1

        numbers = run_all(out, step, quick=quick)
    console.print((out / "report.md").read_text().split("\n\n**")[0])
    console.print(f"done in {numbers['seconds'] / 60:.1f} min: {out / 'report.md'}, figures {out}/fig*.png")


def main() -> None:
    """Console entry point: input errors become one line on stderr and exit code 2."""
    # usage errors (unknown option, bad type) are click's: it prints them and exits with 2 itself
    try:
        app()
    except MpcqInputError as err:
        print(f"mpcq: error: {err}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("mpcq: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
