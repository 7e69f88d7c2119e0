"""A custom scenario from python-control: a damped oscillator on three ternary channels.

The plant is built with ``control.ss`` and a stabilising gain with ``control.lqr``; the system to
emulate is the LQR closed loop ``H = A + B K``. :meth:`mpcq.Scenario.from_statespace` discretises
the plant (exact zero-order hold at ``h``), the exact MPC steers the quantised system along ``ẋ = Hx``
for a short closed loop, with and without a dropped channel, and the same plant discretised by
``control.c2d`` and given as a discrete system gives the same ``Ad, Bd``.

Needs ``pip install 'mpcq[control]'``. Run it with ``python examples/python_control_scenario.py``.
"""

from __future__ import annotations

import time

import control
import numpy as np

import mpcq

H_SAMPLE = 0.05


def main() -> None:
    start = time.perf_counter()
    A = np.array([[0.0, 1.0], [-1.0, -0.1]])  # lightly damped oscillator: position, velocity
    B = np.array([[0.5, 0.0, -0.5], [0.0, 1.0, 0.5]])  # three channels, each in {-1, 0, 1}
    plant = control.ss(A, B, np.eye(2), 0, name="oscillator")
    K, _, _ = control.lqr(plant, np.eye(2), np.eye(3))
    sc = mpcq.Scenario.from_statespace(
        plant, h=H_SAMPLE, K=-K, P=5 * np.eye(2), Q=5 * np.eye(2), R=0.05 * np.eye(3)
    )
    print(sc.describe())
    print(f"{len(sc.alphabet())} directions from {sc.pattern_count} patterns")

    mpc = mpcq.MPC(sc, horizon=3)
    sol = mpc.solve(x_qs=[0.8, 0.0], x_ref=[0.9, -0.08])
    print(f"one solve: first pattern {sol.u[0].tolist()}, cost {sol.cost:.5f}, status {sol.status}")

    for dropout in (0, 1):
        runs = [
            mpcq.simulate(sc, mpc, x0, steps=60, dropout=dropout, seed=i) for i, x0 in enumerate(np.eye(2))
        ]
        cost = sum(run.tracking_cost for run in runs)
        worst = max(float(np.abs(run.errors).max()) for run in runs)
        print(
            f"closed loop, {dropout} channel(s) dropped per step: Σ‖e‖² = {cost:.4f}, max |e| = {worst:.4f}"
        )

    discrete = control.c2d(plant, H_SAMPLE, method="zoh")
    same = mpcq.Scenario.from_statespace(discrete, H=sc.H, P=sc.P, Q=sc.Q, R=sc.R)
    print(
        f"control.c2d vs mpcq's zero-order hold: max |ΔAd| = {np.abs(same.Ad - sc.Ad).max():.1e}, "
        f"max |ΔBd| = {np.abs(same.Bd - sc.Bd).max():.1e}"
    )
    back = sc.to_statespace()
    print(f"back to python-control: {back.nstates} states, {back.ninputs} inputs, dt={back.dt}")
    print(f"done in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
