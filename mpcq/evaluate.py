"""Evaluation of a policy against the exact MPC: accuracy, regret, closed loop, with and without dropout.

* *Exact-label accuracy*: the policy's label equals the dataset's (canonical) label.
* *Optimal-aware accuracy* (DESIGN.md §1): the best cost with the policy's first move is within
  ``1e-9 (1 + |J*|)`` of ``J*``.
* *Regret* of a decision: (best cost with its first move − J*) / J*, computed by the exact solver.
* *Closed loop*: the policy and its exact-MPC yardsticks steer the quantised system under one
  :class:`~mpcq.simulate.ClosedLoopProtocol` (the paper's: 12 unit-circle starts × 70 steps), under
  the same dropout sequence; tracking cost Σ‖e‖².

Each result is one typed report with one renderer: :class:`DecisionQuality`,
:class:`ClosedLoopReport` and :class:`EvaluationReport` (``mpcq evaluate``), each with
``to_dict()`` (JSON, with a ``schema`` tag where it is written as a file) and ``to_markdown()``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mpcq.horizon import tie_tolerance
from mpcq.io import check_schema, write_json
from mpcq.policy import Policy, describe
from mpcq.scenario import Scenario
from mpcq.simulate import ClosedLoopProtocol, Trajectory, default_protocol

__all__ = [
    "ClosedLoopReport",
    "ClosedLoopRow",
    "DecisionQuality",
    "EvaluationReport",
    "closed_loop_report",
    "decision_quality",
    "evaluate_policy",
    "score",
    "states_quality",
    "yardsticks",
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
    from mpcq.mpc import MPC

    if not getattr(policy, "has_labels", True):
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
    from mpcq.mpc import MPC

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
    from mpcq.dataset import load_dataset, row_context, vectors

    table, meta = load_dataset(data, scenario=sc, horizon=horizon)
    labels = table.column("label").to_numpy()
    patterns = vectors(table, "pattern") if "pattern" in table.column_names else None
    # past the alphabet every label is -1 and the optimal pattern is the label
    by_pattern = patterns is not None and not (labels >= 0).any()
    keep = table.column("status").to_numpy() == "optimal" if by_pattern else labels >= 0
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


# ---------------------------------------------------------------------- closed loop
def total_cost(runs: list[Trajectory]) -> float:
    """Σ‖e‖² over all runs."""
    return float(sum(t.tracking_cost for t in runs))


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
    from mpcq.mpc import MPC
    from mpcq.scenario import reward_matched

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

    policy: str  #: how the policy is named in tables (see :func:`mpcq.policy.describe`)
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
    ``protocol`` (default :func:`~mpcq.simulate.default_protocol`: the paper's on the plane)."""
    sc = sc or policy.scenario
    protocol = protocol or default_protocol(sc)
    refs = yardsticks(policy, sc)
    rows, trajectories = [], {}
    for dropout in dropouts:
        if dropout >= sc.m:
            continue
        before = getattr(policy, "out_of_support", None)
        runs = protocol.run(policy, sc, dropout)
        outside = None if before is None else policy.out_of_support - before
        costs = {name: total_cost(protocol.run(mpc, sc, dropout)) for name, mpc in refs.items()}
        rows.append(ClosedLoopRow(dropout, total_cost(runs), costs, feasible_fraction(runs), outside))
        trajectories[dropout] = runs
    return ClosedLoopReport(describe(policy), sc.name, protocol, tuple(rows), trajectories)


# ---------------------------------------------------------------------- mpcq evaluate
@dataclass(frozen=True)
class EvaluationReport:
    """``mpcq evaluate``: a policy's decisions on a labelled dataset (surrogates) and its closed loop."""

    policy: str
    kind: str
    scenario: str
    horizon: int
    model: Any  #: the checkpoint's architecture record
    data: str | None = None
    data_split: str | None = None
    decisions: dict[str, DecisionQuality] = field(default_factory=dict)
    closed_loop: ClosedLoopReport | None = None

    SCHEMA = "mpcq-evaluation/1"

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "policy": self.policy,
            "kind": self.kind,
            "scenario": self.scenario,
            "horizon": self.horizon,
            "model": self.model,
            "data": self.data,
            "data_split": self.data_split,
            "decisions": {name: q.to_dict() for name, q in self.decisions.items()},
            "closed_loop": None if self.closed_loop is None else self.closed_loop.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> EvaluationReport:
        check_schema(data, cls.SCHEMA, "evaluation report")
        loop = data.get("closed_loop")
        return cls(
            policy=data["policy"],
            kind=data["kind"],
            scenario=data["scenario"],
            horizon=data["horizon"],
            model=data["model"],
            data=data["data"],
            data_split=data["data_split"],
            decisions={k: DecisionQuality.from_dict(v) for k, v in data["decisions"].items()},
            closed_loop=None if loop is None else ClosedLoopReport.from_dict(loop),
        )

    def to_markdown(self) -> str:
        lines = [f"# {self.policy} evaluation: {self.scenario}", "", f"Model: {_model_text(self.model)}."]
        if self.decisions:
            lines += ["", f"Data: `{self.data}` ({self.data_split} split).", ""]
            lines += DecisionQuality.table(self.decisions)
        for name, q in self.decisions.items():
            if q.per_class:  # none past the alphabet (no labels)
                lines += ["", f"Per-class optimal-aware accuracy ({name}):", "", *q.per_class_table()]
        if self.closed_loop is not None:
            lines += ["", self.closed_loop.to_markdown()]
        return "\n".join(lines) + "\n"


_ACTIVATIONS = {"relu": "ReLU", "tanh": "tanh"}


def _model_text(model: Any) -> str:
    """``128×128 ReLU MLP (default), 8 inputs, 25 outputs`` from a checkpoint's architecture record."""
    if not isinstance(model, dict) or "hidden" not in model:
        return str(model)
    widths = "×".join(map(str, model["hidden"]))
    return (
        f"{widths} {_ACTIVATIONS.get(model.get('activation'), model.get('activation'))} "
        f"{model.get('type', 'mlp').upper()} "
        f"({model.get('name', '')}), {model.get('inputs')} inputs, {model.get('outputs')} outputs"
    )


def plot_confusion(confusion: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Confusion matrix (row-normalised, log colour scale) of labels vs predictions."""
    from matplotlib.colors import LogNorm

    from mpcq.plots import _pyplot, save_figure

    plt = _pyplot()
    conf = np.asarray(confusion, float)
    used = np.flatnonzero(conf.sum(axis=0) + conf.sum(axis=1))
    sub = conf[np.ix_(used, used)]
    norm = sub / np.maximum(sub.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(6, 5))
    im = ax.imshow(np.where(norm > 0, norm, np.nan), cmap="viridis", norm=LogNorm(vmin=1e-3, vmax=1))
    ax.set_xticks(range(len(used)), [str(k) for k in used], fontsize=7)
    ax.set_yticks(range(len(used)), [str(k) for k in used], fontsize=7)
    ax.set_xlabel("predicted label")
    ax.set_ylabel("optimal label (dataset)")
    fig.colorbar(im, ax=ax, label="fraction of the row")
    ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def evaluate_policy(
    policy: Policy,
    data: str | Path | None,
    out: str | Path,
    *,
    protocol: ClosedLoopProtocol | None = None,
) -> EvaluationReport:
    """The report of ``mpcq evaluate``: decisions on ``data`` (if given) and the closed loop.

    Decisions (accuracy, regret, confusion) need a labelled dataset and a policy that learned an MPC
    law (a surrogate). The closed loop runs the policy under ``protocol`` with no channel and with
    one channel dropped per step, against its :func:`yardsticks` (default protocol:
    :func:`~mpcq.simulate.default_protocol`; none for tracking scenarios). Writes ``report.json``,
    ``report.md``, ``confusion.png`` (with data) and, for 2-D scenarios, ``closed_loop.png`` and
    ``closed_loop_dropout.png`` (the paper's Fig. 2(b) for a surrogate, Figs. 3(a) and 3(b) for a
    DQN) into ``out``; returns the report.
    """
    from mpcq.errors import MpcqInputError
    from mpcq.io import atomic_path
    from mpcq.plots import plot_emulation

    out = Path(out)
    sc = policy.scenario
    decisions: dict[str, DecisionQuality] = {}
    split = None
    if data is not None:
        if policy.kind != "surrogate":
            raise MpcqInputError(
                f"this policy ({describe(policy)}) learned no MPC law, so there are no optimal labels "
                "to score it on: drop --data to evaluate its closed loop"
            )
        decisions, meta = dataset_quality(policy, data)
        if not decisions:
            raise MpcqInputError(f"{data} has no optimally labelled rows to score the policy on")
        split = meta["split"]
        confusion = next(iter(decisions.values())).confusion
        if confusion:  # a label confusion matrix (none past the alphabet: patterns, no labels)
            plot_confusion(
                np.array(confusion),
                out / "confusion.png",
                title=f"{sc.name}, N={policy.horizon}: {Path(str(data)).name}",
            )
    loop = None
    if not sc.tracking:
        loop = closed_loop_report(policy, protocol=protocol)
        for dropout, fig in ((0, "closed_loop.png"), (1, "closed_loop_dropout.png")):
            if sc.n == 2 and dropout in loop.trajectories:
                plot_emulation(
                    loop.trajectories[dropout],
                    out / fig,
                    title=f"{describe(policy)} closed loop on {sc.name}"
                    + (", one channel dropped per step" if dropout else ""),
                )
    report = EvaluationReport(
        policy=describe(policy),
        kind=policy.kind,
        scenario=sc.name,
        horizon=policy.horizon,
        model=getattr(policy, "meta", {}).get("architecture"),
        data=None if data is None else str(data),
        data_split=split,
        decisions=decisions,
        closed_loop=loop,
    )
    write_json(out / "report.json", report.to_dict())
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report.to_markdown())
    return report
