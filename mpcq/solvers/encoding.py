"""The level sets as binaries: the encoding the MIQP/MILP peers (``scip``, ``highs``, ``gurobi``,
``daqp``) share.

>>> values, exists = one_hot(((-1, 0, 1), (0, 1)))
>>> values.tolist(), exists.tolist()
([[-1.0, 1.0], [1.0, 0.0]], [[True, True], [True, False]])
"""

from __future__ import annotations

import numpy as np

__all__ = ["one_hot"]


def one_hot(levels: tuple[tuple[int, ...], ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(values, exists)`` (m, Lmax): channel ``i``'s nonzero levels padded with 0, and where a
    level exists; ``u_i = Σ_l values[i, l] b_{i,l}`` with binaries ``Σ_l b_{i,l} ≤ 1``."""
    nonzero = [[v for v in lv if v != 0] for lv in levels]
    width = max(len(v) for v in nonzero)
    values = np.zeros((len(levels), width))
    exists = np.zeros((len(levels), width), bool)
    for i, vals in enumerate(nonzero):
        values[i, : len(vals)] = vals
        exists[i, : len(vals)] = True
    return values, exists
