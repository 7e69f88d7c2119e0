"""Chains of the main job: generate → train → score → evaluate → bench, with the defaults of
:mod:`mpcq.apps.paths` and :mod:`mpcq.data`, so every command that trains a model (``train-surrogate``,
``bench --train``, ``quickstart``) trains and records it the same way.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import mpcq.data as ds
from mpcq.apps.bench.runner import BenchConfig
from mpcq.apps.bench.runner import run as run_bench
from mpcq.apps.bench.timing import policy_latency
from mpcq.apps.paths import dataset_path, results_dir, surrogate_path
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, command_line
from mpcq.common.plots import plot_learning_curves
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios import BUILTIN_SCENARIOS
from mpcq.data.store import load_dataset
from mpcq.evaluate.closed_loop import closed_loop_report
from mpcq.evaluate.decisions import labelled_states, states_quality
from mpcq.evaluate.evaluation import evaluate_policy
from mpcq.evaluate.transfer import zero_shot_report
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.dagger import DaggerConfig, train_dagger
from mpcq.learn.rl.dqn import train_dqn
from mpcq.learn.rl.sb3 import load_sb3_policy
from mpcq.learn.surrogate import TrainConfig, train_surrogate
from mpcq.learn.transfer import check_transfer
from mpcq.loop.protocol import default_protocol

__all__ = [
    "SurrogateFit",
    "ensure_dataset",
    "ensure_test_split",
    "fit_surrogate",
    "quickstart",
    "score_test_split",
    "train_default_surrogate",
]

Log = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def ensure_dataset(config: Any, path: Path, log: Log = _quiet) -> Path:
    """``path`` if it exists, else the dataset of ``config`` generated there."""
    if not Path(path).exists():
        log(f"generating {path}")
        ds.generate(config, path, command=command_line())
    return Path(path)


def ensure_test_split(
    scenario: Scenario | str, horizon: int, path: Path | None = None, log: Log = _quiet
) -> Path:
    """The paper's test split (840 rows) of ``scenario`` at ``path`` (default
    :func:`~mpcq.apps.paths.dataset_path`), generated if missing. A scenario that is no built-in (or
    differs from the built-in of its name) is written beside it as ``<path>.scenario.toml``, so the
    dataset's provenance names a file that exists."""
    sc = load_scenario(scenario)
    path = Path(path or dataset_path(sc.name, horizon, "test"))
    if path.exists():
        return path
    spec = sc.name
    if spec not in BUILTIN_SCENARIOS or load_scenario(spec).fingerprint != sc.fingerprint:
        spec_path = path.with_suffix(".scenario.toml")
        with atomic_path(spec_path) as tmp:
            tmp.write_text(sc.to_toml())
        spec = str(spec_path)
    return ensure_dataset(ds.test_split_config(spec, horizon), path, log)


def score_test_split(policy: PatternPolicy, path: str | Path) -> dict:
    """A surrogate's scalar test figures on a labelled split (what its checkpoint records)."""
    quality = states_quality(policy, labelled_states(path, policy.scenario, policy.horizon))
    return {"path": str(path), **quality.summary()}


@dataclass(frozen=True)
class SurrogateFit:
    """A trained, scored and saved surrogate (:func:`fit_surrogate`)."""

    policy: PatternPolicy
    history: Any
    path: Path
    test: Path | None

    def to_markdown(self) -> str:
        m = self.policy.meta["metrics"]
        h = self.history
        lines = [
            f"Trained `{self.policy!r}` → `{self.path}`",
            "",
            "| | |",
            "|---|---|",
            f"| epochs | {len(h.loss)} (best {h.best_epoch + 1}), {h.seconds:.1f} s |",
            f"| train / val accuracy{' (per channel)' if 'val_pattern_match' in m else ''} | "
            f"{m['train_accuracy']:.2%} / {m['val_accuracy']:.2%} |",
        ]
        if "val_pattern_match" in m:
            lines.append(f"| val whole-pattern match | {m['val_pattern_match']:.2%} |")
        dagger = self.policy.meta["training"].get("dagger")
        if dagger:
            lines.append(
                f"| DAgger | {dagger['rounds']} rounds of {dagger['rows_per_round']} rows of its own loops; "
                f"rows trained on: {' → '.join(str(r) for r in dagger['rows_trained'])} |"
            )
        if "test" in m:
            t = m["test"]
            lines += [
                f"| test (optimal-aware) | {t['optimal_aware_accuracy']:.2%} on {t['rows']} rows of "
                f"`{t['path']}` |",
                f"| test regret mean / max | {t['mean_regret']:.4%} / {t['max_regret']:.2%} |",
            ]
        lat = m["latency"]
        lines.append(
            f"| latency | {lat['single_median_us']:.1f} µs per decision, "
            f"{lat['batch_per_s']:,.0f} decisions/s batched |"
        )
        return "\n".join(lines) + "\n"


def fit_surrogate(
    data: str | Path,
    config: Any = None,
    *,
    out: str | Path,
    test: str | Path | None = None,
    scenario: Scenario | str | None = None,
    horizon: int | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
    dagger: DaggerConfig | None = None,
    log: Callable[[str], None] | None = None,
) -> SurrogateFit:
    """Train a surrogate on ``data``, score it on ``test`` (if given), time it, save it to ``out``.

    The dataset is checked against ``scenario`` and ``horizon`` (when given) before any training.
    With ``dagger`` (rounds > 0) the training is :func:`~mpcq.learn.dagger.train_dagger`'s, its
    rounds' datasets kept in ``out/dagger``; ``log`` gets a line per round.
    """
    data = Path(data)
    if not data.exists():
        raise MpcqInputError(f"no dataset at {data}: make it with `mpcq generate --n 10000` or pass `data`")
    load_dataset(data, scenario=scenario, horizon=horizon)  # refuse a mismatched dataset before training
    if dagger is not None and dagger.rounds > 0:
        work = Path(out) / "dagger"
        policy, rounds = train_dagger(
            data, config or TrainConfig(), dagger, work=work, progress=progress, log=log
        )
        history = rounds.trainings[-1]
    else:
        policy, history = train_surrogate(data, config or TrainConfig(), progress=progress)
    if test is not None:  # past the alphabet the split's optimal patterns are the labels
        policy.meta["metrics"]["test"] = score_test_split(policy, test)
    policy.meta["metrics"]["latency"] = policy_latency(policy)
    policy.save(out)
    return SurrogateFit(policy, history, Path(out), None if test is None else Path(test))


def train_default_surrogate(scenario: str, horizon: int, seed: int = 0, log: Log = _quiet) -> Path:
    """``mpcq generate`` → ``generate --split test`` → ``train-surrogate`` with the defaults, for one
    horizon (datasets reused when present); returns the model folder."""
    name = load_scenario(scenario).name
    train = ensure_dataset(
        ds.train_split_config(scenario, horizon), dataset_path(name, horizon, "train"), log
    )
    test = ensure_test_split(scenario, horizon, dataset_path(name, horizon, "test"), log)
    out = surrogate_path(name, horizon)
    log(f"training {out}")
    fit_surrogate(train, TrainConfig(seed=seed), out=out, test=test)
    return out


def quickstart(out: str | Path, log: Log = _quiet) -> dict:
    """The main job on ``paper`` at N = 3: datasets, a default surrogate, its evaluation into
    ``out/evaluation`` and ``mpcq bench --horizon 3`` into ``out``. Returns the paths and reports."""
    start = time.perf_counter()
    out = Path(out)
    path = train_default_surrogate("paper", 3, 0, log)
    policy = load_policy(path, kinds=("surrogate",))
    policy.meta["path"] = str(path)
    log("evaluating")
    evaluation = evaluate_policy(policy, dataset_path("paper", 3, "test"), out / "evaluation")
    bench = run_bench(
        load_scenario("paper"), BenchConfig(horizons=(3,)), {3: policy}, command_line(), log=log
    )
    files = bench.write(out)
    return {
        "model": path,
        "evaluation": evaluation,
        "bench": bench,
        "files": files,
        "seconds": time.perf_counter() - start,
    }


def evaluate_model(
    model: str | Path,
    data: str | Path | None = None,
    out: str | Path | None = None,
    seed: int = 0,
    *,
    algo: str | None = None,
    scenario: Scenario | str | None = None,
) -> tuple[Any, Path]:
    """``mpcq evaluate``: load any policy folder, or a Stable-Baselines3 zip (``algo`` detected
    unless given; see :func:`mpcq.learn.rl.sb3.load_sb3_policy`), and evaluate it into ``out`` (default
    ``benchmarks/results/<model name>``). A surrogate is scored on ``data``, by default its
    scenario's test split; a DQN or an SB3 agent only in closed loop. ``scenario`` is checked
    against the one the model records (an SB3 zip saved with plain ``model.save`` records none and
    needs it). Returns ``(report, out)``."""
    model = Path(model)
    if model.suffix == ".zip":
        policy = load_sb3_policy(model, scenario, algo)
    elif algo is not None:
        raise MpcqInputError(f"`algo` is for Stable-Baselines3 zips; {model} is not a .zip")
    else:
        policy = load_policy(model, scenario)
    if data is None and policy.kind == "surrogate":
        data = dataset_path(policy.scenario.name, policy.horizon, "test")
        if not Path(data).exists():
            raise MpcqInputError(
                f"no dataset at {data}: make it with `mpcq generate --split test` or pass `data`"
            )
    out = Path(out) if out is not None else results_dir(model.stem if model.suffix == ".zip" else model.name)
    protocol = replace(default_protocol(policy.scenario), seed=seed)
    return evaluate_policy(policy, data, out, protocol=protocol), out


@dataclass(frozen=True)
class DQNFit:
    """A trained and saved DQN with its closed loop (:func:`fit_dqn`)."""

    policy: PatternPolicy
    history: Any
    path: Path
    closed_loop: Any  #: ClosedLoopReport, or None for n != 2

    def to_markdown(self) -> str:
        cfg = self.policy.meta["training"]
        lines = [
            f"Trained {cfg['episodes']} episodes in {self.history.seconds:.1f} s → `{self.path}` "
            f"(learning curve: `{self.path / 'learning_curve.png'}`)."
        ]
        if self.closed_loop is not None:
            lines += ["", self.closed_loop.to_markdown()]
        return "\n".join(lines) + "\n"


def fit_dqn(
    config: Any, out: str | Path, *, progress: Callable[[int, int, float], None] | None = None
) -> DQNFit:
    """``mpcq train-dqn``: train (Algorithm 1), compare the closed loop with the exact MPC (2-D
    scenarios), save the checkpoint and its learning-curve figure into ``out``."""
    import numpy as np

    sc = load_scenario(config.scenario)
    policy, history = train_dqn(config, progress=progress, scenario=sc)
    loop, yardstick = None, None
    if sc.n == 2:
        loop = closed_loop_report(policy)
        policy.meta["metrics"]["closed_loop"] = loop.to_dict()
        yardstick = next(iter(loop.nominal.yardsticks.items()))
    out = Path(out)
    policy.save(out)
    plot_learning_curves(
        {config.loss: np.array(history.returns)},
        out / "learning_curve.png",
        title=f"{config.loss} on {sc.name}, seed {config.seed}",
        test_costs={config.loss: np.array(history.eval_costs)} if history.eval_costs else None,
        test_episodes=np.array(history.eval_episodes),
        yardstick=yardstick,
    )
    return DQNFit(policy, history, out, loop)


def zero_shot(
    model: str | Path,
    O: Any,
    target: Scenario | str,
    *,
    mapper: str = "kdtree",
    allow_nonsimilar: bool = False,
    log: Log = _quiet,
) -> Any:
    """``mpcq transfer map``: a policy folder mapped to ``target`` (Lemma 1), measured. A surrogate
    is also scored on both systems' test splits, generated where missing."""
    policy = load_policy(model)
    policy.meta["path"] = str(model)
    tgt = load_scenario(target)
    data = {}
    if policy.kind == "surrogate":
        check_transfer(policy.scenario, O, tgt, allow_nonsimilar=allow_nonsimilar)  # refuse before work
        data = dict(
            source_data=ensure_test_split(policy.scenario, policy.horizon, log=log),
            target_data=ensure_test_split(tgt, policy.horizon, log=log),
        )
    return zero_shot_report(policy, O, tgt, mapper=mapper, allow_nonsimilar=allow_nonsimilar, **data)


def bench_policies(
    scenario: str,
    horizons: tuple[int, ...],
    surrogate: str | Path | None = None,
    train: bool = False,
    seed: int = 0,
    log: Log = _quiet,
    warn: Log = _quiet,
) -> dict:
    """The surrogate of each horizon for ``mpcq bench``: ``surrogate`` (one horizon only), else
    ``surrogates/<scenario>-N<h>-default``, trained by :func:`train_default_surrogate` when missing
    and ``train``; a horizon without one is warned about and benchmarked without a surrogate."""
    if surrogate is not None and len(horizons) > 1:
        raise MpcqInputError(
            "--surrogate names one model: give one --horizon, or let bench find "
            "surrogates/<scenario>-N<h>-default for each"
        )
    sc = load_scenario(scenario)
    policies = {}
    for N in horizons:
        path = Path(surrogate) if surrogate is not None else surrogate_path(sc.name, N)
        if not (path / "model.json").exists() and train and surrogate is None:
            path = train_default_surrogate(scenario, N, seed, log)
        if (path / "model.json").exists():
            policy = load_policy(path, scenario=sc, kinds=("surrogate",))
            if policy.horizon != N:
                raise MpcqInputError(f"{path} learned the N={policy.horizon} law, not N={N}")
            policy.meta["path"] = str(path)
            policies[N] = policy
        elif surrogate is not None:
            raise MpcqInputError(f"no surrogate at {surrogate}")
        else:
            warn(
                f"no surrogate for N={N} at {path}: train one with `mpcq generate --n 10000 --horizon {N} "
                f"&& mpcq generate --split test --horizon {N} && mpcq train-surrogate --horizon {N}`, or "
                "rerun with --train; benchmarking the solvers only"
            )
    return policies
