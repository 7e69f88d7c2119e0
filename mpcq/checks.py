"""Input checks shared by the public entry points; each raises one clear MpcqInputError."""

from __future__ import annotations

from typing import Any

import numpy as np

from mpcq.alphabet import normalise_mask
from mpcq.errors import MpcqInputError


def as_state(value: Any, n: int, name: str) -> np.ndarray:
    """A finite float vector of length ``n``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(f"{name} must be a vector of {n} numbers") from None
    if arr.shape != (n,):
        raise MpcqInputError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MpcqInputError(f"{name} contains NaN or infinite entries")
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
        return None if mask is None else np.broadcast_to(mask, (horizon, m)).copy()
    if arr.shape != (horizon, m):
        raise MpcqInputError(f"channel mask must have shape ({m},) or ({horizon}, {m}), got {arr.shape}")
    rows = [normalise_mask(row, m) for row in arr]
    if all(row is None for row in rows):
        return None
    return np.array([np.ones(m, bool) if row is None else row for row in rows])
