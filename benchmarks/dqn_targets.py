"""DQN targets (issue 7): C-DQN and plain DQN over several seeds against the exact MPC, paper scenario.

For each loss and seed, `DQNConfig()` (the defaults of `mpcq train-dqn`) is trained and run closed
loop from the 12 unit-circle test points for 70 steps, without dropout and with one channel dropped
at random per step, against the reward-matched exact MPC (Q = P = I, R = 0, N = 3: the DQN's own
objective) and the paper-weights MPC (N = 3). Writes dqn_targets.{json,md} and dqn_learning_curves.png.

    python benchmarks/dqn_targets.py [--seeds 5] [--episodes 300]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-dqn-targets/1"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=None, help="default: DQNConfig().episodes")
    parser.add_argument("--losses", default="cdqn,dqn")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw the Markdown from the JSON.")
    args = parser.parse_args()
    from mpcq.evaluate import closed_loop_report
    from mpcq.io import atomic_path, read_report, write_json

    if args.render_only:
        report = read_report(args.out / "dqn_targets.json", SCHEMA, "DQN-targets report")
        with atomic_path(args.out / "dqn_targets.md") as tmp:
            tmp.write_text(render(report))
        return
    from mpcq.rl.dqn import DQNConfig, train_dqn

    base = DQNConfig() if args.episodes is None else replace(DQNConfig(), episodes=args.episodes)
    report = {
        "schema": SCHEMA,
        "command": " ".join(["python", *sys.argv]),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {"cores": os.cpu_count(), "processor": platform.processor() or platform.machine()},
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
    write_json(args.out / "dqn_targets.json", report)
    with atomic_path(args.out / "dqn_targets.md") as tmp:
        tmp.write_text(render(report))
    print((args.out / "dqn_targets.md").read_text())


def by_loss(report: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for run in report["runs"]:
        out.setdefault(run["loss"], []).append(run)
    return out


def plot(report: dict, path: Path) -> Path:
    from mpcq.evaluate import ClosedLoopReport
    from mpcq.plots import plot_learning_curves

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
    from mpcq.evaluate import ClosedLoopReport

    cfg = report["config"]
    loops = {id(run): ClosedLoopReport.from_dict(run["closed_loop"]) for run in report["runs"]}
    lines = [
        "# DQN targets, paper scenario",
        "",
        f"Command: `{report['command']}` · {report['created']} · {report['machine']['cores']} cores "
        f"({report['machine']['processor']}).",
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
    return "\n".join(lines)


if __name__ == "__main__":
    main()
