"""DQN targets (issue 7): C-DQN and plain DQN over several seeds against the exact MPC, paper scenario.

For each loss and seed, `DQNConfig()` (the defaults of `mpcq train-dqn`) is trained and run closed
loop from the 12 unit-circle test points for 70 steps, without dropout and with one channel dropped
at random per step, against the reward-matched exact MPC (Q = P = I, R = 0, N = 3: the DQN's own
objective) and the paper-weights MPC (N = 3). Writes dqn_targets.{json,md} and dqn_learning_curves.png.

Peers (issue 16): Stable-Baselines3's DQN with its defaults and with our DQNConfig's hyperparameters
(`mpcq.learn.rl.sb3.dqn_like`), and sb3-contrib's MaskablePPO with its defaults and with our γ, each
trained on mpcq/Emulation-v0 (our DQN's training environment) for our DQN's budget of episodes × steps
environment steps, per seed, and judged through `mpcq.learn.rl.sb3.sb3_policy` by the same closed loop.

    python benchmarks/dqn_targets.py [--seeds 5] [--episodes 300] [--peers sb3-dqn,maskable-ppo]
    python benchmarks/dqn_targets.py --peers-only   # rerun the peers, keep the recorded DQN runs
    python benchmarks/dqn_targets.py --peers-only --peers maskable-ppo-tuned   # and the other peers
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpcq.apps.bench.recording import now, provenance, publish
from mpcq.common.io import read_report
from mpcq.common.plots import plot_learning_curves
from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.learn.rl.dqn import DQNConfig, train_dqn
from mpcq.learn.rl.sb3 import dqn_like, train_sb3

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-dqn-targets/2"  #: /2 adds "peers"; a /1 file is read for --peers-only
#: peer name -> (mpcq.learn.rl.sb3 algorithm, hyperparameters from our DQNConfig: "defaults", "dqn-like" or
#: "ppo-gamma", description)
PEERS = {
    "sb3-dqn": ("dqn", "defaults", "SB3 DQN, SB3's defaults"),
    "sb3-dqn-tuned": (
        "dqn",
        "dqn-like",
        "SB3 DQN with our DQNConfig's hyperparameters (mpcq.learn.rl.sb3.dqn_like)",
    ),
    "maskable-ppo": ("maskable-ppo", "defaults", "sb3-contrib MaskablePPO, its defaults"),
    "maskable-ppo-tuned": (
        "maskable-ppo",
        "ppo-gamma",
        "MaskablePPO with our DQN's γ and 512-step rollouts (batch 64): one guess, no search",
    ),
}


def peer_hyperparameters(kind: str, base) -> dict:
    """A peer's constructor keywords (see ``PEERS``)."""
    if kind == "dqn-like":
        return dqn_like(base)
    if kind == "ppo-gamma":
        return {"gamma": base.gamma, "n_steps": 512, "batch_size": 64}
    return {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=None, help="default: DQNConfig().episodes")
    parser.add_argument("--losses", default="cdqn,dqn")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw the Markdown from the JSON.")
    parser.add_argument(
        "--peers", default=",".join(PEERS), help=f"Comma list of {', '.join(PEERS)} ('': none)."
    )
    parser.add_argument(
        "--peers-only", action="store_true", help="Keep the recorded DQN runs of the JSON; (re)run the peers."
    )
    args = parser.parse_args()
    if args.render_only:
        report = read_report(args.out / "dqn_targets.json", SCHEMA, "DQN-targets report")
        publish(report, args.out, "dqn_targets", render, json=False)
        return
    base = DQNConfig() if args.episodes is None else replace(DQNConfig(), episodes=args.episodes)
    peers = [name for name in args.peers.split(",") if name]
    unknown = sorted(set(peers) - set(PEERS))
    if unknown:
        parser.error(f"unknown peers {unknown}; choose from {', '.join(PEERS)}")
    if args.peers_only:
        report = recorded_runs(args.out / "dqn_targets.json")
        report["schema"] = SCHEMA
        kept = report.get("peers")
        report["peers"] = run_peers(peers, replace(DQNConfig(), **report["config"]), args.seeds)
        if kept and kept.get("timesteps") == report["peers"]["timesteps"]:  # the peers not rerun stay
            report["peers"]["configs"] = {
                **{k: v for k, v in kept["configs"].items() if k not in peers},
                **report["peers"]["configs"],
            }
            report["peers"]["runs"] = [r for r in kept["runs"] if r["peer"] not in peers] + report["peers"][
                "runs"
            ]
        report["peers_command"] = provenance(SCHEMA, "dqn_targets.py")["command"]
        report["peers_created"] = now()
        publish(report, args.out, "dqn_targets", render)
        return
    report = provenance(SCHEMA, "dqn_targets.py") | {
        "config": {k: v for k, v in vars(base).items() if k not in ("loss", "seed")},
        "runs": [],
    }
    for loss in args.losses.split(","):
        for seed in range(args.seeds):
            start = time.perf_counter()
            policy, history = train_dqn(replace(base, loss=loss, seed=seed))
            loop = closed_loop_report(policy)
            run = {
                "loss": loss,
                "seed": seed,
                "train_seconds": history.seconds,
                "wall_seconds": time.perf_counter() - start,
                "env_steps": int(sum(history.lengths)),  # episodes leaving the error bound end early
                "returns": history.returns,
                "eval_episodes": history.eval_episodes,
                "eval_costs": history.eval_costs,
                "closed_loop": loop.to_dict(),
            }
            report["runs"].append(run)
            print(
                f"{loss} seed {seed}: {history.seconds:.1f} s, "
                f"cost {loop.nominal.policy_cost:.4f}"
                f" (ratio {loop.nominal.ratio:.3f}), dropout/no-dropout {loop.dropout_ratio:.3f}",
                flush=True,
            )
    figure = plot(report, args.out / "dqn_learning_curves.png")
    report["figure"] = figure.name
    if peers:
        report["peers"] = run_peers(peers, base, args.seeds)
    publish(report, args.out, "dqn_targets", render)


def recorded_runs(path: Path) -> dict:
    """The recorded report (this schema or /1, which lacks the peers) whose DQN runs are kept."""
    try:
        return read_report(path, SCHEMA, "DQN-targets report")
    except Exception:
        return read_report(path, "mpcq-dqn-targets/1", "DQN-targets report")


def run_peers(names: list[str], base, seeds: int) -> dict:
    """Each peer trained for ``base.episodes × base.steps`` environment steps per seed in our DQN's
    training environment, judged by the same closed loop."""
    timesteps = base.episodes * base.steps
    # one torch thread: SB3 steps its tiny networks one observation at a time, and a second thread
    # made it 5x slower on the shared 2-core machine (3000 DQN steps: 27.6 s vs 5.4 s)
    threads = 1
    out = {"timesteps": timesteps, "threads": threads, "configs": {}, "runs": []}
    for name in names:
        algorithm, kind, text = PEERS[name]
        hyper = peer_hyperparameters(kind, base)
        out["configs"][name] = {"algorithm": algorithm, "description": text, "hyperparameters": hyper}
        for seed in range(seeds):
            start = time.perf_counter()
            policy = train_sb3(
                algorithm,
                timesteps,
                scenario=base.scenario,
                dropout=base.dropout,
                seed=seed,
                max_steps=base.steps,
                error_bound=base.error_bound,
                threads=threads,
                **hyper,
            )
            loop = closed_loop_report(policy)
            training = policy.meta["training"]
            out["runs"].append(
                {
                    "peer": name,
                    "seed": seed,
                    "timesteps": training["timesteps"],
                    "train_seconds": training["seconds"],
                    "wall_seconds": time.perf_counter() - start,
                    "closed_loop": loop.to_dict(),
                }
            )
            print(
                f"{name} seed {seed}: {training['seconds']:.1f} s, cost {loop.nominal.policy_cost:.4f} "
                f"(ratio {loop.nominal.ratio:.3f}), dropout/no-dropout {loop.dropout_ratio:.3f}",
                flush=True,
            )
    return out


def by_loss(report: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for run in report["runs"]:
        out.setdefault(run["loss"], []).append(run)
    return out


def plot(report: dict, path: Path) -> Path:
    groups = by_loss(report)
    first = report["runs"][0]
    yardstick = next(iter(ClosedLoopReport.from_dict(first["closed_loop"]).nominal.yardsticks.items()))
    return plot_learning_curves(
        {loss: np.array([r["returns"] for r in runs]) for loss, runs in groups.items()},
        path,
        title="C-DQN (max of l_DQN, l_MSBE) vs plain DQN on paper, mean ± std over seeds",
        test_costs={loss: np.array([r["eval_costs"] for r in runs]) for loss, runs in groups.items()},
        test_episodes=np.array(first["eval_episodes"]),
        yardstick=yardstick,
    )


def render(report: dict) -> str:
    """The Markdown of ``dqn_targets.json``."""
    cfg = report["config"]
    loops = {id(run): ClosedLoopReport.from_dict(run["closed_loop"]) for run in report["runs"]}
    lines = [
        "# DQN targets, paper scenario",
        "",
        f"Command: `{report['command']}` · {report['created']} · {report['machine']['cores']} cores "
        f"({report['machine']['cpu']}).",
        "",
        f"Training: `DQNConfig()` (the defaults of `mpcq train-dqn`): {cfg['episodes']} episodes × "
        f"{cfg['steps']} steps from the unit disk, γ = {cfg['gamma']}, {cfg['hidden']} hidden ReLU "
        f"units, target copied every {cfg['target_every']} updates, no dropout while training. "
        "Test: closed loop from 12 unit-circle points × 70 steps, Σ‖e‖²; dropout: one channel "
        "dropped at random per step, the same masks for every controller.",
        "",
        "| loss | seed | train s | DQN Σ‖e‖² | reward-matched MPC N=3 | ratio | paper-weights MPC N=3 "
        "| 1 dropped: DQN | 1 dropped: reward-matched MPC | dropout / no dropout | feasible |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in report["runs"]:
        loop = loops[id(run)]
        c0, c1 = loop.nominal, loop.at(1)
        y0, y1 = list(c0.yardsticks.values()), list(c1.yardsticks.values())
        lines.append(
            f"| {run['loss']} | {run['seed']} | {run['train_seconds']:.1f} | "
            f"{c0.policy_cost:.4f} | {y0[0]:.4f} | {c0.ratio:.3f} | {y0[1]:.4f} | "
            f"{c1.policy_cost:.4f} | {y1[0]:.4f} | {loop.dropout_ratio:.3f} | {c1.feasible:.0%} |"
        )
    lines += ["", "Over seeds (mean ± std, worst):", ""]
    for loss, runs in by_loss(report).items():
        ratio = np.array([loops[id(r)].nominal.ratio for r in runs])
        drop = np.array([loops[id(r)].dropout_ratio for r in runs])
        secs = np.array([r["train_seconds"] for r in runs])
        within = int(np.sum(ratio <= 1.10))
        lines.append(
            f"- **{loss}**: cost / reward-matched MPC {ratio.mean():.3f} ± {ratio.std():.3f} (worst "
            f"{ratio.max():.3f}; {within}/{len(runs)} seeds within 10 %); with one channel dropped "
            f"{drop.mean():.3f} ± {drop.std():.3f} × its no-dropout cost (worst {drop.max():.3f}); "
            f"feasible {min(loops[id(r)].at(1).feasible for r in runs):.0%}; "
            f"training {np.median(secs):.1f} s median (max {secs.max():.1f} s)."
        )
    lines += ["", f"Learning curves: ![]({report['figure']})", ""]
    if report.get("peers"):
        lines += render_peers(report)
    return "\n".join(lines)


def _our_steps(report: dict) -> str:
    """``: it took 17,633 (median)`` where the DQN runs recorded their steps."""
    steps = [run["env_steps"] for run in report["runs"] if "env_steps" in run]
    return f": it took {int(np.median(steps)):,} (median)" if steps else ""


def render_peers(report: dict) -> list[str]:
    """The peers' section of the Markdown: per run, then per agent beside our DQN's losses."""
    peers = report["peers"]
    cfg = report["config"]
    lines = [
        "## Stable-Baselines3 peers, same environment and budget",
        "",
        f"Command: `{report.get('peers_command', report['command'])}` · "
        f"{report.get('peers_created', report['created'])}. Each peer trains for "
        f"{peers['timesteps']:,} environment steps ({cfg['episodes']} episodes × {cfg['steps']} steps: "
        f"our DQN's budget, which its early-ended episodes only shorten{_our_steps(report)}; PPO completes "
        "its last rollout of 2048) on `mpcq/Emulation-v0` as our "
        f"DQN does (starts in the unit disk, episodes end at ‖e‖ > {cfg['error_bound']}, no dropout while "
        f"training; {peers.get('threads', cfg['threads'])} torch thread(s), ours {cfg['threads']}), then "
        "runs the same closed loop through "
        "`mpcq.learn.rl.sb3.sb3_policy`. The peers see the environment's raw observation `[e, x_ref]` "
        "and reward "
        "`−‖e‖²`; our DQN scales them (`e / h`, `r / h²`) and charges an episode that leaves the bound "
        "as if its error stayed forever.",
        "",
        *(f"- **{name}**: {c['description']}." for name, c in peers["configs"].items()),
        "",
        "| agent | seed | env steps | train s | Σ‖e‖² | / reward-matched MPC N=3 | 1 dropped: Σ‖e‖² | "
        "1 dropped: / reward-matched MPC | dropout / no dropout | feasible |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in peers["runs"]:
        loop = ClosedLoopReport.from_dict(run["closed_loop"])
        c0, c1 = loop.nominal, loop.at(1)
        lines.append(
            f"| {run['peer']} | {run['seed']} | {run['timesteps']:,} | {run['train_seconds']:.1f} | "
            f"{c0.policy_cost:.4f} | "
            f"{c0.ratio:.3f} | {c1.policy_cost:.4f} | {c1.ratio:.3f} | {loop.dropout_ratio:.3f} | "
            f"{c1.feasible:.0%} |"
        )
    groups: dict[str, list[ClosedLoopReport]] = {}
    seconds: dict[str, list[float]] = {}
    for run in peers["runs"]:
        groups.setdefault(run["peer"], []).append(ClosedLoopReport.from_dict(run["closed_loop"]))
        seconds.setdefault(run["peer"], []).append(run["train_seconds"])
    for loss, runs in by_loss(report).items():
        groups[f"our {loss}"] = [ClosedLoopReport.from_dict(r["closed_loop"]) for r in runs]
        seconds[f"our {loss}"] = [r["train_seconds"] for r in runs]
    lines += [
        "",
        "Over seeds (the ratios are the closed-loop Σ‖e‖² over the reward-matched MPC's, N = 3):",
        "",
        "| agent | seeds | ratio median | ratio best – worst | within 10 % | 1 dropped: ratio median "
        "| train s median |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, loops in groups.items():
        ratio = np.array([loop.nominal.ratio for loop in loops])
        drop = np.array([loop.at(1).ratio for loop in loops])
        lines.append(
            f"| {name} | {len(loops)} | {np.median(ratio):.3f} | {ratio.min():.3f} – {ratio.max():.3f} | "
            f"{int(np.sum(ratio <= 1.10))}/{len(loops)} | {np.median(drop):.3f} | "
            f"{np.median(seconds[name]):.1f} |"
        )
    return [*lines, ""]


if __name__ == "__main__":
    main()
