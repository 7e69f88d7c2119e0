"""Stable-Baselines3 on the emulation environment: sb3-contrib's MaskablePPO on ``mpcq/Emulation-v0``.

MaskablePPO reads the environment's ``action_masks()``, so with a channel dropped at random per step
it never picks a direction the remaining channels cannot make. After a short training run (a few
thousand steps: far from converged; ``benchmarks/dqn_targets.py`` trains every peer for our DQN's
30 000 steps) the model is wrapped by :func:`mpcq.learn.rl.sb3.sb3_policy` and judged by the same closed
loop as our DQN (:func:`mpcq.evaluate.closed_loop.closed_loop_report`: 12 unit-circle starts × 70
steps against the reward-matched exact MPC), beside a policy that picks an available direction at random. The
model is saved as SB3's zip with its scenario, which ``mpcq evaluate sb3_emulation.zip`` reads.

Needs ``pip install 'mpcq[rl]'``. Run it with ``python examples/sb3_emulation.py [--steps 3072]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import mpcq
from mpcq.evaluate.closed_loop import closed_loop_report
from mpcq.learn.rl.sb3 import save_model, train_sb3
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL
from mpcq.loop.rollout import total_cost


class RandomPolicy:
    """An available direction at random (seeded): the floor any learned policy should beat. Any
    object with these attributes and methods is an mpcq policy (``mpcq.Policy``, a protocol)."""

    kind, horizon, has_labels, description = "dqn", 0, True, "random"

    def __init__(self, scenario: mpcq.Scenario, seed: int = 0) -> None:
        self.scenario = scenario
        self.rng = np.random.default_rng(seed)

    def act(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None) -> int:
        return int(self.rng.choice(self.scenario.alphabet(available).labels))

    def act_pattern(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None) -> np.ndarray:
        al = self.scenario.alphabet(available)
        return al.patterns[al.position(self.act(x_qs, x_ref, available))]


def main() -> None:
    small = os.environ.get("MPCQ_EXAMPLE_SMALL") == "1"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1536 if small else 3072, help="training steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    start = time.perf_counter()
    # gamma 0.3 as our DQN's (the reward is the next error only); short rollouts for a short run
    policy = train_sb3(
        "maskable-ppo", args.steps, dropout=0.25, seed=args.seed, gamma=0.3, n_steps=512, batch_size=64
    )
    print(
        f"trained {policy!r}: {policy.meta['training']['timesteps']} steps, "
        f"{policy.meta['training']['seconds']:.1f} s, 25 % channel dropout while training"
    )
    loop = closed_loop_report(policy)
    sc = policy.scenario
    print(f"closed loop on {sc.name}, 12 unit-circle starts x 70 steps, Σ‖e‖²:")
    for row in loop.rows:
        rnd = total_cost(PAPER_TEST_PROTOCOL.run(RandomPolicy(sc, args.seed), sc, row.dropout))
        mpc_name, mpc_cost = next(iter(row.yardsticks.items()))
        print(
            f"  {row.dropout} channel(s) dropped per step: MaskablePPO {row.policy_cost:.3f} "
            f"({row.ratio:.1f}x the {mpc_name}'s {mpc_cost:.3f}), random directions {rnd:.3f}"
        )
    path = save_model(policy.model, "sb3_emulation.zip")
    print(
        f"saved {path} (evaluate it with `mpcq evaluate {path}`); done in {time.perf_counter() - start:.1f} s"
    )


if __name__ == "__main__":
    main()
