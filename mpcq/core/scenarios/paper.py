"""The paper's scenario (Section V) and its transfer targets (Section IV).

>>> sc = paper()
>>> sc.n, sc.m, len(sc.alphabet())
(2, 4, 25)
"""

from __future__ import annotations

import numpy as np

from mpcq.core.scenario import Scenario

__all__ = ["paper", "paper_rotated", "paper_skewed", "reward_matched"]


def paper() -> Scenario:
    """Section V of the paper: ``H = [[0,1],[-1,-2]]``, ``A = 0``, ``B = [[1,0,-1,0],[0,1,0,1]]``."""
    return Scenario.from_matrices(
        name="paper",
        A=np.zeros((2, 2)),
        B=[[1, 0, -1, 0], [0, 1, 0, 1]],
        h=0.05,
        H=[[0, 1], [-1, -2]],
        P=5 * np.eye(2),
        Q=5 * np.eye(2),
        R=0.05 * np.eye(4),
    )


def paper_rotated() -> Scenario:
    """The paper's transfer target: ``H_o = O H O⁻¹`` with ``O = [[0,1],[-1,0]]``, same channels."""
    base = paper()
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])
    return Scenario.from_matrices(
        name="paper-rotated",
        A=base.A,
        B=base.B,
        h=base.h,
        H=rot @ base.H @ np.linalg.inv(rot),
        P=base.P,
        Q=base.Q,
        R=base.R,
    )


def paper_skewed() -> Scenario:
    """The paper's Figs. 5/6 target ``H_o = [[-0.5,0],[-1,-2.5]]`` on channels ``B_o = O B``.

    ``O = [[1,.5],[-.5,1]]``.

    Not a similarity of ``paper`` (eigenvalues −0.5, −2.5 vs −1, −1): transfers to it need
    ``--allow-nonsimilar``.
    """
    base = paper()
    skew = np.array([[1.0, 0.5], [-0.5, 1.0]])
    return Scenario.from_matrices(
        name="paper-skewed",
        A=base.A,
        B=skew @ base.B,
        h=base.h,
        H=[[-0.5, 0.0], [-1.0, -2.5]],
        P=base.P,
        Q=base.Q,
        R=base.R,
    )


def reward_matched(sc: Scenario) -> Scenario:
    """The same system with the DQN's objective: ``Q = P = I``, ``R = 0`` (reward ``−‖e‖²``)."""
    return Scenario.from_matrices(
        name=f"{sc.name}-reward",
        A=sc.A,
        B=sc.B,
        h=sc.h,
        H=sc.H,
        P=np.eye(sc.n),
        Q=np.eye(sc.n),
        R=np.zeros((sc.m, sc.m)),
        allow_singular_R=True,
    )
