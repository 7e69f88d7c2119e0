"""``mpcq evaluate``: a policy's whole evaluation against the exact MPC (decision quality on a test
split, per-class accuracy, confusion matrix, closed loops with and without dropout, figures), as one
:class:`EvaluationReport` with one renderer."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, check_schema, write_json
from mpcq.common.plots import plot_emulation, pyplot, save_figure
from mpcq.core.policy import Policy
from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.evaluate.decisions import DecisionQuality, dataset_quality
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.rl.sb3 import SB3Policy
from mpcq.learn.transfer import MappedPolicy
from mpcq.loop.protocol import ClosedLoopProtocol

__all__ = [
    "EvaluationReport",
    "evaluate_policy",
    "plot_confusion",
]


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

    plt = pyplot()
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


#: the policies that record their network's architecture (in ``meta``)
_WITH_ARCHITECTURE = (MLPPolicy, MappedPolicy, SB3Policy)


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
    :func:`~mpcq.loop.protocol.default_protocol`; none for tracking scenarios). Writes ``report.json``,
    ``report.md``, ``confusion.png`` (with data) and, for 2-D scenarios, ``closed_loop.png`` and
    ``closed_loop_dropout.png`` (the paper's Fig. 2(b) for a surrogate, Figs. 3(a) and 3(b) for a
    DQN) into ``out``; returns the report.
    """
    out = Path(out)
    sc = policy.scenario
    decisions: dict[str, DecisionQuality] = {}
    split = None
    if data is not None:
        if policy.kind != "surrogate":
            raise MpcqInputError(
                f"this policy ({policy.description}) learned no MPC law, so there are no optimal labels "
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
                    title=f"{policy.description} closed loop on {sc.name}"
                    + (", one channel dropped per step" if dropout else ""),
                )
    report = EvaluationReport(
        policy=policy.description,
        kind=policy.kind,
        scenario=sc.name,
        horizon=policy.horizon,
        model=policy.meta.get("architecture") if isinstance(policy, _WITH_ARCHITECTURE) else None,
        data=None if data is None else str(data),
        data_split=split,
        decisions=decisions,
        closed_loop=loop,
    )
    write_json(out / "report.json", report.to_dict())
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(report.to_markdown())
    return report
