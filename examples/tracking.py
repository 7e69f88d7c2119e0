"""Output tracking with the general problem class (docs/design.md §2): no ``H``, a sinusoidal reference.

A discrete double-integrator-like plant is driven by an on/off channel and a five-level channel.
Its output ``y = x_1`` tracks ``r(k) = sin(0.05 k)`` (one period is about 126 steps, slow enough
for channels that change the velocity by at most 0.2 per step); the controller sees the reference over its
horizon (``reference``: ``r_0..r_N``), and its previous pattern (``u_prev``) so that it can price
switching (``S1``) and respect the step limits (``max_step``: one level per step). The same loop
runs with three switching penalties and prints the trade: fewer switches, larger tracking error.

Run it with ``python examples/tracking.py [--steps 150] [--horizon 5]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mpcq

LEVELS = [[0, 1], [-2, -1, 0, 1, 2]]


def plant(S1: list[float]) -> mpcq.Scenario:
    """The tracking scenario: a discrete model given directly, one output, no system to emulate."""
    return mpcq.Scenario.from_matrices(
        name="tracking-example",
        Ad=[[1.0, 0.1], [0.0, 1.0]],
        Bd=[[0.0, 0.005], [0.1, 0.05]],
        h=0.1,
        C=[[1.0, 0.0]],
        Q=[[100.0]],
        P=[[500.0]],
        R=0.01 * np.eye(2),
        levels=LEVELS,
        S1=S1,
        max_step=[1, 1],
    )


def reference(k: int, horizon: int) -> np.ndarray:
    """``r_k .. r_{k+N}`` of the output, shape ``(N + 1, 1)``."""
    return np.sin(0.05 * np.arange(k, k + horizon + 1))[:, None]


def closed_loop(sc: mpcq.Scenario, horizon: int, steps: int) -> dict:
    """Receding horizon: solve, apply the first pattern, advance the plant; collect the figures."""
    mpc = mpcq.MPC(sc, horizon=horizon)
    x = np.zeros(sc.n)
    u_prev = np.zeros(sc.m, dtype=int)
    errors, switches, times, statuses = [], 0, [], set()
    for k in range(steps):
        r = reference(k, horizon)
        sol = mpc.solve(x, reference=r, u_prev=u_prev)
        statuses.add(sol.status)
        times.append(sol.solve_time)
        u = sol.u[0]
        # the step limits hold in closed loop too: every channel moves at most one level per step
        assert np.all(np.abs(u - u_prev) <= 1), (k, u, u_prev)
        switches += int(np.count_nonzero(u != u_prev))
        errors.append(float((sc.Cmat @ x - r[0])[0]))
        x = sc.Ad @ x + sc.Bd @ u
        u_prev = u
    tail = np.asarray(errors[steps // 3 :])  # after the start-up transient
    return dict(
        rms=float(np.sqrt(np.mean(tail**2))),
        max_abs=float(np.max(np.abs(tail))),
        switches=switches,
        median_us=1e6 * float(np.median(times)),
        statuses=sorted(statuses),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--horizon", type=int, default=5)
    args = parser.parse_args()

    start = time.perf_counter()
    rows = {
        f"S1 = {S1}": closed_loop(plant(S1=S1), args.horizon, args.steps)
        for S1 in ([0.0, 0.0], [0.02, 0.01], [0.2, 0.1])
    }
    print(f"tracking r(k) = sin(0.05 k) with y = x_1, N = {args.horizon}, {args.steps} steps")
    print(f"{'':22} {'RMS error':>10} {'max |e|':>8} {'switches':>9} {'solve median':>13}  statuses")
    for name, r in rows.items():
        print(
            f"{name:22} {r['rms']:10.4f} {r['max_abs']:8.4f} {r['switches']:9d} "
            f"{r['median_us']:10.0f} µs  {','.join(r['statuses'])}"
        )
        if r["statuses"] != ["optimal"]:
            raise SystemExit(f"not every solve was proven optimal: {r['statuses']}")
    print(f"(errors over the last {args.steps - args.steps // 3} steps; {time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
