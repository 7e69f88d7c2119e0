"""The status words of a solve, in one place, and the rule that reports them.

Only :data:`OPTIMAL` means the optimum was proven, and only for a finite cost.

>>> reported_status(OPTIMAL, float("inf")), reported_status(TIME_LIMIT, 3.0)
('error', 'time_limit')
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ERROR", "INFEASIBLE", "OPTIMAL", "POLICY", "STATUSES", "TIME_LIMIT", "reported_status",
           "reported_statuses"]  # fmt: skip

#: proven optimal, with a finite cost
OPTIMAL = "optimal"
#: the best sequence found when the time ran out, not proven
TIME_LIMIT = "time_limit"
#: step limits and dropped channels admit no sequence (the cost is ``inf``)
INFEASIBLE = "infeasible"
#: the solver failed, or claimed optimality for a non-finite cost
ERROR = "error"
#: not a solve: a learned policy decided the step (closed loops record it in a solve's place)
POLICY = "policy"
#: every status a solve can end with
STATUSES = (OPTIMAL, TIME_LIMIT, INFEASIBLE, ERROR)


def reported_status(status: str, cost: float) -> str:
    """The status to report for a solve that ended with ``status`` and cost ``J = cost``.

    A non-finite ``J`` (an overflowed or NaN cost) proves nothing, so a solve that claims
    ``OPTIMAL`` for one is reported as ``ERROR``; every other status is kept.
    """
    return ERROR if status == OPTIMAL and not math.isfinite(cost) else status


def reported_statuses(status: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """:func:`reported_status` for a batch: ``OPTIMAL`` rows with a non-finite cost become ``ERROR``."""
    status = np.asarray(status, dtype=object).copy()
    status[(status == OPTIMAL) & ~np.isfinite(cost)] = ERROR
    return status
