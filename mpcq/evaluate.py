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


def tracking_runs(controller: Any, sc: Scenario, *, starts: int, steps: int, dropout: int, seed: int) -> list:
    """Closed-loop runs of ``controller`` (a policy or an MPC) from ``starts`` unit-circle points.

    Start ``i`` draws its dropout from ``seed + i``, so two controllers see the same masks.
    """
    from mpcq.simulate import simulate, unit_circle_points

    return [
        simulate(sc, controller, x0, steps, dropout=dropout, seed=seed + i)
        for i, x0 in enumerate(unit_circle_points(starts))
    ]


def total_cost(runs: list) -> float:
    """Σ‖e‖² over all runs."""
    return float(sum(t.tracking_cost for t in runs))


def feasible_fraction(runs: list) -> float:
    """The fraction of runs whose every move used available channels only."""
    return float(np.mean([t.masks is None or bool(np.all(t.patterns[~t.masks] == 0)) for t in runs]))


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

    mpc = reference if reference is not None else MPC(sc, horizon)
    runs = dict(starts=starts, steps=steps, dropout=dropout, seed=seed)
    pol_runs = tracking_runs(policy, sc, **runs)
    mpc_runs = tracking_runs(mpc, sc, **runs)
    return ClosedLoopComparison(
        policy_cost=total_cost(pol_runs),
        mpc_cost=total_cost(mpc_runs),
        feasible=feasible_fraction(pol_runs),
        policy_trajectories=pol_runs,
        mpc_trajectories=mpc_runs,
    )


def yardsticks(policy: Any, sc: Scenario | None = None) -> dict[str, Any]:
    """The exact MPCs a policy's closed loop is compared with, the first being its own objective.

    A surrogate learned the MPC law of its horizon, so that MPC is its yardstick. A DQN (horizon 0)
    is rewarded with ``−‖e‖²``: its yardstick is the *reward-matched* MPC (``Q = P = I``, ``R = 0``)
    at N = 3; the paper-weights MPC at N = 3 is reported beside it (it spends fewer channels and
    tracks worse, so it is no yardstick for a policy rewarded on ``‖e‖²`` alone).
    """
    from mpcq.mpc import MPC
    from mpcq.scenario import reward_matched

    sc = sc or policy.scenario
    if policy.horizon > 0:
        return {f"exact MPC N={policy.horizon}": MPC(sc, policy.horizon)}
    return {
        "reward-matched MPC N=3": MPC(reward_matched(sc), 3),
        "paper-weights MPC N=3": MPC(sc, 3),
    }


def closed_loop_report(
    policy: Any,
    sc: Scenario | None = None,
    *,
    starts: int = 12,
    steps: int = 70,
    seed: int = 0,
    dropouts: tuple[int, ...] = (0, 1),
) -> tuple[dict, dict]:
    """Closed loop of ``policy`` and its :func:`yardsticks` with each number of dropped channels.

    Returns ``(report, trajectories)``: ``report["dropout<k>"]`` holds the policy's Σ‖e‖², each
    yardstick's, the ratio to the first yardstick and the fraction of runs whose every move was
    available; ``report["dropout_ratio"]`` is the policy's cost with the most dropped channels over
    its cost without. ``trajectories[k]`` are the policy's runs.
    """
    sc = sc or policy.scenario
    refs = yardsticks(policy, sc)
    report: dict[str, Any] = {"starts": starts, "steps": steps, "seed": seed}
    trajectories = {}
    for dropout in dropouts:
        if dropout >= sc.m:
            continue
        runs = dict(starts=starts, steps=steps, dropout=dropout, seed=seed)
        pol = tracking_runs(policy, sc, **runs)
        costs = {name: total_cost(tracking_runs(mpc, sc, **runs)) for name, mpc in refs.items()}
        report[f"dropout{dropout}"] = {
            "dropout": dropout,
            "policy_tracking_cost": total_cost(pol),
            "yardsticks": costs,
            "ratio": total_cost(pol) / next(iter(costs.values())),
            "feasible_fraction": feasible_fraction(pol),
        }
        trajectories[dropout] = pol
    done = [k for k in dropouts if f"dropout{k}" in report]
    if len(done) > 1:
        report["dropout_ratio"] = (
            report[f"dropout{max(done)}"]["policy_tracking_cost"]
            / report[f"dropout{min(done)}"]["policy_tracking_cost"]
        )
    return report, trajectories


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
    data: str | Path | None,
    out: str | Path,
    *,
    closed_loop_steps: int = 70,
    starts: int = 12,
    seed: int = 0,
) -> dict:
    """The report of ``mpcq evaluate``: decisions on ``data`` (if given) and the closed loop.

    Decisions (accuracy, regret, confusion) need a labelled dataset and a policy that learned an MPC
    law (a surrogate). The closed loop runs the policy from the unit-circle test points with no
    channel and with one channel dropped per step, against its :func:`yardsticks`. Writes
    ``report.json``, ``report.md``, ``confusion.png`` (with data) and, for 2-D scenarios,
    ``closed_loop.png`` and ``closed_loop_dropout.png`` (the paper's Fig. 2(b) for a surrogate,
    Figs. 3(a) and 3(b) for a DQN) into ``out``; returns the report.
    """
    import json

    from mpcq.io import atomic_path
    from mpcq.plots import plot_emulation

    out = Path(out)
    sc = policy.scenario
    kind = "DQN" if policy.meta.get("kind") == "mpcq-dqn" else "surrogate"
    report: dict[str, Any] = {
        "kind": kind,
        "model": policy.meta.get("architecture"),
        "data": None if data is None else str(data),
        "horizon": policy.horizon,
        "scenario": sc.name,
        "decisions": {},
    }
    if data is not None:
        report.update(_decisions(policy, data, out))
    if sc.n == 2:
        loop, runs = closed_loop_report(policy, starts=starts, steps=closed_loop_steps, seed=seed)
        report["closed_loop"] = loop
        what = f"{kind} (N={policy.horizon})" if policy.horizon else kind
        for dropout, fig in ((0, "closed_loop.png"), (1, "closed_loop_dropout.png")):
            if dropout in runs:
                plot_emulation(
                    runs[dropout],
                    out / fig,
                    title=f"{what} closed loop on {sc.name}"
                    + (", one channel dropped per step" if dropout else ""),
                )
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(render_report(report))
    return report


def labelled_states(data: str | Path, sc: Scenario, horizon: int) -> tuple:
    """The labelled rows of a dataset checked against ``sc`` and ``horizon``.

    Returns ``(x_qs, x_ref, labels, masks or None, perturbed, metadata)``.
    """
    from mpcq.dataset import load_dataset, vectors

    table, meta = load_dataset(data, scenario=sc, horizon=horizon)
    labels = table.column("label").to_numpy()
    keep = labels >= 0
    masks = vectors(table, "mask")[keep] if "mask" in table.column_names else None
    perturbed = (
        table.column("perturbed").to_numpy()[keep]
        if "perturbed" in table.column_names
        else np.zeros(int(keep.sum()), bool)
    )
    return vectors(table, "x_qs")[keep], vectors(table, "x_ref")[keep], labels[keep], masks, perturbed, meta


def _decisions(policy: Any, data: str | Path, out: Path) -> dict:
    sc = policy.scenario
    if policy.horizon < 1:
        from mpcq.errors import MpcqInputError

        raise MpcqInputError(
            "this policy learned no MPC law (a DQN), so there are no optimal labels to score it on: "
            "drop --data to evaluate its closed loop"
        )
    x_qs, x_ref, labels, masks, perturbed, meta = labelled_states(data, sc, policy.horizon)
    decisions = {}
    for name, rows in (("on_path", ~perturbed), ("off_path", perturbed)):
        if rows.any():
            decisions[name] = decision_quality(
                policy,
                sc,
                policy.horizon,
                x_qs[rows],
                x_ref[rows],
                labels[rows],
                None if masks is None else masks[rows],
            )
    first = next(iter(decisions.values()))
    plot_confusion(
        np.array(first["confusion"]),
        out / "confusion.png",
        title=f"{sc.name}, N={policy.horizon}: {Path(str(data)).name}",
    )
    return {"data_split": meta["split"], "decisions": decisions}


def render_report(report: dict) -> str:
    """Markdown summary of :func:`evaluate_policy`'s report."""
    horizon = f", N = {report['horizon']}" if report["horizon"] else ""
    lines = [
        f"# {report['kind']} evaluation: {report['scenario']}{horizon}",
        "",
        f"Model: {report['model']}.",
    ]
    if report["decisions"]:
        lines += [
            "",
            f"Data: `{report['data']}` ({report['data_split']} split).",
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
    if "closed_loop" in report:
        lines += ["", *closed_loop_lines(report["closed_loop"], report["kind"])]
    lines.append("")
    return "\n".join(lines)


def closed_loop_lines(loop: dict, who: str = "policy") -> list[str]:
    """Markdown table of :func:`closed_loop_report`'s result."""
    keys = [k for k in loop if k.startswith("dropout") and k != "dropout_ratio"]
    names = list(loop[keys[0]]["yardsticks"])
    lines = [
        f"Closed loop: {loop['starts']} unit-circle starts × {loop['steps']} steps, tracking cost "
        "Σ‖e‖²; with dropout, the same random masks for every controller.",
        "",
        f"| channels dropped per step | {who} | " + " | ".join(names) + f" | {who} / {names[0]} | feasible |",
        "|---|---|" + "---|" * len(names) + "---|---|",
    ]
    for key in keys:
        c = loop[key]
        lines.append(
            f"| {c['dropout']} | {c['policy_tracking_cost']:.4f} | "
            + " | ".join(f"{c['yardsticks'][n]:.4f}" for n in names)
            + f" | {c['ratio']:.3f} | {c['feasible_fraction']:.0%} |"
        )
    if "dropout_ratio" in loop:
        lines += ["", f"{who} cost with dropout / without: {loop['dropout_ratio']:.3f}."]
    return lines
