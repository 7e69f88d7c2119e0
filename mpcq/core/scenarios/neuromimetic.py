"""On/off channels: the paper's system driven by agonist/antagonist pairs (docs/design.md §2)."""

from __future__ import annotations

import numpy as np

from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.paper import paper

__all__ = ["binary_neuromimetic"]


def binary_neuromimetic() -> Scenario:
    """The paper's system with on/off channels: ``levels = [0, 1]`` on 8 channels in agonist /
    antagonist pairs, two per direction of each axis, ``B = [[1,1,-1,-1,0,0,0,0],[0,0,0,0,1,1,-1,-1]]``.

    On/off channels can only push one way, so the paper's ``B`` (whose second axis has two channels
    pushing the same way) could not emulate ``H``; two opposed pairs per axis reach every step in
    ``{-2,-1,0,1,2}·h`` per axis, the paper's 5×5 grid of 25 directions, so the two problems are
    directly comparable. Same ``H``, ``h``, ``P``, ``Q`` and ``R = 0.05·I`` as ``paper``.
    """
    base = paper()
    return Scenario.from_matrices(
        name="binary-neuromimetic",
        A=base.A,
        B=[[1, 1, -1, -1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 1, -1, -1]],
        h=base.h,
        H=base.H,
        P=base.P,
        Q=base.Q,
        R=0.05 * np.eye(8),
        levels=[0, 1],
    )
