"""Labels and the previous pattern: what a policy may pick under a channel mask and step limits, the
pattern that applies a label, and the one check of ``u_prev``.

>>> import mpcq
>>> sc = mpcq.load_scenario("paper")
>>> label_pattern(sc, 12).tolist(), int(blocked_labels(sc, np.array([0, 1, 1, 1], bool), None).sum())
([0, 0, 0, 0], 10)
>>> previous_patterns(mpcq.load_scenario("npc-drive"), [1, 0, -1]).tolist()
[1, 0, -1]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpcq.common.checks import normalise_mask
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario

__all__ = ["blocked_labels", "breaks_step_limits", "label_pattern", "previous_patterns"]


def previous_patterns(scenario: Scenario, u_prev: Any, count: int | None = None) -> np.ndarray:
    """``u_prev`` checked against the level sets: for one solve (``count`` None) an (m,) int64
    pattern; for ``count`` rows one (m,) pattern for all or (count, m), as (count, m) int8.

    Every entry must be one of its channel's levels; anything else is one clear line.
    """
    m = scenario.m
    raw = np.asarray(u_prev)
    shape = (m,) if count is None else (count, m)
    if count is not None and raw.shape == (m,):
        raw = np.broadcast_to(raw, shape)
    if raw.shape != shape:
        want = f"({m},)" if count is None else f"({m},) or ({count}, {m})"
        raise MpcqInputError(f"`u_prev` must have shape {want}, got {raw.shape}")
    try:
        levels = raw.astype(np.int64) if raw.dtype.kind in "iu" else np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError("`u_prev` must be integer levels") from None
    allowed, low = scenario.level_table
    shift = np.rint(levels).astype(np.int64) - low if levels.dtype.kind == "f" else levels - low
    inside = (levels == shift + low) & (shift >= 0) & (shift < allowed.shape[1])
    inside &= allowed[np.arange(m), np.clip(shift, 0, allowed.shape[1] - 1)]
    if not inside.all():
        channel = int(np.flatnonzero(~inside.reshape(-1, m).all(axis=0))[0])
        raise MpcqInputError(
            f"`u_prev` must be {m} levels, entry i in channel i's level set (channel {channel} takes "
            f"{list(scenario.levels[channel])}); got {np.asarray(u_prev).tolist()}"
        )
    prev = shift + low
    return prev if count is None else np.ascontiguousarray(prev, dtype=np.int8)


def breaks_step_limits(scenario: Scenario, delta: np.ndarray) -> np.ndarray:
    """Where a transition ``delta`` (..., m) exceeds a channel's ``max_step``."""
    if scenario.max_step is None:
        return np.zeros(delta.shape[:-1], bool)
    return np.any(np.abs(delta) > scenario.max_step, axis=-1)


def blocked_labels(scenario: Scenario, mask: np.ndarray | None, u_prev: np.ndarray | None) -> np.ndarray:
    """Which labels (K,) bool a policy may not pick: those not available under the channel
    ``mask`` and, with step limits, the patterns ``u_prev`` cannot reach in one step."""
    full = scenario.alphabet()
    blocked = np.zeros(len(full), bool)
    if mask is not None:
        blocked[:] = True
        blocked[scenario.alphabet(mask).labels] = False
    if u_prev is not None and scenario.max_step is not None:
        delta = full.patterns.astype(float) - np.asarray(u_prev, float)[None, :]
        blocked |= breaks_step_limits(scenario, delta)
    return blocked


def label_pattern(scenario: Scenario, label: int, available: Any = None) -> np.ndarray:
    """The pattern (m,) int8 that applies direction ``label``: its cheapest available one."""
    al = scenario.alphabet(normalise_mask(available, scenario.m))
    return al.patterns[al.position(int(label))].copy()
