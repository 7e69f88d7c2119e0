"""A third-order chain observed through one output: the output-feedback scenario (docs/design.md §9).

>>> sc = chain3()
>>> sc.n, sc.m, len(sc.alphabet())
(3, 6, 565)
"""

from __future__ import annotations

import numpy as np

from mpcq.core.scenario import Scenario

__all__ = ["chain3"]


def chain3() -> Scenario:
    """``chain3``: n = 3 lightly damped modes coupled in a chain (``ẋ₁ = −0.5 x₁ + 3 x₂``,
    ``ẋ₂ = −3 x₁ − 0.5 x₂ + 3 x₃``, ``ẋ₃ = −3 x₂ − 0.5 x₃``) on six ternary channels, emulating the
    same chain damped three times faster (−1.5), h = 0.1. Its first state alone makes the pair
    observable (each state drives its neighbours), so it is the smallest emulation scenario that
    needs an observer behind the quantised controller; each channel pushes one state one way and a
    neighbour half as much.
    """
    return Scenario.from_matrices(
        name="chain3",
        A=[[-0.5, 3.0, 0.0], [-3.0, -0.5, 3.0], [0.0, -3.0, -0.5]],
        B=[[1.0, 0.0, 0.0, -1.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.5, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.5, -1.0]],
        h=0.1,
        H=[[-1.5, 3.0, 0.0], [-3.0, -1.5, 3.0], [0.0, -3.0, -1.5]],
        P=5 * np.eye(3),
        Q=5 * np.eye(3),
        R=0.05 * np.eye(6),
    )
