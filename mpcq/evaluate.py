"""Evaluation of a policy against the exact MPC: accuracy, regret, closed loop, with and without dropout.

* *Exact-label accuracy*: the policy's label equals the dataset's (canonical) label.
* *Optimal-aware accuracy* (DESIGN.md §1): the best cost with the policy's first move is within
  ``1e-9 (1 + |J*|)`` of ``J*``.
* *Regret* of a decision: (best cost with its first move − J*) / J*, computed by the exact solver.
* *Closed loop*: the policy and the exact MPC steer the quantised system from the unit-circle test
  points for the same number of steps, under the same dropout sequence; tracking cost Σ‖e‖².
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.horizon import tie_tolerance
from mpcq.scenario import Scenario


def score(chosen: np.ndarray, best: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whether each chosen first move is optimal (within the tie tolerance of ``J*``) and its
    relative regret ``(J(chosen) − J*) / J*`` (clipped at 0 against rounding)."""
    tol = np.array([tie_tolerance(b) for b in best])
    return chosen <= best + tol, np.maximum(chosen - best, 0.0) / np.maximum(np.abs(best), 1e-12)


def decision_quality(
    policy: Any,
    sc: Scenario,
    horizon: int,
    x_qs: np.ndarray,
    x_ref: np.ndarray,
    labels: np.ndarray,
    masks: np.ndarray | None = None,
) -> dict:
    """Accuracy and regret of ``policy.act_batch`` on states with known optimal ``labels``."""
    from mpcq.mpc import MPC

    pred = np.asarray(policy.act_batch(x_qs, x_ref, available=masks))
    costs = MPC(sc, horizon).first_move_costs(x_qs, x_ref, available=masks)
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
    return {
        "rows": int(len(pred)),
        "exact_label_accuracy": float((pred == labels).mean()),
        "optimal_aware_accuracy": float(optimal.mean()),
        "feasible": float(np.isfinite(chosen).mean()),
        "mean_regret": float(np.mean(regret)),
        "max_regret": float(np.max(regret)),
        "per_class": per_class,
        "confusion": confusion.tolist(),
    }


@dataclass
class ClosedLoopComparison:
    """Tracking costs of a policy and the exact MPC from the same starts, same dropout."""

    policy_cost: float
    mpc_cost: float
    feasible: float
    policy_trajectories: list
    mpc_trajectories: list

    @property
    def ratio(self) -> float:
        return self.policy_cost / self.mpc_cost


def closed_loop(
    policy: Any,
    sc: Scenario,
    horizon: int,
    *,
    starts: int = 12,
    steps: int = 70,
    dropout: int = 0,
    seed: int = 0,
    reference: Any = None,
) -> ClosedLoopComparison:
    """Run ``policy`` and an exact MPC from ``starts`` unit-circle points (2-D), same dropout.

    ``reference`` is the MPC to compare with (default ``MPC(sc, horizon)``; e.g. the reward-matched
    ``MPC(reward_matched(sc), 3)`` for a DQN). Both run on ``sc``'s dynamics.
    """
    from mpcq.mpc import MPC
    from mpcq.simulate import simulate, unit_circle_points

    mpc = reference if reference is not None else MPC(sc, horizon)
    pol_runs, mpc_runs = [], []
    for i, x0 in enumerate(unit_circle_points(starts)):
        pol_runs.append(simulate(sc, policy, x0, steps, dropout=dropout, seed=seed + i))
        mpc_runs.append(simulate(sc, mpc, x0, steps, dropout=dropout, seed=seed + i))
    feasible = 1.0
    if dropout:
        ok = [np.all(t.patterns[~t.masks] == 0) for t in pol_runs]
        feasible = float(np.mean(ok))
    return ClosedLoopComparison(
        policy_cost=float(sum(t.tracking_cost for t in pol_runs)),
        mpc_cost=float(sum(t.tracking_cost for t in mpc_runs)),
        feasible=feasible,
        policy_trajectories=pol_runs,
        mpc_trajectories=mpc_runs,
    )


def plot_confusion(confusion: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Confusion matrix (row-normalised, log colour scale) of labels vs predictions."""
    from mpcq.plots import _pyplot, save_figure

    plt = _pyplot()
    conf = np.asarray(confusion, float)
    used = np.flatnonzero(conf.sum(axis=0) + conf.sum(axis=1))
    sub = conf[np.ix_(used, used)]
    norm = sub / np.maximum(sub.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(6, 5))
    from matplotlib.colors import LogNorm

    im = ax.imshow(np.where(norm > 0, norm, np.nan), cmap="viridis", norm=LogNorm(vmin=1e-3, vmax=1))
    ax.set_xticks(range(len(used)), [str(k) for k in used], fontsize=7)
    ax.set_yticks(range(len(used)), [str(k) for k in used], fontsize=7)
    ax.set_xlabel("predicted label")
    ax.set_ylabel("optimal label (dataset)")
    fig.colorbar(im, ax=ax, label="fraction of the row")
    ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def evaluate_policy(
    policy: Any,
    data: str | Path,
    out: str | Path,
    *,
    closed_loop_steps: int = 70,
    starts: int = 12,
    seed: int = 0,
) -> dict:
    """The full report of ``mpcq evaluate-surrogate``: decisions on ``data`` and closed loop.

    Writes ``report.json``, ``report.md``, ``confusion.png`` and (2-D scenarios) ``closed_loop.png``
    and ``closed_loop_dropout.png`` into ``out``; returns the report.
    """
    import json

    from mpcq.dataset import load_dataset, vectors
    from mpcq.io import atomic_path
    from mpcq.plots import plot_emulation

    out = Path(out)
    sc = policy.scenario
    table, meta = load_dataset(data, scenario=sc, horizon=policy.horizon)
    labels = table.column("label").to_numpy()
    keep = labels >= 0
    x_qs, x_ref = vectors(table, "x_qs")[keep], vectors(table, "x_ref")[keep]
    masks = vectors(table, "mask")[keep] if "mask" in table.column_names else None
    perturbed = (
        table.column("perturbed").to_numpy()[keep]
        if "perturbed" in table.column_names
        else np.zeros(int(keep.sum()), bool)
    )
    report: dict[str, Any] = {
        "model": policy.meta.get("architecture"),
        "data": str(data),
        "data_split": meta["split"],
        "horizon": policy.horizon,
        "scenario": sc.name,
        "decisions": {},
    }
    for name, rows in (("on_path", ~perturbed), ("off_path", perturbed)):
        if rows.any():
            report["decisions"][name] = decision_quality(
                policy,
                sc,
                policy.horizon,
                x_qs[rows],
                x_ref[rows],
                labels[keep][rows],
                None if masks is None else masks[rows],
            )
    first = next(iter(report["decisions"].values()))
    plot_confusion(
        np.array(first["confusion"]),
        out / "confusion.png",
        title=f"{sc.name}, N={policy.horizon}: {Path(str(data)).name}",
    )
    if sc.n == 2:
        for dropout, fig in ((0, "closed_loop.png"), (1, "closed_loop_dropout.png")):
            if dropout >= sc.m:
                continue
            comp = closed_loop(
                policy, sc, policy.horizon, starts=starts, steps=closed_loop_steps, dropout=dropout, seed=seed
            )
            key = "closed_loop" if dropout == 0 else "closed_loop_dropout1"
            report[key] = {
                "starts": starts,
                "steps": closed_loop_steps,
                "dropout": dropout,
                "policy_tracking_cost": comp.policy_cost,
                "mpc_tracking_cost": comp.mpc_cost,
                "ratio": comp.ratio,
                "feasible_fraction": comp.feasible,
            }
            plot_emulation(
                comp.policy_trajectories,
                out / fig,
                title=f"surrogate closed loop (N={policy.horizon}"
                + (", one channel dropped per step)" if dropout else ")"),
            )
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(render_report(report))
    return report


def render_report(report: dict) -> str:
    """Markdown summary of :func:`evaluate_policy`'s report."""
    lines = [
        f"# Surrogate evaluation: {report['scenario']}, N = {report['horizon']}",
        "",
        f"Data: `{report['data']}` ({report['data_split']} split). Model: {report['model']}.",
        "",
        "| rows | exact-label acc. | optimal-aware acc. | mean regret | max regret | feasible |",
        "|---|---|---|---|---|---|",
    ]
    for name, q in report["decisions"].items():
        lines.append(
            f"| {name} ({q['rows']}) | {q['exact_label_accuracy']:.2%} | "
            f"{q['optimal_aware_accuracy']:.2%} | {q['mean_regret']:.4%} | {q['max_regret']:.2%} | "
            f"{q['feasible']:.0%} |"
        )
    for name, q in report["decisions"].items():
        lines += [
            "",
            f"Per-class optimal-aware accuracy ({name}):",
            "",
            "| label | rows | accuracy |",
            "|---|---|---|",
        ]
        lines += [f"| {k} | {v['rows']} | {v['optimal_aware']:.2%} |" for k, v in q["per_class"].items()]
    for key in ("closed_loop", "closed_loop_dropout1"):
        if key in report:
            c = report[key]
            lines += [
                "",
                f"Closed loop ({c['starts']} unit-circle starts × {c['steps']} steps, "
                f"{c['dropout']} channel(s) dropped per step, same dropout sequence for both): "
                f"surrogate Σ‖e‖² = {c['policy_tracking_cost']:.4f}, exact MPC "
                f"{c['mpc_tracking_cost']:.4f}, ratio {c['ratio']:.4f}; feasible decisions "
                f"{c['feasible_fraction']:.0%}.",
            ]
    lines.append("")
    return "\n".join(lines)
