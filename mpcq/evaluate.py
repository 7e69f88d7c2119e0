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
    tol = np.array([tie_tolerance(b) for b in best])
    optimal = chosen <= best + tol
    regret = (chosen - best) / np.maximum(np.abs(best), 1e-12)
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
) -> ClosedLoopComparison:
    """Run ``policy`` and ``MPC(sc, horizon)`` from ``starts`` unit-circle points (2-D)."""
    from mpcq.mpc import MPC
    from mpcq.simulate import simulate, unit_circle_points

    mpc = MPC(sc, horizon)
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
