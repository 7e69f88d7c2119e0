"""Learned policies past the alphabet: per-channel level heads (docs/design.md §5).

A classifier over directions needs the alphabet, and ``3^m`` classes cannot be enumerated for
``m > 13``. :class:`ChannelPolicy` predicts what scales with ``m`` instead: the MPC's optimal first
pattern ``u_0`` channel by channel. The network's last layer has ``m × G`` outputs (``G`` levels on
the union grid of the channels' level sets, ``{-1, 0, 1}`` for ternary channels), one softmax per
channel, trained with the per-channel cross-entropies summed (:func:`mpcq.learn.surrogate.train_surrogate`
with ``head="channels"``). The features must exist for any ``m`` (``e``, ``v``, ``x_qs``; not the
alphabet's ``qdir``/``qres``).

A decision is decoded from the heads' scores in one of four ways (:data:`DECODES`, the checkpoint's
``architecture.decode``, :attr:`ChannelPolicy.decode`):

* ``"argmax"``: each channel's best-scored level (dropped channels 0);
* ``"search"`` (the default for new checkpoints below :data:`PAIRS_FROM_HORIZON`): that pattern,
  with the tail of the horizon at 0, is the start of a single-variable level search on the MPC's
  own cost ``J`` over the whole sequence (:mod:`mpcq.learn.heads_kernel`, in the least-squares form
  of :func:`mpcq.solvers.least_squares.least_squares_form`); the first pattern of the local minimum
  it ends in is the decision. A per-channel argmax gets almost every channel right and few whole patterns
  (one wrong channel is a wrong pattern), and the closed loop pays for the wrong ones; the search
  repairs them against the cost the MPC minimises, in a few passes of ``O(N m N n)`` each. It needs
  the standard class (no switching terms, no step limits: ``J`` is then the condensed quadratic).
* ``"pairs"``: the same search, then two-variable moves, in turn
  (:func:`mpcq.solvers.kernels.local_search.descend_pairs`: a channel in use exchanged for another,
  or a channel's move shifted to another step), from the heads' pattern and from ``u = 0``, keeping
  the sequence of lower ``J``. At long horizons the optimum is sparse and single-variable minima
  are often one exchange away from it.
* ``"drops"`` (the default from :data:`PAIRS_FROM_HORIZON` on): the pair search from the heads'
  pattern alone, then restarted from its minimum with each move of the first two steps held at 0
  in turn (:func:`mpcq.solvers.kernels.local_search.descend_drops`), keeping the lowest ``J``. A
  pair minimum that is not the optimum is mostly two exchanges from it, each raising ``J`` alone:
  on a trained policy's closed-loop decisions on ``overcomplete-m128`` at N = 5 the restarts leave
  18 % of them above the optimum where the two starts of ``"pairs"`` leave 25 %
  (``benchmarks/results/learning_at_scale.md`` for the closed loops).

:meth:`ChannelPolicy.act_sequence` returns the searched sequence (N, m) itself: the incumbent the
``guided`` solver (:mod:`mpcq.solvers.guided`) hands the exact search, in one call.

The checkpoint is the ordinary surrogate checkpoint of :mod:`mpcq.learn.checkpoint` with
``architecture.output = "channels"``, ``architecture.levels`` (the grid) and ``architecture.decode``;
:func:`mpcq.learn.checkpoint.load_policy` loads it as a :class:`ChannelPolicy` (a checkpoint without a
decode setting decodes by ``"argmax"``, as it was trained to be judged).

Examples
--------
>>> import numpy as np
>>> from mpcq.learn.heads import decode_channels
>>> logits = np.array([[[0.1, 0.2, 3.0], [2.0, 0.0, 0.0]]])  # 1 row, 2 channels, levels -1, 0, 1
>>> decode_channels(logits, np.array([-1, 0, 1]), np.ones((2, 3), bool)).tolist()
[[1, -1]]
>>> decode_channels(logits, np.array([-1, 0, 1]), np.ones((2, 3), bool), np.array([[False, True]])).tolist()
[[0, -1]]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.learn.checkpoint import Checkpoint, register_network
from mpcq.learn.forward import pack_layers
from mpcq.learn.heads_kernel import NO_SEARCH, OUTSIDE_FLAG, SINGLE_SEARCH, channel_kernels
from mpcq.learn.level_search import (
    MOVES,
    NO_GRAM,
    PAIR_MOVES,
    SearchArrays,
    channel_grid,
    check_searchable,
    plan_start,
    search_arrays,
)
from mpcq.learn.mlp import MLPPolicy
from mpcq.solvers.kernels.local_search import pair_work

__all__ = [
    "DECODES",
    "PAIRS_FROM_HORIZON",
    "ChannelPolicy",
    "checkpoint_decode",
    "decode_channels",
    "default_decode",
    "level_targets",
]

#: How a :class:`ChannelPolicy` turns its scores into a pattern (see the module docs).
DECODES = ("argmax", "search", "pairs", "drops")
#: The kernels' search setting of each decode (the searches' own from :data:`~mpcq.learn.level_search.MOVES`).
_SEARCH = {"argmax": NO_SEARCH, **MOVES}
#: New checkpoints of the standard class decode by ``"drops"`` (pair moves and restarts) from this
#: horizon on, ``"search"`` below.
PAIRS_FROM_HORIZON = 4


def default_decode(horizon: int) -> str:
    """The decode a new channel-head checkpoint of the standard class gets at ``horizon``."""
    return "drops" if horizon >= PAIRS_FROM_HORIZON else "search"


def checkpoint_decode(architecture: dict) -> str:
    """The decode setting of a channel-head checkpoint's ``architecture`` ("argmax" for a
    checkpoint written before the setting existed, whose ``decode`` was a description)."""
    decode = architecture.get("decode")
    return decode if decode in DECODES else "argmax"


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
    would need the reachable levels); switching terms are, with ``decode="argmax"`` only (through
    the ``u_prev`` feature).

    Attributes
    ----------
    decode : str
        ``"argmax"``, ``"search"``, ``"pairs"`` or ``"drops"`` (:data:`DECODES`); from the checkpoint,
        settable, and saved by :meth:`save`.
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
        self.has_labels = scenario.enumerable
        self._G = len(self.grid)
        self._float_grid = self.grid.astype(float)  # as the compiled kernels take it
        self._kernel_args: tuple | None = None
        self._search_form: SearchArrays | None = None
        self.decode = checkpoint_decode(meta["architecture"])
        # single decisions on features all linear in z = [x_qs, x_ref] (the default e, v, x_qs) fold
        # the feature map into the first layer: one product from z, as the compiled classifier does
        self._fold = None
        matrix, columns = self._features.linear_part()
        if len(columns) == self._first[0].shape[0] and np.array_equal(columns, np.arange(len(columns))):
            Wt, b1 = self._first
            self._fold = (np.ascontiguousarray(matrix @ Wt), b1)

    def __repr__(self) -> str:
        return f"ChannelPolicy({self.scenario.name!r}, N={self.horizon}, hidden={self.hidden})"

    @property
    def decode(self) -> str:
        return self._decode

    @decode.setter
    def decode(self, value: str) -> None:
        if value not in DECODES:
            raise MpcqInputError(f"unknown decode '{value}'; choose {' or '.join(DECODES)}")
        if value != "argmax":
            self._check_searchable()
        self._decode = value
        # kept in the metadata, so a saved policy decodes as it did when saved
        self.meta["architecture"] = {**self.meta["architecture"], "decode": value}

    def _check_searchable(self) -> None:
        check_searchable(self.scenario, self.horizon)

    @property
    def _search_level(self) -> int:
        """The kernels' search setting for the sequences of :meth:`act_sequence` (single-variable
        moves unless the policy decodes by pairs)."""
        return MOVES.get(self.decode, SINGLE_SEARCH)

    def _search_arrays(self) -> SearchArrays:
        """The level search's arrays for the policy's horizon (built once per move set: the Gram
        matrix of pair moves only for a policy that decodes by pairs)."""
        pairs = self.decode in PAIR_MOVES
        if self._search_form is None or (pairs and self._search_form.G is NO_GRAM):
            self._search_form = search_arrays(self.scenario, self.horizon, pairs)
            L, p = self._search_form.At.shape[0], self._search_form.offset.shape[0]
            work = pair_work(len(self.grid), L)
            self._search_work = (np.zeros(L), np.zeros(p), np.zeros(L), np.zeros(L), work)
        return self._search_form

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

    def _decide(
        self, X, Xr, up, masks, sequences: bool = False, tails: np.ndarray | None = None
    ) -> np.ndarray:
        F = self._features(X, Xr, up)
        self._note_support(F)
        h = self.scores(F)
        m = self.scenario.m
        if self.decode == "argmax" and not sequences:
            return decode_channels(h.reshape(len(X), m, self._G), self.grid, self.allowed, masks)
        a = self._search_arrays()
        out = np.zeros((len(X), a.At.shape[0]))
        if tails is not None:  # the searches' starts beyond the first step (the heads set the first)
            out[:] = tails
        full = np.ones((len(X), m), bool) if masks is None else np.ascontiguousarray(masks, dtype=bool)
        Xr = np.zeros_like(X) if Xr is None else np.ascontiguousarray(Xr)
        channel_kernels()[1](
            np.ascontiguousarray(h), np.ascontiguousarray(X), Xr, self._float_grid, self.allowed, full,
            self._search_level, a.At, a.root_index, a.root_value, a.offset, a.diag, a.G, out,
        )  # fmt: skip
        U = out.astype(np.int8).reshape(len(X), -1, m)
        return U if sequences else U[:, 0]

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
        if self.decode != "argmax" or (self._fold is not None and up is None):
            return self._searched(xq, xr, up, mask, _SEARCH[self.decode])[:m].astype(np.int8)
        return self._decide(xq, xr, up, mask)[0]

    @property
    def warm_starts(self) -> bool:
        """Whether :meth:`act_sequence` is the decision a warm start seeds: with ``decode="pairs"``
        or ``"drops"`` (the closed loop then hands it the previous plan shifted,
        :class:`~mpcq.loop.rollout.PlanController`)."""
        return self.decode in PAIR_MOVES

    def act_sequence(
        self, x_qs: Any, x_ref: Any = None, available: Any = None, warm_start: Any = None
    ) -> np.ndarray:
        """The level search's whole sequence (N, m) int8 for one state pair: the heads' first
        pattern, the later steps from ``warm_start`` (N, m; its first step is not used) or 0,
        searched on ``J`` by pairs (and restarts) where :attr:`decode` is ``"pairs"`` (``"drops"``),
        else by single-variable moves (its first pattern is :meth:`act_pattern`'s with those
        decodes, without a warm start).
        ``available`` (m,) masks the first step only.

        It is a feasible sequence of a cost no higher than the start's, not a proven optimum: the
        ``guided`` solver hands it to the exact search as its incumbent.
        """
        self._check_searchable()
        n, m = self._n, self.scenario.m
        tail = None
        if warm_start is not None:
            tail = plan_start(self.scenario, self.horizon, warm_start, self._float_grid, self.allowed)
        xq = as_state(x_qs, n, "x_qs")[None]
        xr = None if x_ref is None else as_state(x_ref, n, "x_ref")[None]
        mask = None
        if available is not None:
            mask = np.asarray(available, dtype=bool)
            if mask.shape != (m,):
                raise MpcqInputError(f"available must be a bool array of shape ({m},), got {mask.shape}")
        searched = self._searched(xq, xr, None, mask, self._search_level, tail)
        return searched.reshape(self.horizon, m).astype(np.int8)

    def _searched(
        self, xq: np.ndarray, xr: np.ndarray | None, up, mask: np.ndarray | None, search: int,
        tail: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """The searched sequence (N·m,) float for one state pair (1, n) (the heads' pattern alone,
        (m,), for ``search`` = ``NO_SEARCH``), started beyond the first step from ``tail`` (N·m,)
        or 0: one compiled call where the features fold into the first layer, else the numpy
        network and the compiled search."""
        if self._fold is None or up is not None:
            masks = None if mask is None else mask[None]
            tails = None if tail is None else tail[None]
            return self._decide(xq, xr, up, masks, sequences=True, tails=tails)[0].ravel()
        if self._kernel_args is None:
            Wz, b1 = self._fold
            layers, dims = pack_layers(len(b1), self._rest)
            box = np.zeros((2 * self._n + 2, 0))
            if self._box is not None:
                matrix, low, high = self._zbox
                box = np.ascontiguousarray(np.vstack([matrix, low[None, :], high[None, :]]), dtype=float)
            m, n = self.scenario.m, self._n
            self._kernel_args = (
                np.ascontiguousarray(np.vstack([Wz, b1[None, :]])), np.zeros((2 * n, n)), layers, dims, box,
                self._float_grid, np.ascontiguousarray(self.allowed), np.ones(m, bool), np.zeros(n),
                # no search: its arrays are not built (nor needed outside the standard class)
                (np.zeros((m, 1)), np.zeros((m, 0), np.int64), np.zeros((m, 0)), np.zeros((1, 2 * n)),
                 np.zeros((2, m)), np.zeros(m), np.zeros(1), np.zeros(m), np.zeros(m), NO_GRAM,
                 np.zeros((1, m))),
            )  # fmt: skip
        first, quantised, layers, dims, box, grid, allowed, free, zero, plain = self._kernel_args
        At, root_index, root_value, offset, diag, U, r, lo, hi, G, work = plain
        if search != NO_SEARCH:
            At, root_index, root_value, offset, diag, G = self._search_arrays()
            U, r, lo, hi, work = self._search_work
            U[:] = 0.0 if tail is None else tail  # the heads write the first step
        # the work arrays are the policy's: copy the result out
        flag = channel_kernels()[0](
            np.ascontiguousarray(xq[0]), zero if xr is None else np.ascontiguousarray(xr[0]), first,
            quantised, layers, dims, box, grid, allowed,
            free if mask is None else np.ascontiguousarray(mask), search, At, root_index, root_value, offset,
            diag, U, r, lo, hi, G, work,
        )  # fmt: skip
        if flag & OUTSIDE_FLAG:
            self._note_outside()
        return U.copy()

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


def _channel_heads(ckpt: Checkpoint) -> ChannelPolicy:
    return ChannelPolicy(ckpt.scenario, ckpt.layers, ckpt.mean, ckpt.scale, ckpt.features, ckpt.meta)


register_network("channels", _channel_heads)
