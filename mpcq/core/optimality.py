"""What *optimal* means (docs/design.md §1): one tie tolerance for every solver, report and benchmark.

Several sequences can tie. A cost is as good as the optimum ``J*`` when it lies within
``TIE_RTOL · (1 + |J*|)`` of it; a first move is *optimal* when the best cost with that first move
is, and two solvers *agree* when their costs are, each measured from the other's.

>>> tie_tolerance(0.0), float(tie_tolerance(np.array([1.0, -3.0]))[1])
(1e-09, 4e-09)
>>> agrees(np.array([1.0, 1.1]), np.array([1.0 + 1e-10, 1.0])).tolist()
[True, False]
"""

from __future__ import annotations

import numpy as np

__all__ = ["TIE_RTOL", "agrees", "tie_tolerance"]

#: The relative tie tolerance of docs/design.md §1 (the compiled kernels use the same number).
TIE_RTOL = 1e-9


def tie_tolerance(best_cost: float | np.ndarray) -> float | np.ndarray:
    """Two costs within this of ``J*`` are equally optimal: ``TIE_RTOL · (1 + |J*|)`` (elementwise
    for an array)."""
    if isinstance(best_cost, np.ndarray):
        return TIE_RTOL * (1.0 + np.abs(best_cost))
    return TIE_RTOL * (1.0 + abs(best_cost))


def agrees(cost: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Where ``cost`` is as good as ``reference`` and no better than it by more than the tolerance:
    ``|cost − reference| <= tie_tolerance(reference)`` (non-finite entries never agree)."""
    cost, reference = np.asarray(cost, dtype=float), np.asarray(reference, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.abs(cost - reference) <= tie_tolerance(reference)
