"""Decision quality: how often a policy's first move is optimal, and what the others cost.

* *Exact-label accuracy*: the policy's label equals the dataset's (canonical) label.
* *Optimal-aware accuracy* (docs/design.md §1): the best cost with the policy's first move is within the
  tie tolerance (:func:`~mpcq.core.optimality.tie_tolerance`) of ``J*``.
* *Regret* of a decision: (best cost with its first move − J*) / J*, computed by the exact solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mpcq.core.optimality import tie_tolerance
from mpcq.core.policy import Policy
from mpcq.core.scenario import Scenario
from mpcq.data.store import load_dataset, row_context, vectors
from mpcq.loop.mpc import MPC
from mpcq.solvers.status import OPTIMAL

__all__ = [
    "DecisionQuality",
    "LabelledStates",
    "dataset_quality",
    "decision_quality",
    "labelled_states",
    "score",
    "states_quality",
]


def score(chosen: np.ndarray, best: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each chosen first move is optimal (within the tie tolerance of ``J*``) and its
    relative regret ``(J(chosen) − J*) / J*`` (clipped at 0 against rounding)."""
    tol = np.array([tie_tolerance(b) for b in best])
    return chosen <= best + tol, np.maximum(chosen - best, 0.0) / np.maximum(np.abs(best), 1e-12)


# ---------------------------------------------------------------------- decisions
@dataclass(frozen=True)
class DecisionQuality:
    """How a policy's decisions on labelled states compare with the exact MPC's."""

    rows: int
    exact_label_accuracy: float
    optimal_aware_accuracy: float
    feasible: float  #: fraction of decisions that used available channels only
    mean_regret: float
    max_regret: float
    per_class: dict = field(default_factory=dict)  #: label -> {"rows", "optimal_aware"}
    confusion: list = field(default_factory=list, repr=False)  #: K × K counts, dataset label × prediction

    SUMMARY = ("rows", "exact_label_accuracy", "optimal_aware_accuracy", "mean_regret", "max_regret")

    def summary(self) -> dict[str, float]:
        """The scalar figures (what checkpoints and transfer reports record)."""
        return {key: getattr(self, key) for key in self.SUMMARY}

    def to_dict(self) -> dict:
        return {
            **self.summary(),
            "feasible": self.feasible,
            "per_class": {str(k): v for k, v in self.per_class.items()},
            "confusion": self.confusion,
        }

    @classmethod
    def from_dict(cls, data: dict) -> DecisionQuality:
        return cls(
            **{k: data[k] for k in (*cls.SUMMARY, "feasible")},
            per_class={int(k): v for k, v in data.get("per_class", {}).items()},
            confusion=data.get("confusion", []),
        )

    @staticmethod
    def table(named: dict[str, DecisionQuality]) -> list[str]:
        """Markdown table, one row per named set of decisions."""
        lines = [
            "| rows | exact-label acc. | optimal-aware acc. | mean regret | max regret | feasible |",
            "|---|---|---|---|---|---|",
        ]
        for name, q in named.items():
            lines.append(
                f"| {name} ({q.rows}) | {q.exact_label_accuracy:.2%} | {q.optimal_aware_accuracy:.2%} | "
                f"{q.mean_regret:.4%} | {q.max_regret:.2%} | {q.feasible:.0%} |"
            )
        return lines

    def per_class_table(self) -> list[str]:
        return [
            "| label | rows | accuracy |",
            "|---|---|---|",
            *(f"| {k} | {v['rows']} | {v['optimal_aware']:.2%} |" for k, v in self.per_class.items()),
        ]


def decision_quality(
    policy: Policy,
    sc: Scenario,
    horizon: int,
    x_qs: np.ndarray,
    x_ref: np.ndarray,
    labels: np.ndarray,
    masks: np.ndarray | None = None,
    *,
    patterns: np.ndarray | None = None,
    **general: Any,
) -> DecisionQuality:
    """Accuracy and regret of ``policy.act_batch`` on states with known optimal ``labels``;
    ``general`` holds per-row ``u_prev`` (B, m) and ``reference`` (B, N+1, p) of the general class.
    A policy past the alphabet (no labels: per-channel heads) is scored on its patterns
    (:meth:`~mpcq.MPC.first_pattern_cost`) against the optimal first ``patterns`` (B, m)."""
    if not policy.has_labels:
        return _pattern_quality(policy, sc, horizon, x_qs, x_ref, patterns, masks)
    pred = np.asarray(policy.act_batch(x_qs, x_ref, available=masks, **general))
    costs = MPC(sc, horizon).first_move_costs(x_qs, x_ref, available=masks, **general)
    best = costs.min(axis=1)
    chosen = costs[np.arange(len(pred)), pred]
    optimal, regret = score(chosen, best)
    K = costs.shape[1]
    per_class = {}
    for k in np.unique(labels):
        rows = labels == k
        per_class[int(k)] = {"rows": int(rows.sum()), "optimal_aware": float(optimal[rows].mean())}
    confusion = np.zeros((K, K), dtype=np.int64)
    np.add.at(confusion, (labels, pred), 1)
    return DecisionQuality(
        rows=int(len(pred)),
        exact_label_accuracy=float((pred == labels).mean()),
        optimal_aware_accuracy=float(optimal.mean()),
        feasible=float(np.isfinite(chosen).mean()),
        mean_regret=float(np.mean(regret)),
        max_regret=float(np.max(regret)),
        per_class=per_class,
        confusion=confusion.tolist(),
    )


def _pattern_quality(policy, sc, horizon, x_qs, x_ref, patterns, masks) -> DecisionQuality:
    """:func:`decision_quality` of a pattern policy: exact-label accuracy is the share of first
    patterns equal to the dataset's optimal one (no per-class table or confusion: no labels)."""
    pred = np.asarray(policy.act_pattern_batch(x_qs, x_ref, available=masks))
    mpc = MPC(sc, horizon)
    chosen = mpc.first_pattern_cost(x_qs, x_ref, pred, available=masks)
    optimal, regret = score(chosen, mpc.solve_batch(x_qs, x_ref, available=masks).cost)
    same = np.zeros(len(pred), bool) if patterns is None else np.all(pred == patterns, axis=1)
    return DecisionQuality(
        rows=int(len(pred)),
        exact_label_accuracy=float(same.mean()),
        optimal_aware_accuracy=float(optimal.mean()),
        feasible=float(np.isfinite(chosen).mean()),
        mean_regret=float(np.mean(regret[np.isfinite(regret)])) if np.isfinite(regret).any() else np.inf,
        max_regret=float(np.max(regret)),
    )


class LabelledStates(NamedTuple):
    """The labelled rows of a dataset (:func:`labelled_states`)."""

    x_qs: np.ndarray  #: (B, n)
    x_ref: np.ndarray | None  #: (B, n); None for a tracking scenario
    labels: np.ndarray  #: (B,) optimal first-move labels
    masks: np.ndarray | None  #: (B, m) channel masks (datasets made with dropout)
    perturbed: np.ndarray  #: (B,) off-path rows
    meta: dict  #: the dataset's metadata
    #: per-row keywords of the general class: ``u_prev`` (B, m), ``reference`` (B, N+1, p)
    general: dict = {}
    #: (B, m) optimal first patterns (the labels of a dataset past the alphabet, whose ``label`` is -1)
    patterns: np.ndarray | None = None

    def rows(
        self, which: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None, dict]:
        """``(x_qs, x_ref, labels, masks, general)`` of the selected rows."""
        x_ref = None if self.x_ref is None else self.x_ref[which]
        masks = None if self.masks is None else self.masks[which]
        general = {key: value[which] for key, value in self.general.items()}
        return self.x_qs[which], x_ref, self.labels[which], masks, general


def labelled_states(data: str | Path, sc: Scenario, horizon: int) -> LabelledStates:
    """The labelled rows of a dataset checked against ``sc`` and ``horizon``."""
    table, meta = load_dataset(data, scenario=sc, horizon=horizon)
    labels = table.column("label").to_numpy()
    patterns = vectors(table, "pattern") if "pattern" in table.column_names else None
    # past the alphabet every label is -1 and the optimal pattern is the label
    by_pattern = patterns is not None and not (labels >= 0).any()
    keep = table.column("status").to_numpy() == OPTIMAL if by_pattern else labels >= 0
    masks = vectors(table, "mask")[keep] if "mask" in table.column_names else None
    perturbed = (
        table.column("perturbed").to_numpy()[keep]
        if "perturbed" in table.column_names
        else np.zeros(int(keep.sum()), bool)
    )
    x_ref = vectors(table, "x_ref")[keep] if "x_ref" in table.column_names else None
    general = {key: value[keep] for key, value in row_context(table, horizon).items()}
    return LabelledStates(
        vectors(table, "x_qs")[keep],
        x_ref,
        labels[keep],
        masks,
        perturbed,
        meta,
        general,
        patterns[keep] if by_pattern else None,
    )


def states_quality(policy: Policy, states: LabelledStates, which: Any = slice(None)) -> DecisionQuality:
    """:func:`decision_quality` of ``policy`` on the selected rows of labelled ``states`` (their
    optimal patterns too, past the alphabet)."""
    x_qs, x_ref, labels, masks, general = states.rows(which)
    patterns = None if states.patterns is None else states.patterns[which]
    return decision_quality(
        policy, policy.scenario, policy.horizon, x_qs, x_ref, labels, masks, patterns=patterns, **general
    )


def dataset_quality(policy: Policy, data: str | Path) -> tuple[dict[str, DecisionQuality], dict]:
    """A surrogate's decisions on a labelled dataset, split into on-path and off-path rows, and the
    dataset's metadata."""
    states = labelled_states(data, policy.scenario, policy.horizon)
    out = {}
    for name, rows in (("on_path", ~states.perturbed), ("off_path", states.perturbed)):
        if rows.any():
            out[name] = states_quality(policy, states, rows)
    return out, states.meta
