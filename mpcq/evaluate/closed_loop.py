"""Closed-loop scoring: the policy and its exact-MPC yardsticks steer the quantised system under one
:class:`~mpcq.loop.protocol.ClosedLoopProtocol` (the paper's: 12 unit-circle starts × 70 steps),
under the same dropout sequence; tracking cost Σ‖e‖² (:class:`ClosedLoopReport`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpcq.common.io import check_schema
from mpcq.core.policy import Policy, SupportAware
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.paper import reward_matched
from mpcq.loop.mpc import MPC
from mpcq.loop.protocol import ClosedLoopProtocol, default_protocol
from mpcq.loop.rollout import Trajectory, total_cost

__all__ = [
    "ClosedLoopReport",
    "ClosedLoopRow",
    "closed_loop_report",
    "feasible_fraction",
    "yardsticks",
]


def feasible_fraction(runs: list[Trajectory]) -> float:
    """The fraction of runs whose every move used available channels only."""
    return float(np.mean([t.masks is None or bool(np.all(t.patterns[~t.masks] == 0)) for t in runs]))


def yardsticks(policy: Policy, sc: Scenario | None = None) -> dict[str, Any]:
    """The exact MPCs a policy's closed loop is compared with, the first being its own objective.

    A surrogate (or an MPC) follows the MPC law of its horizon, so that MPC is its yardstick. A DQN
    is rewarded with ``−‖e‖²``: its yardstick is the *reward-matched* MPC (``Q = P = I``, ``R = 0``)
    at N = 3; the paper-weights MPC at N = 3 is reported beside it (it spends fewer channels and
    tracks worse, so it is no yardstick for a policy rewarded on ``‖e‖²`` alone).
    """
    sc = sc or policy.scenario
    if policy.kind != "dqn":
        return {f"exact MPC N={policy.horizon}": MPC(sc, policy.horizon)}
    return {
        "reward-matched MPC N=3": MPC(reward_matched(sc), 3),
        "paper-weights MPC N=3": MPC(sc, 3),
    }


@dataclass(frozen=True)
class ClosedLoopRow:
    """The closed loop with ``dropout`` channels dropped at random per step."""

    dropout: int
    policy_cost: float  #: the policy's Σ‖e‖² over all starts
    yardsticks: dict[str, float]  #: each yardstick MPC's Σ‖e‖², same starts and masks
    feasible: float  #: fraction of the policy's runs whose every move was available
    #: the policy's decisions on states outside its training support (None: it records no support)
    out_of_support: int | None = None

    @property
    def ratio(self) -> float:
        """The policy's cost over its first (own-objective) yardstick's."""
        return self.policy_cost / next(iter(self.yardsticks.values()))

    def to_dict(self) -> dict:
        return {
            "dropout": self.dropout,
            "policy_cost": self.policy_cost,
            "yardsticks": dict(self.yardsticks),
            "ratio": self.ratio,
            "feasible": self.feasible,
            "out_of_support": self.out_of_support,
        }


@dataclass(frozen=True)
class ClosedLoopReport:
    """A policy's closed loop against its :func:`yardsticks`, with and without dropout.

    ``trajectories[k]`` are the policy's runs with ``k`` channels dropped (not serialised).
    """

    policy: (
        str  #: how the policy is named in tables (see :attr:`~mpcq.core.policy.PatternPolicy.description`)
    )
    scenario: str
    protocol: ClosedLoopProtocol
    rows: tuple[ClosedLoopRow, ...]
    trajectories: dict = field(default_factory=dict, repr=False, compare=False)

    SCHEMA = "mpcq-closed-loop/1"

    def at(self, dropout: int) -> ClosedLoopRow:
        """The row with ``dropout`` channels dropped per step."""
        for row in self.rows:
            if row.dropout == dropout:
                return row
        raise KeyError(f"no closed loop with {dropout} channels dropped")

    @property
    def nominal(self) -> ClosedLoopRow:
        """The row without dropout."""
        return self.at(0)

    @property
    def dropout_ratio(self) -> float | None:
        """The policy's cost with the most dropped channels over its cost without (if both ran)."""
        if len(self.rows) < 2:
            return None
        return self.rows[-1].policy_cost / self.rows[0].policy_cost

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "policy": self.policy,
            "scenario": self.scenario,
            "starts": self.protocol.starts,
            "steps": self.protocol.steps,
            "seed": self.protocol.seed,
            "rows": [row.to_dict() for row in self.rows],
            "dropout_ratio": self.dropout_ratio,
        }

    @classmethod
    def from_dict(cls, data: dict) -> ClosedLoopReport:
        check_schema(data, cls.SCHEMA, "closed-loop report")
        return cls(
            policy=data["policy"],
            scenario=data["scenario"],
            protocol=ClosedLoopProtocol(data["starts"], data["steps"], data["seed"]),
            rows=tuple(
                ClosedLoopRow(
                    r["dropout"],
                    r["policy_cost"],
                    dict(r["yardsticks"]),
                    r["feasible"],
                    r.get("out_of_support"),
                )
                for r in data["rows"]
            ),
        )

    def to_markdown(self) -> str:
        who = self.policy
        names = list(self.rows[0].yardsticks)
        lines = [
            f"Closed loop on {self.scenario}: {self.protocol.starts} starts on the unit circle (unit sphere "
            f"above 2-D) × "
            f"{self.protocol.steps} steps, tracking cost Σ‖e‖²; with dropout, the same random masks "
            "for every controller.",
            "",
            f"| channels dropped per step | {who} | "
            + " | ".join(names)
            + f" | {who} / {names[0]} | feasible |",
            "|---|---|" + "---|" * len(names) + "---|---|",
        ]
        for row in self.rows:
            lines.append(
                f"| {row.dropout} | {row.policy_cost:.4f} | "
                + " | ".join(f"{row.yardsticks[n]:.4f}" for n in names)
                + f" | {row.ratio:.3f} | {row.feasible:.0%} |"
            )
        if self.dropout_ratio is not None:
            lines += ["", f"{who} cost with dropout / without: {self.dropout_ratio:.3f}."]
        outside = [row for row in self.rows if row.out_of_support]
        if outside:
            lines += [
                "",
                f"{who} decided outside the support of its training inputs "
                + ", ".join(f"{row.out_of_support} times with {row.dropout} dropped" for row in outside)
                + " (extrapolation).",
            ]
        return "\n".join(lines)


def closed_loop_report(
    policy: Policy,
    sc: Scenario | None = None,
    *,
    protocol: ClosedLoopProtocol | None = None,
    dropouts: tuple[int, ...] = (0, 1),
) -> ClosedLoopReport:
    """Closed loop of ``policy`` and its :func:`yardsticks` with each number of dropped channels
    (those that leave at least one channel), all on ``sc`` (default the policy's scenario), under
    ``protocol`` (default :func:`~mpcq.loop.protocol.default_protocol`: the paper's on the plane)."""
    sc = sc or policy.scenario
    protocol = protocol or default_protocol(sc)
    refs = yardsticks(policy, sc)
    rows, trajectories = [], {}
    for dropout in dropouts:
        if dropout >= sc.m:
            continue
        before = policy.out_of_support if isinstance(policy, SupportAware) else None
        runs = protocol.run(policy, sc, dropout)
        outside = None if before is None else policy.out_of_support - before
        costs = {name: total_cost(protocol.run(mpc, sc, dropout)) for name, mpc in refs.items()}
        rows.append(ClosedLoopRow(dropout, total_cost(runs), costs, feasible_fraction(runs), outside))
        trajectories[dropout] = runs
    return ClosedLoopReport(policy.description, sc.name, protocol, tuple(rows), trajectories)
