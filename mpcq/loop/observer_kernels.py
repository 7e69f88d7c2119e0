"""The compiled updates of :class:`mpcq.loop.observer.Observer` (docs/design.md §9): one numba call
per measurement update and per time update, on the arrays the observer packs once (each numba call
pays per array it is given). Imported when the first observer is built."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["NOT_FINITE", "WRONG_SIZE", "correct", "predict"]

#: What the compiled updates return when they refuse their input (0: done).
NOT_FINITE, WRONG_SIZE = 1, 2


@njit(cache=True)
def correct(measure, states, y):  # pragma: no cover - compiled
    """``states[1] = states[0] + L (y − Cm states[0])`` with ``measure = [Cm; Lᵀ]``; 0, or
    ``WRONG_SIZE`` / ``NOT_FINITE`` (then nothing is written)."""
    p, size = measure.shape[1], measure.shape[2]
    if y.shape[0] != p:
        return 2
    for r in range(p):
        if not np.isfinite(y[r]):
            return 1
    for i in range(size):
        states[1, i] = states[0, i]
    for r in range(p):
        innovation = y[r]
        for c in range(size):
            innovation -= measure[0, r, c] * states[0, c]
        for i in range(size):
            states[1, i] += measure[1, r, i] * innovation
    return 0


@njit(cache=True)
def predict(step, states, u, corrected):  # pragma: no cover - compiled
    """The prior ``states[0] = A x + B u + g`` from the posterior ``x = states[1]`` (or, not
    ``corrected``, the last prior), ``step = [A | B | g]``; 0, or ``WRONG_SIZE`` (nothing written)."""
    size = step.shape[0]
    m = step.shape[1] - size - 1
    if u.shape[0] != m:
        return 2
    source = 1 if corrected else 0
    out = np.empty(size)
    for i in range(size):
        acc = step[i, size + m]
        for c in range(size):
            acc += step[i, c] * states[source, c]
        for j in range(m):
            acc += step[i, size + j] * u[j]
        out[i] = acc
    states[0, :] = out
    return 0
