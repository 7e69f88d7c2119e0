"""Input checks shared by the public entry points; each raises one clear MpcqInputError."""

from __future__ import annotations

from typing import Any

import numpy as np

from mpcq.common.compiled import compile_entry
from mpcq.common.errors import MpcqInputError

__all__ = [
    "as_state",
    "as_states",
    "batch_masks",
    "mask_groups",
    "normalise_mask",
    "state_vector",
    "repeated",
    "step_masks",
    "too_large",
    "unit_vector",
    "within",
]


def too_large(name: str, largest: float, limit: float) -> str:
    """The message for a state whose MPC cost would overflow (see ``HorizonModel.state_limit``)."""
    return (
        f"{name} is too large (entries up to {largest:.3g}): the MPC cost J, quadratic in the states, "
        f"would overflow; scale the states so that every |entry| <= {limit:.2g} (safe for this "
        "scenario and horizon)"
    )


_FLOAT64 = np.dtype(np.float64)
_UNIT_STRIDE = (_FLOAT64.itemsize,)


def normalise_mask(available: Any, m: int) -> np.ndarray | None:
    """Validate a channel mask; ``None`` (or all channels available) becomes ``None``.

    >>> normalise_mask([1, 0, 1], 3).tolist(), normalise_mask([True, True], 2)
    ([True, False, True], None)
    """
    if available is None:
        return None
    arr = np.asarray(available)
    if arr.shape != (m,):
        raise MpcqInputError(f"channel mask must have one entry per channel (m={m}), got shape {arr.shape}")
    if arr.dtype != bool:
        if not np.all(np.isin(arr, (0, 1))):
            raise MpcqInputError("channel mask entries must be booleans (or 0/1)")
        arr = arr.astype(bool)
    if arr.all():
        return None
    return arr.copy()


def unit_vector(value: Any, shape: tuple) -> bool:
    """Whether ``value`` is a C-contiguous float64 array of ``shape`` (n,): what a compiled entry
    point with a fixed signature takes as is.

    >>> unit_vector(np.zeros(3), (3,)), unit_vector(np.zeros((3, 2))[:, 0], (3,))
    (True, False)
    """
    return (
        type(value) is np.ndarray
        and value.dtype is _FLOAT64
        and value.shape == shape
        and value.strides == _UNIT_STRIDE
    )


def state_vector(value: Any, n: int, name: str) -> np.ndarray:
    """``value`` as a contiguous float vector of length ``n``, cheaply; a bad value goes to
    :func:`as_state` for its one-line error (finiteness is the compiled kernel's check)."""
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == (n,):
        return value if value.strides == _UNIT_STRIDE else value.copy()
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (n,):
        return as_state(value, n, name)
    return np.ascontiguousarray(arr)


def repeated(value: np.ndarray, count: int) -> np.ndarray:
    """``count`` copies of ``value`` stacked on a new first axis: a new, writeable, C-contiguous
    array (what ``np.broadcast_to(...).copy()`` gives, several times faster on the small arrays of
    one solve).

    >>> repeated(np.array([1.0, 2.0]), 3).tolist()
    [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]
    """
    out = np.empty((count, *value.shape), dtype=value.dtype)
    out[:] = value
    return out


#: Arrays up to this many entries are checked by :func:`within` in a Python loop.
_FEW = 64


def _all_below(values: np.ndarray, limit: float) -> bool:
    for entry in values.ravel():  # noqa: SIM110 (compiled: a loop, not a generator)
        if not -limit < entry < limit:
            return False
    return True


#: :func:`within`'s compiled check of a C-contiguous float64 array, by its number of dimensions,
#: compiled (or loaded from numba's cache) on first use, so that a plain ``import mpcq`` does not
#: load numba: a call takes a third of the Python loop's time on the 8-18 entries of a solve's
#: reference or stage model (0.6 against 4.0 us on 18, measured on the loaded 2-core host)
_BELOW: dict[int, Any] = {}


def _compiled_below(ndim: int) -> Any:
    layout = ", ".join([":"] * (ndim - 1) + ["::1"])
    _BELOW[ndim] = compile_entry(_all_below, f"boolean(float64[{layout}], float64)")
    return _BELOW[ndim]


def within(values: np.ndarray, limit: float) -> bool:
    """Whether every entry of the float array ``values`` is below ``limit`` in magnitude (False for
    NaN and ±inf).

    >>> within(np.array([1.0, -2.0]), 3.0), within(np.array([1.0, np.nan]), 3.0)
    (True, False)
    """
    if values.dtype is _FLOAT64 and values.flags.c_contiguous and 0 < values.ndim <= 3:
        check = _BELOW.get(values.ndim) or _compiled_below(values.ndim)
        return check(values, limit)
    if values.size <= _FEW:
        # a Python loop over a few floats is several times cheaper than numpy's reductions on a
        # tiny array (NaN fails the comparison too)
        for entry in values.ravel().tolist():  # noqa: SIM110 (a generator in all() is slower)
            if not -limit < entry < limit:
                return False
        return True
    return bool((np.abs(values) < limit).all())


def as_state(value: Any, n: int, name: str, limit: float = np.inf) -> np.ndarray:
    """A finite float vector of length ``n`` with entries below ``limit`` in magnitude."""
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == (n,) and n <= _FEW:
        # the common case of one decision, inlined (it runs twice per solve): see within()
        for entry in value.tolist():
            if not -limit < entry < limit:
                break
        else:
            return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(f"{name} must be a vector of {n} numbers") from None
    if arr.shape != (n,):
        raise MpcqInputError(f"{name} must have shape ({n},), got {arr.shape}")
    if not within(arr, limit):
        if not np.all(np.isfinite(arr)):
            raise MpcqInputError(f"{name} contains NaN or infinite entries")
        raise MpcqInputError(too_large(name, float(np.abs(arr).max()), limit))
    return arr


def step_masks(available: Any, horizon: int, m: int) -> np.ndarray | None:
    """Channel masks per horizon step, (N, m) bool, or ``None`` when every channel is available.

    ``available`` is ``None``, one mask of length ``m`` (held over the whole horizon: the dropped
    channels are assumed to stay dropped for the prediction) or an (N, m) array of per-step masks.
    """
    if available is None:
        return None
    arr = np.asarray(available)
    if arr.ndim == 1:
        mask = normalise_mask(arr, m)
        return None if mask is None else repeated(mask, horizon)
    if arr.shape != (horizon, m):
        raise MpcqInputError(f"channel mask must have shape ({m},) or ({horizon}, {m}), got {arr.shape}")
    rows = [normalise_mask(row, m) for row in arr]
    if all(row is None for row in rows):
        return None
    return np.array([np.ones(m, bool) if row is None else row for row in rows])


def as_states(value: Any, n: int, name: str, limit: float = np.inf) -> np.ndarray:
    """A finite float array of shape (B, n) with entries below ``limit`` in magnitude."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(f"{name} must be an array of shape (B, {n})") from None
    if arr.ndim != 2 or arr.shape[1] != n:
        raise MpcqInputError(f"{name} must have shape (B, {n}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise MpcqInputError(f"{name} contains NaN or infinite entries (row {bad})")
    if limit < np.inf and not (np.abs(arr) < limit).all():
        bad = int(np.flatnonzero((np.abs(arr) >= limit).any(axis=1))[0])
        raise MpcqInputError(too_large(f"{name} (row {bad})", float(np.abs(arr[bad]).max()), limit))
    return np.ascontiguousarray(arr)


def mask_groups(masks: np.ndarray):
    """Yield ``(mask, rows)`` for each distinct row of ``masks`` (B, m), so per-mask work runs once."""
    for mask in np.unique(masks, axis=0):
        yield mask, np.all(masks == mask, axis=1)


def batch_masks(available: Any, batch: int, m: int) -> np.ndarray | None:
    """One channel mask per instance, (B, m) bool, or ``None`` when all channels are available."""
    if available is None:
        return None
    arr = np.asarray(available)
    if arr.ndim == 1:
        mask = normalise_mask(arr, m)
        return None if mask is None else repeated(mask, batch)
    if arr.shape != (batch, m):
        raise MpcqInputError(f"channel masks must have shape ({m},) or ({batch}, {m}), got {arr.shape}")
    if arr.dtype != bool:
        if not np.all(np.isin(arr, (0, 1))):
            raise MpcqInputError("channel mask entries must be booleans (or 0/1)")
        arr = arr.astype(bool)
    return None if arr.all() else arr.copy()
