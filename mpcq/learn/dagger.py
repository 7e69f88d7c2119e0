"""DAgger: a surrogate trained again on the states its own closed loop visits, labelled by the MPC.

A surrogate trained on the exact MPC's trajectories (and rows pushed off them) is judged on the
trajectories *it* drives, which drift to states the exact loop never visits; where its moves differ
the error compounds. DAgger (Ross, Gordon & Bagnell, 2011) closes that gap by imitation on the
learner's own distribution: train, let the policy drive fresh trajectories from the same kind of
starts (the base dataset's: split, steps, off-path rows), label every visited state with the exact
MPC (``mpcq generate`` with a ``driver``, :class:`~mpcq.data.config.GenerationConfig`), add those
rows to the data, train again; ``rounds`` times. Each round's rows and the aggregate are datasets
like any other (provenance, schema), kept under ``work``.

:class:`DaggerConfig` holds the schedule; :func:`train_dagger` is the loop, top to bottom.

Examples
--------
>>> DaggerConfig(rounds=2, rows=4000).rows
4000
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.data.config import GenerationConfig
from mpcq.data.runners import generate
from mpcq.data.store import merge_datasets, read_metadata
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.surrogate import TrainConfig, TrainingHistory, train_surrogate

__all__ = ["DaggerConfig", "DaggerHistory", "base_generation", "policy_identity", "train_dagger"]


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger's schedule for :func:`train_dagger`; validated when built."""

    rounds: int = 2  #: rounds of the policy's own closed loops after the first training (0: none)
    #: rows per round, in trajectories like the base dataset's (starts, steps, off-path rows)
    rows: int = 5000
    #: seed of round 1's starts and perturbations (round r: seed + r - 1), apart from the base set's
    seed: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.rounds, int) or self.rounds < 0:
            raise MpcqInputError(f"DAgger `rounds` must be an integer >= 0, got {self.rounds!r}")
        if not isinstance(self.rows, int) or self.rows < 1:
            raise MpcqInputError(f"DAgger `rows` must be a positive integer, got {self.rows!r}")


@dataclass
class DaggerHistory:
    """What :func:`train_dagger` did: each training's history and each round's dataset."""

    trainings: list[TrainingHistory] = field(default_factory=list)  #: the first training, then one per round
    datasets: list[Path] = field(default_factory=list)  #: the base dataset, then each round's driven rows
    rows: list[int] = field(default_factory=list)  #: rows trained on at each training
    seconds: list[float] = field(default_factory=list)  #: each round's generation time (s)


def policy_identity(policy: MLPPolicy) -> str:
    """A policy's description and a hash of its weights: what a driven dataset records as its driver."""
    digest = hashlib.sha256()
    for W, b in policy.layers:
        digest.update(np.ascontiguousarray(W).tobytes())
        digest.update(np.ascontiguousarray(b).tobytes())
    return f"{policy.description} {digest.hexdigest()[:16]}"


def base_generation(data: str | Path) -> GenerationConfig:
    """The generation settings of a training dataset, from its provenance (what each DAgger round
    reuses: scenario, horizon, solver, steps, off-path rows, dropout)."""
    meta = read_metadata(data)
    if meta["split"] != "train":
        raise MpcqInputError(f"{data} is a {meta['split']} split; DAgger starts from a training dataset")
    if meta.get("measurement") is not None:
        raise MpcqInputError(f"{data} carries estimates (measure): DAgger drives with true states only")
    solver = meta["solver"]
    return GenerationConfig(
        scenario=meta["scenario"]["name"],
        scenario_data=meta["scenario"],
        horizon=int(meta["horizon"]),
        solver=solver["name"],
        time_limit=solver["time_limit"],
        steps=int(meta["steps"]),
        perturb=float(meta["perturb"]),
        dropout=int(meta["dropout"]),
        keep_unsolved=bool(meta["keep_unsolved"]),
    )


def train_dagger(
    data: str | Path,
    train: TrainConfig = TrainConfig(),
    dagger: DaggerConfig = DaggerConfig(),
    *,
    work: str | Path,
    progress: Callable[[int, int, dict], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> tuple[MLPPolicy, DaggerHistory]:
    """Train on ``data``, then ``dagger.rounds`` times: drive fresh trajectories with the policy,
    label their states with the MPC, add them, train again (see the module docs).

    ``work`` receives ``round-<r>.parquet`` (each round's driven rows) and ``train-<r>.parquet``
    (the aggregate trained on). The policy's metadata records the rounds. ``progress`` is each
    training's epoch callback (as :func:`~mpcq.learn.surrogate.train_surrogate`'s), ``log`` gets a
    line per round.
    """
    say = log or (lambda message: None)
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    base = base_generation(data)
    history = DaggerHistory(datasets=[Path(data)])
    policy, fit = train_surrogate(data, train, progress=progress)
    history.trainings.append(fit)
    history.rows.append(int(policy.meta["dataset"]["rows"]))
    say(f"trained on {history.rows[-1]} rows")
    for r in range(1, dagger.rounds + 1):
        config = replace(base, n=dagger.rows, seed=dagger.seed + r - 1, driver=policy_identity(policy))
        driven = work / f"round-{r}.parquet"
        report = generate(config, driven, driver=policy)
        history.datasets.append(driven)
        history.seconds.append(report.seconds)
        aggregate = work / f"train-{r}.parquet"
        rows = merge_datasets(history.datasets, aggregate)
        say(
            f"round {r}: {report.rows} rows of the policy's own loops in {report.seconds:.0f} s; "
            f"training on {rows}"
        )
        policy, fit = train_surrogate(aggregate, train, progress=progress)
        history.trainings.append(fit)
        history.rows.append(rows)
    policy.meta["training"]["dagger"] = {
        "rounds": dagger.rounds,
        "rows_per_round": dagger.rows,
        "seed": dagger.seed,
        "datasets": [str(p) for p in history.datasets],
        "rows_trained": history.rows,
    }
    return policy, history
