"""Learned policies past the alphabet: per-channel level heads (DESIGN.md §6).

A classifier over directions needs the alphabet, and ``3^m`` classes cannot be enumerated for
``m > 13``. :class:`ChannelPolicy` predicts what scales with ``m`` instead: the MPC's optimal first
pattern ``u_0`` channel by channel. The network's last layer has ``m × G`` outputs (``G`` levels on
the union grid of the channels' level sets, ``{-1, 0, 1}`` for ternary channels), one softmax per
channel, trained with the per-channel cross-entropies summed (:func:`mpcq.surrogate.train_surrogate`
with ``head="channels"``). A decision is decoded by an argmax per channel over the levels that
channel has, with dropped channels forced to 0. The features must exist for any ``m``
(``e``, ``v``, ``x_qs``; not the alphabet's ``qdir``/``qres``).

The checkpoint is the ordinary surrogate checkpoint of :mod:`mpcq.policy` with
``architecture.output = "channels"`` and ``architecture.levels`` (the grid); :func:`mpcq.policy.load_policy`
loads it as a :class:`ChannelPolicy`.

Examples
--------
>>> import numpy as np
>>> from mpcq.heads import decode_channels
>>> logits = np.array([[[0.1, 0.2, 3.0], [2.0, 0.0, 0.0]]])  # 1 row, 2 channels, levels -1, 0, 1
>>> decode_channels(logits, np.array([-1, 0, 1]), np.ones((2, 3), bool)).tolist()
[[1, -1]]
>>> decode_channels(logits, np.array([-1, 0, 1]), np.ones((2, 3), bool), np.array([[False, True]])).tolist()
[[0, -1]]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpcq.checks import as_state, as_states, batch_masks
from mpcq.errors import MpcqInputError
from mpcq.features import alphabet_enumerable
from mpcq.policy import MLPPolicy
from mpcq.scenario import Scenario

__all__ = ["ChannelPolicy", "channel_grid", "decode_channels", "level_targets", "run_pattern_policy"]


def channel_grid(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(grid, allowed)``: the union of the channels' levels (G,) ascending, and ``allowed``
    (m, G) — whether channel ``i`` has level ``grid[g]``.

    >>> import mpcq
    >>> grid, allowed = channel_grid(mpcq.load_scenario("paper"))
    >>> grid.tolist(), allowed.shape
    ([-1, 0, 1], (4, 3))
    """
    grid = np.array(sorted({v for lv in sc.levels for v in lv}), dtype=np.int64)
    allowed = np.array([[v in lv for v in grid] for lv in sc.levels], dtype=bool)
    return grid, allowed


def level_targets(patterns: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Patterns (B, m) as level indices (B, m) into ``grid``: the per-channel training targets."""
    index = np.searchsorted(grid, patterns)
    if np.any(index >= len(grid)) or np.any(grid[np.clip(index, 0, len(grid) - 1)] != patterns):
        raise MpcqInputError("a pattern holds a level outside its scenario's level sets")
    return index


def decode_channels(
    logits: np.ndarray, grid: np.ndarray, allowed: np.ndarray, masks: np.ndarray | None = None
) -> np.ndarray:
    """Patterns (B, m) int8 from per-channel scores (B, m, G): the best level each channel has,
    0 on channels a mask (B, m) or (m,) drops."""
    scores = np.where(allowed, logits, -np.inf)
    pattern = grid[np.argmax(scores, axis=2)].astype(np.int8)
    if masks is not None:
        pattern = np.where(masks, pattern, 0).astype(np.int8)
    return pattern


class ChannelPolicy(MLPPolicy):
    """A surrogate whose network scores each channel's levels (see the module docs).

    :meth:`act_pattern` works for every ``m``; :meth:`act` and :meth:`act_batch` return the
    full-alphabet label of the decided pattern's direction where an alphabet exists, and raise
    MpcqInputError past it (use :meth:`act_pattern`). Step limits are not supported (the decoder
    would need the reachable levels); switching terms are (through the ``u_prev`` feature).
    """

    def __init__(self, scenario: Scenario, layers, mean, scale, features, meta) -> None:
        super().__init__(scenario, layers, mean, scale, features, meta)
        self.grid, self.allowed = channel_grid(scenario)
        if list(self.grid) != list(meta["architecture"].get("levels", [])):
            raise MpcqInputError("this channel-head checkpoint's levels differ from its scenario's; retrain")
        if self.layers[-1][0].shape[0] != scenario.m * len(self.grid):
            raise MpcqInputError(
                f"a channel head needs {scenario.m} x {len(self.grid)} outputs, the network has "
                f"{self.layers[-1][0].shape[0]}; retrain"
            )
        if scenario.max_step is not None:
            raise MpcqInputError("per-channel heads do not support step limits (max_step); use a classifier")
        #: whether :meth:`act` can return labels (an enumerable alphabet)
        self.has_labels = alphabet_enumerable(scenario)
        self._G = len(self.grid)
        # single decisions on features all linear in z = [x_qs, x_ref] (the default e, v, x_qs) fold
        # the feature map into the first layer: one product from z, as the compiled classifier does
        self._fold = None
        matrix, columns = self._features.linear_part()
        if len(columns) == self._first[0].shape[0] and np.array_equal(columns, np.arange(len(columns))):
            Wt, b1 = self._first
            self._fold = (np.ascontiguousarray(matrix @ Wt), b1)
            self._grid8 = self.grid.astype(np.int8)
            self._uniform = bool(self.allowed.all())

    def __repr__(self) -> str:
        return f"ChannelPolicy({self.scenario.name!r}, N={self.horizon}, hidden={self.hidden})"

    def act_pattern_batch(
        self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any
    ) -> np.ndarray:
        """Patterns (B, m) int8 for states (B, n); ``available`` (m,) or (B, m); ``general`` may
        hold ``u_prev`` (B, m) where the scenario needs it."""
        n, m = self.scenario.n, self.scenario.m
        X = as_states(Xqs, n, "Xqs")
        Xr = None if Xref is None else as_states(Xref, n, "Xref")
        up = self._context(len(X), **general)
        return self._decide(X, Xr, up, batch_masks(available, len(X), m))

    def _decide(self, X, Xr, up, masks) -> np.ndarray:
        F = self._features(X, Xr, up)
        self._note_support(F)
        Wt, b = self._first
        h = F @ Wt + b
        for Wt, b in self._rest:
            h = np.maximum(h, 0.0) @ Wt + b
        return decode_channels(h.reshape(len(X), self.scenario.m, self._G), self.grid, self.allowed, masks)

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The pattern (m,) int8 decided for one state (pair)."""
        n, m = self._n, self.scenario.m
        xq = as_state(x_qs, n, "x_qs")[None]
        xr = None if x_ref is None else as_state(x_ref, n, "x_ref")[None]
        up = self._context(1, **general)
        mask = None
        if available is not None:
            mask = np.asarray(available, dtype=bool)
            if mask.shape != (m,):
                raise MpcqInputError(f"available must be a bool array of shape ({m},), got {mask.shape}")
        if self._fold is None or up is not None or not self._uniform:
            return self._decide(xq, xr, up, mask)[0]
        if self._box is not None:
            self._note_single(xq[0], None if xr is None else xr[0])
        Wz, b1 = self._fold
        n = self._n
        h = xq[0] @ Wz[:n] + b1
        if xr is not None:
            h += xr[0] @ Wz[n:]
        for Wt, b in self._rest:
            h = np.maximum(h, 0.0) @ Wt + b
        pattern = self._grid8[np.argmax(h.reshape(m, self._G), axis=1)]
        return pattern if mask is None else np.where(mask, pattern, 0).astype(np.int8)

    def _labels(self, patterns: np.ndarray) -> np.ndarray:
        if not self.has_labels:
            raise MpcqInputError(
                f"scenario '{self.scenario.name}' has {self.scenario.m} channels, too many patterns for "
                "direction labels: use act_pattern (or act_pattern_batch)"
            )
        return np.asarray(self.scenario.alphabet().label_of_pattern(patterns))

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        """The full-alphabet label of :meth:`act_pattern`'s pattern (only where an alphabet exists)."""
        return int(self._labels(self.act_pattern(x_qs, x_ref, available, **general)))

    def act_batch(self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """Labels (B,) of :meth:`act_pattern_batch`'s patterns (only where an alphabet exists)."""
        return self._labels(self.act_pattern_batch(Xqs, Xref, available, **general))

    def torch_module(self):  # the ONNX export assumes a label classifier
        raise MpcqInputError("a per-channel head has no label outputs; export supports classifiers only")


def run_pattern_policy(
    policy: Any, x0: np.ndarray, steps: int, sc: Scenario | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop of any policy with ``act_pattern`` (an :class:`~mpcq.mpc.MPC` too), no dropout:
    ``(x_ref (T+1, n), x_qs (T+1, n), patterns (T, m))`` from ``x_qs = x_ref = x0``.

    :func:`mpcq.simulate.simulate` takes labels from learned policies, which do not exist past the
    alphabet; this loop applies patterns, as DESIGN.md §5's ``act_pattern`` gives them.
    """
    from mpcq.mpc import MPC

    sc = sc or policy.scenario
    x_ref = np.asarray(x0, float).copy()
    x_qs = x_ref.copy()
    refs, states, patterns = [x_ref], [x_qs], []
    warm = None
    for _ in range(steps):
        if isinstance(policy, MPC):  # the receding-horizon incumbent, as simulate() gives it
            sol = policy.solve(x_qs, x_ref, warm_start=warm)
            pattern = sol.u[0]
            warm = np.vstack([sol.u[1:], np.zeros((1, sc.m), np.int8)])
        else:
            pattern = policy.act_pattern(x_qs, x_ref)
        x_qs = sc.Ad @ x_qs + sc.Bd @ pattern + (0 if sc.w is None else sc.w)
        x_ref = sc.Phi @ x_ref
        refs.append(x_ref)
        states.append(x_qs)
        patterns.append(np.asarray(pattern, np.int8))
    return np.array(refs), np.array(states), np.array(patterns)
