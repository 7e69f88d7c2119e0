"""The compiled updates of :class:`mpcq.loop.observer.Observer` (docs/design.md §9).

An update is a few dozen multiply-adds; what it costs from Python is the call. So the observer
keeps everything it needs in one float vector, ``work`` (laid out by :func:`pack`), and each update
is one call through its entry point (:mod:`mpcq.common.compiled`): no type dispatch, few arrays to
unbox. The estimate :func:`correct` returns is written into the next row of a block the observer
allocates once per many rows: a fresh numpy array costs about as much as the update itself. The
Python side guarantees the exact types (float64 1-D ``y``; float64 or int8 1-D ``u``); the kernels
check the sizes and finiteness themselves. Imported when the first observer is built.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq.common.compiled import compile_entry

__all__ = [
    "CORRECTED",
    "HEADER",
    "NEXT_ROW",
    "NOT_FINITE",
    "WRONG_PATTERN",
    "WRONG_SIZE",
    "correct",
    "pack",
    "predict",
    "predict_correct",
    "predict_levels",
    "predict_levels_correct",
    "predict_with",
]

#: What the compiled updates return when they refuse their input (negative; else the row written or
#: 0): a non-finite or wrong-sized ``y``, a wrong-sized ``u``.
NOT_FINITE, WRONG_SIZE, WRONG_PATTERN = -1, -2, -3
#: ``work[:HEADER]``: the estimated size, p_m, m, then ``work[CORRECTED]`` 1.0 once corrected (0.0:
#: holding a prior) and ``work[NEXT_ROW]`` the row of the estimates' block :func:`correct` writes next.
HEADER, CORRECTED, NEXT_ROW = 5, 3, 4


def pack(measure: np.ndarray, gain: np.ndarray, step: np.ndarray) -> np.ndarray:
    """The work vector: the header, the prior and the posterior (``size`` each), ``Cm`` (p_m ×
    size), ``Lᵀ`` (p_m × size) and the time update ``[A | B | g]`` (size × (size + m + 1)),
    row-major."""
    size, p = gain.shape
    m = step.shape[1] - size - 1
    header = np.array([size, p, m, 0.0, 0.0])
    return np.concatenate([header, np.zeros(2 * size), measure.ravel(), gain.T.ravel(), step.ravel()])


@njit(inline="always")
def _sizes(work):  # pragma: no cover - compiled
    return int(work[0]), int(work[1]), int(work[2])


@njit(inline="always")
def _refused(work, y):  # pragma: no cover - compiled
    """0 where ``y`` is a measurement of the right size and finite, else ``WRONG_SIZE`` /
    ``NOT_FINITE``."""
    p = int(work[1])
    if y.shape[0] != p:
        return WRONG_SIZE
    for r in range(p):
        if not np.isfinite(y[r]):
            return NOT_FINITE
    return 0


@njit(inline="always")
def _measurement_update(work, y, rows):  # pragma: no cover - compiled
    """posterior = prior + L (y − Cm prior), its first ``n = rows.shape[1]`` entries also into the
    next row of ``rows`` (in turn, from 0 again after the last); returns that row. ``y`` checked."""
    size, p, _ = _sizes(work)
    prior, posterior = HEADER, HEADER + size
    cm = posterior + size
    lt = cm + p * size
    for i in range(size):
        work[posterior + i] = work[prior + i]
    for r in range(p):
        innovation = y[r]
        for c in range(size):
            innovation -= work[cm + r * size + c] * work[prior + c]
        for i in range(size):
            work[posterior + i] += work[lt + r * size + i] * innovation
    work[CORRECTED] = 1.0
    row = int(work[NEXT_ROW])
    for i in range(rows.shape[1]):
        rows[row, i] = work[posterior + i]
    work[NEXT_ROW] = (row + 1) % rows.shape[0]
    return row


def _correct(work, y, rows):  # pragma: no cover - compiled
    """The measurement update; the row of ``rows`` written, or ``WRONG_SIZE`` / ``NOT_FINITE``
    (then nothing is written)."""
    refused = _refused(work, y)
    if refused:
        return refused
    return _measurement_update(work, y, rows)


@njit(inline="always")
def _advance(work, step, offset, u):  # pragma: no cover - compiled
    """prior = A x + B u + g from the posterior (or, two predictions in a row, the last prior),
    with ``[A | B | g]`` row-major in ``step[offset:]``; 0, or ``WRONG_PATTERN`` (nothing written)."""
    size, _, m = _sizes(work)
    if u.shape[0] != m:
        return WRONG_PATTERN
    prior, posterior = HEADER, HEADER + size
    if work[CORRECTED] != 1.0:
        # from the last prior: it moves to the posterior's place (unused until the next correct),
        # so the prior can be written in place without a temporary
        for i in range(size):
            work[posterior + i] = work[prior + i]
    width = size + m + 1
    for i in range(size):
        row = offset + i * width
        acc = step[row + size + m]
        for c in range(size):
            acc += step[row + c] * work[posterior + c]
        for j in range(m):
            acc += step[row + size + j] * u[j]
        work[prior + i] = acc
    work[CORRECTED] = 0.0
    return 0


def _predict(work, u):  # pragma: no cover - compiled
    """The time update with the packed model."""
    size, p, _ = _sizes(work)
    return _advance(work, work, HEADER + 2 * size + 2 * p * size, u)


def _predict_correct(work, u, y, rows):  # pragma: no cover - compiled
    """The time update with ``u``, then the measurement update with ``y``: the row written, or
    ``WRONG_PATTERN`` / ``WRONG_SIZE`` / ``NOT_FINITE`` (then nothing is written)."""
    size, p, m = _sizes(work)
    if u.shape[0] != m:
        return WRONG_PATTERN
    refused = _refused(work, y)
    if refused:
        return refused
    _advance(work, work, HEADER + 2 * size + 2 * p * size, u)
    return _measurement_update(work, y, rows)


def _predict_with(work, step, u):  # pragma: no cover - compiled
    """The time update with this step's own ``[A | B | g]`` (size, size + m + 1)."""
    return _advance(work, step.ravel(), 0, u)


correct = compile_entry(_correct, "int64(float64[::1], float64[:], float64[:, ::1])")
predict = compile_entry(_predict, "int64(float64[::1], float64[:])")
#: the same for an int8 pattern, as the solvers return them (no conversion on the way in)
predict_levels = compile_entry(_predict, "int64(float64[::1], int8[:])")
#: predict then correct in one call (float64 or int8 u)
predict_correct = compile_entry(
    _predict_correct, "int64(float64[::1], float64[:], float64[:], float64[:, ::1])"
)
predict_levels_correct = compile_entry(
    _predict_correct, "int64(float64[::1], int8[:], float64[:], float64[:, ::1])"
)
predict_with = compile_entry(_predict_with, "int64(float64[::1], float64[:, ::1], float64[:])")
