"""Transfer studies (Section IV of the paper): a mapped policy zero-shot on the target system
(:class:`ZeroShotReport`), and fine-tuning from the transferred network against training from
scratch (:class:`FinetuneReport`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.io import atomic_path, write_json
from mpcq.common.plots import plot_directions, plot_emulation, plot_learning_curves
from mpcq.core.loading import load_scenario
from mpcq.core.policy import Policy
from mpcq.core.scenario import Scenario
from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report, yardsticks
from mpcq.evaluate.decisions import decision_quality, labelled_states
from mpcq.learn.rl.dqn import DQNConfig, greedy_tracking_cost, train_dqn
from mpcq.learn.transfer import absorb, map_policy
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL, ClosedLoopProtocol
from mpcq.loop.rollout import total_cost

__all__ = [
    "FinetuneReport",
    "ZeroShotReport",
    "finetune_comparison",
    "finetune_config",
    "zero_shot_report",
]


# ---------------------------------------------------------------------- reports (mpcq transfer, reproduce)
@dataclass(frozen=True)
class ZeroShotReport:
    """Lemma 1 measured (:func:`zero_shot_report`): the mapped policy on the target against the
    source policy on the source; ``mapped`` is the target policy (not serialised)."""

    policy: str
    source: str
    target: str
    O: list
    mapper: str
    check: dict  #: :meth:`TransferCheck.to_dict`
    source_loop: ClosedLoopReport
    target_loop: ClosedLoopReport
    decisions: dict = field(default_factory=dict)  #: side -> {"data", DecisionQuality.summary()}
    mapped: Any = field(default=None, repr=False, compare=False)

    SCHEMA = "mpcq-zero-shot/1"

    @property
    def cost_ratio(self) -> float:
        """Tracking cost on the target over that on the source, no dropout."""
        return self.target_loop.nominal.policy_cost / max(self.source_loop.nominal.policy_cost, 1e-300)

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "policy": self.policy,
            "source": self.source,
            "target": self.target,
            "O": self.O,
            "mapper": self.mapper,
            "check": self.check,
            "decisions": self.decisions,
            "closed_loop": {"source": self.source_loop.to_dict(), "target": self.target_loop.to_dict()},
            "cost_ratio": self.cost_ratio,
        }

    def to_markdown(self) -> str:
        c = self.check
        lines = [
            f"# Zero-shot transfer (Lemma 1): {self.policy} {self.source} → {self.target}",
            "",
            f"O = {self.O}, nearest direction by {self.mapper}.",
            "",
            f"- similarity H_o ≈ O H O⁻¹: {'yes' if c['similar'] else 'NO'} (relative error "
            f"{c['similarity_error']:.3g}; eigenvalues of H {', '.join(c['source_eigenvalues'])}, of H_o "
            f"{', '.join(c['target_eigenvalues'])})",
            f"- target channels: {c['channels']} (B_o = {'B' if c['channels'] == 'same' else 'O B'}); "
            f"O maps the alphabet onto itself: {'yes' if c['alphabet_invariant'] else 'no'}; onto the "
            f"target's (exact snap): {'yes' if c['exact_snap'] else 'no'}; target weights are the "
            f"source's through O: {'yes' if c['weights_equivariant'] else 'no'}",
        ]
        if self.decisions:
            lines += [
                "",
                "| system | test rows | optimal-aware accuracy | exact-label accuracy | mean regret |",
                "|---|---|---|---|---|",
            ]
            for side in ("source", "target"):
                q = self.decisions[side]
                lines.append(
                    f"| {side} (`{q['data']}`) | {q['rows']} | {q['optimal_aware_accuracy']:.2%} | "
                    f"{q['exact_label_accuracy']:.2%} | {q['mean_regret']:.4%} |"
                )
            gap = (
                self.decisions["target"]["optimal_aware_accuracy"]
                - (self.decisions["source"]["optimal_aware_accuracy"])
            )
            lines += ["", f"Target minus source accuracy: {100 * gap:+.2f} points."]
        for side, loop in (("source", self.source_loop), ("target", self.target_loop)):
            lines += ["", f"**{side}** ({loop.scenario}):", "", loop.to_markdown()]
        lines += ["", f"Tracking cost on the target / on the source (no dropout): {self.cost_ratio:.4f}."]
        return "\n".join(lines) + "\n"

    def write(self, out: Any) -> list:
        """``zero_shot.json``, ``zero_shot.md`` and the figures into ``out``.

        Figures: ``transfer_closed_loop.png`` (the paper's Fig. 4: the mapped policy on the target),
        ``transfer_closed_loop_dropout.png`` and ``alphabets.png`` (Fig. 5(a): the source
        directions in black, the target's in red).
        """
        out = Path(out)
        files = []
        runs = self.target_loop.trajectories
        for dropout, name, title in (
            (0, "transfer_closed_loop.png", f"{self.policy} for {self.source} mapped to {self.target}"),
            (
                1,
                "transfer_closed_loop_dropout.png",
                f"mapped {self.policy} on {self.target}, one channel dropped per step",
            ),
        ):
            if dropout in runs:
                files.append(plot_emulation(runs[dropout], out / name, title=title))
        if self.mapped is not None:
            files.append(
                plot_directions(
                    self.mapped.source.scenario.alphabet().directions,
                    out / "alphabets.png",
                    mapped=self.mapped.scenario.alphabet().directions,
                    title=f"directions of {self.source} (black) and {self.target} (red)",
                )
            )
        files.append(write_json(out / "zero_shot.json", self.to_dict()))
        with atomic_path(out / "zero_shot.md") as tmp:
            tmp.write_text(self.to_markdown())
        files.append(out / "zero_shot.md")
        return files


def zero_shot_report(
    policy: Policy,
    O: Any,
    target: Scenario | str,
    *,
    mapper: str = "kdtree",
    allow_nonsimilar: bool = False,
    source_data: Any = None,
    target_data: Any = None,
    protocol: ClosedLoopProtocol = PAPER_TEST_PROTOCOL,
) -> ZeroShotReport:
    """Lemma 1 measured: the mapped policy on the target against the source policy on the source.

    With labelled test sets of both systems (``source_data``, ``target_data``) and a surrogate,
    the decisions are scored against the exact MPC of each system (optimal-aware accuracy). The
    closed loops run under ``protocol`` with and without one dropped channel per step.
    """
    mapped = map_policy(policy, O, target, mapper, allow_nonsimilar=allow_nonsimilar)
    decisions = {}
    if policy.kind == "surrogate" and source_data is not None and target_data is not None:
        for side, pol, data in (("source", policy, source_data), ("target", mapped, target_data)):
            x_qs, x_ref, labels, masks, *_ = labelled_states(data, pol.scenario, pol.horizon)
            q = decision_quality(pol, pol.scenario, pol.horizon, x_qs, x_ref, labels, masks)
            decisions[side] = {"data": str(data), **q.summary()}
    return ZeroShotReport(
        policy=policy.description,
        source=policy.scenario.name,
        target=mapped.scenario.name,
        O=mapped.O.tolist(),
        mapper=mapper,
        check=mapped.check.to_dict(),
        source_loop=closed_loop_report(policy, protocol=protocol),
        target_loop=closed_loop_report(mapped, protocol=protocol),
        decisions=decisions,
        mapped=mapped,
    )


def finetune_config(episodes: int = 20, seed: int = 0) -> DQNConfig:
    """The DQN configuration of both arms of :func:`finetune_comparison`.

    Short runs: learning from 200 transitions on, exploration from ε = 0.1, target copies every
    100 updates; the rest is ``DQNConfig()``. The same for transferred and random weights.
    """
    return DQNConfig(
        episodes=episodes, seed=seed, eps_start=0.1, learning_starts=200, target_every=100, eval_every=2
    )


@dataclass(frozen=True)
class FinetuneReport:
    """Theorem 1 measured (:func:`finetune_comparison`): fine-tuning from transferred vs random
    weights. ``policies`` holds the seed-0 policy of each arm and the transferred start ``init``
    (not serialised)."""

    source: str
    target: str
    O: list
    episodes: int
    seeds: int
    config: dict  #: the DQN configuration of both arms (seed aside)
    zero_shot_cost: float  #: greedy test cost of the transferred network before any fine-tuning
    yardstick: dict  #: {"name", "cost"} of the target's reward-matched MPC
    eval_episodes: list
    arms: dict  #: arm -> {"final", "curves", "returns", "seconds"} per seed
    protocol: ClosedLoopProtocol = PAPER_TEST_PROTOCOL
    policies: dict = field(default_factory=dict, repr=False, compare=False)

    SCHEMA = "mpcq-finetune/1"

    @property
    def summary(self) -> dict:
        """arm -> mean, std, min, max of the final greedy test cost over seeds."""
        return {
            arm: {
                "mean": float(np.mean(v["final"])),
                "std": float(np.std(v["final"])),
                "min": float(np.min(v["final"])),
                "max": float(np.max(v["final"])),
            }
            for arm, v in self.arms.items()
        }

    @property
    def transferred_lower(self) -> bool:
        s = self.summary
        return s["transferred"]["mean"] < s["random"]["mean"]

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "source": self.source,
            "target": self.target,
            "O": self.O,
            "episodes": self.episodes,
            "seeds": self.seeds,
            "config": self.config,
            "starts": self.protocol.starts,
            "steps": self.protocol.steps,
            "zero_shot_cost": self.zero_shot_cost,
            "yardstick": self.yardstick,
            "eval_episodes": self.eval_episodes,
            "arms": self.arms,
            "summary": self.summary,
            "transferred_lower": self.transferred_lower,
        }

    def to_markdown(self) -> str:
        s = self.summary
        t, r = s["transferred"], s["random"]
        verdict = (
            f"Transferred weights reach a lower mean tracking cost after {self.episodes} episodes: "
            f"{t['mean']:.4f} vs {r['mean']:.4f} ({r['mean'] / t['mean']:.3g}× lower)."
            if self.transferred_lower
            else "Transferred weights did NOT reach a lower mean tracking cost after "
            f"{self.episodes} episodes: "
            f"{t['mean']:.4f} vs {r['mean']:.4f} (worse by {t['mean'] / r['mean']:.3g}×)."
        )
        cfg = self.config
        lines = [
            f"# Transfer as initialisation (Theorem 1): {self.source} → {self.target}",
            "",
            f"O = {self.O}. Both arms: {self.episodes} episodes × {cfg['steps']} steps, ε from "
            f"{cfg['eps_start']} to {cfg['eps_end']}, learning from {cfg['learning_starts']} transitions, "
            f"target copies every {cfg['target_every']} updates, seeds 0–{self.seeds - 1}. Greedy test "
            f"tracking cost Σ‖e‖² from {self.protocol.starts} unit-circle starts × {self.protocol.steps} "
            "steps on the target.",
            "",
            "| initial weights | mean | std | min | max |",
            "|---|---|---|---|---|",
            *(
                f"| {arm} | {v['mean']:.4f} | {v['std']:.4f} | {v['min']:.4f} | {v['max']:.4f} |"
                for arm, v in s.items()
            ),
            "",
            f"The transferred network before any fine-tuning (zero-shot): {self.zero_shot_cost:.4f}; "
            f"{self.yardstick['name']} on the target: {self.yardstick['cost']:.4f}.",
            "",
            verdict,
        ]
        return "\n".join(lines) + "\n"

    def write(self, out: Any) -> list:
        """``finetune.json``, ``finetune.md``, ``finetune_curves.png`` and the paper's Fig. 6(a)/(b)
        (seed-0 closed loops after fine-tuning from random and from transferred weights) into ``out``."""
        out = Path(out)
        files = []
        for arm, fig, what in (
            ("random", "finetune_random.png", "random initialisation"),
            ("transferred", "finetune_transferred.png", "transferred initialisation"),
        ):
            policy = self.policies.get(arm)
            if policy is not None:
                runs = self.protocol.run(policy, policy.scenario)
                files.append(
                    plot_emulation(
                        runs, out / fig, title=f"{self.target}: {self.episodes} episodes from {what}"
                    )
                )
        files.append(
            plot_learning_curves(
                {arm: np.array(v["returns"]) for arm, v in self.arms.items()},
                out / "finetune_curves.png",
                title=f"fine-tuning on {self.target}: transferred vs random initial weights, "
                f"mean ± std over {self.seeds} seeds",
                test_costs={arm: np.array(v["curves"]) for arm, v in self.arms.items()},
                test_episodes=np.array(self.eval_episodes),
                yardstick=(self.yardstick["name"], self.yardstick["cost"]),
            )
        )
        files.append(write_json(out / "finetune.json", self.to_dict()))
        with atomic_path(out / "finetune.md") as tmp:
            tmp.write_text(self.to_markdown())
        return [*files, out / "finetune.md"]


def finetune_comparison(
    policy: Policy,
    O: Any,
    target: Scenario | str,
    *,
    episodes: int = 20,
    seeds: int = 5,
    allow_nonsimilar: bool = False,
    progress: Any = None,
) -> FinetuneReport:
    """Theorem 1 measured: fine-tuning from :func:`absorb`'s weights vs from random weights.

    For each seed both arms train ``episodes`` episodes with :func:`finetune_config` on the target;
    the report gives the greedy test tracking cost (the paper's closed-loop test) of each run,
    mean ± std per arm, the curves (cost every 2 episodes from episode 0) and the reward-matched
    MPC's cost on the target. ``progress(done, total)`` is called after each run.
    """
    target = load_scenario(target)
    init = absorb(policy, O, target, allow_nonsimilar=allow_nonsimilar)
    arms: dict[str, dict[str, list]] = {
        "transferred": {"final": [], "curves": [], "returns": [], "seconds": []},
        "random": {"final": [], "curves": [], "returns": [], "seconds": []},
    }
    policies: dict[str, Any] = {"init": init}
    episodes_axis: list[int] = []
    for seed in range(seeds):
        for arm, start in (("transferred", init), ("random", None)):
            trained, history = train_dqn(finetune_config(episodes, seed), scenario=target, init=start)
            arms[arm]["final"].append(history.eval_costs[-1])
            arms[arm]["curves"].append(history.eval_costs)
            arms[arm]["returns"].append(history.returns)
            arms[arm]["seconds"].append(history.seconds)
            episodes_axis = history.eval_episodes
            if seed == 0:
                policies[arm] = trained
            if progress is not None:
                progress(2 * seed + (arm == "random") + 1, 2 * seeds)
    name, mpc = next(iter(yardsticks(init, target).items()))
    return FinetuneReport(
        source=policy.scenario.name,
        target=target.name,
        O=np.asarray(O, float).tolist(),
        episodes=episodes,
        seeds=seeds,
        config={k: v for k, v in vars(finetune_config(episodes)).items() if k != "seed"},
        zero_shot_cost=greedy_tracking_cost(init),
        yardstick={"name": name, "cost": total_cost(PAPER_TEST_PROTOCOL.run(mpc, target))},
        eval_episodes=episodes_axis,
        arms=arms,
        policies=policies,
    )
