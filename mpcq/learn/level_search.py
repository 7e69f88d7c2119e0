"""The level search alone: the per-channel policies' decoder started from ``u = 0``, with no network.

:class:`~mpcq.learn.heads.ChannelPolicy` decodes its heads' pattern by a local search on the MPC's
own cost ``J`` (single-variable level changes, then, with ``decode="pairs"``, two-variable moves;
:mod:`mpcq.learn.heads_kernel`). How much of a learned policy's quality is the network's and how much
the search's is only known against the same search started from nothing: :class:`LevelSearchPolicy`
is that baseline, a controller in its own right (``kind = "search"``: judged, like a surrogate,
against the exact MPC of its horizon). Every report on learned channel policies shows it
(``benchmarks/results/learning_at_scale.md``).

:func:`search_arrays` builds the search's arrays for a scenario and horizon; both users share it.

Examples
--------
>>> import mpcq
>>> search = LevelSearchPolicy("overcomplete-m32", 3)
>>> search.act_pattern([0.3, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]).shape
(32,)
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks
from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.learn.heads_kernel import DROP_SEARCH, PAIR_SEARCH, SINGLE_SEARCH, channel_kernels
from mpcq.solvers.kernels.local_search import pair_table, pair_work
from mpcq.solvers.least_squares import least_squares_form

__all__ = [
    "MOVES",
    "PAIR_MOVES",
    "LevelSearchPolicy",
    "SearchArrays",
    "channel_grid",
    "check_searchable",
    "plan_start",
    "search_arrays",
]

#: The move sets of the search: ``"search"`` single-variable level changes, ``"pairs"`` then
#: two-variable moves (from the start and from u = 0), ``"drops"`` pairs with restarts from the
#: start alone (:func:`~mpcq.solvers.kernels.local_search.descend_drops`) (the names of
#: :data:`mpcq.learn.heads.DECODES`).
MOVES = {"search": SINGLE_SEARCH, "pairs": PAIR_SEARCH, "drops": DROP_SEARCH}
#: The move sets that make pair moves: they need the pair table, and the closed loop seeds them
#: with the previous plan.
PAIR_MOVES = ("pairs", "drops")

#: The Gram argument of a search that makes no pair moves (never read).
NO_GRAM = np.zeros((1, 1))


class SearchArrays(NamedTuple):
    """What the compiled search takes for one scenario and horizon (see :func:`search_arrays`)."""

    At: np.ndarray  #: the dense rows' ``Aᵀ`` (L, p) of :func:`~mpcq.solvers.least_squares.least_squares_form`
    #: its sparse root rows of a coupled ``R``: each column's rows and values (L, w), ``w = 0`` if none
    root_index: np.ndarray
    root_value: np.ndarray
    offset: np.ndarray  #: ``[x_qs, x_ref]`` to ``b`` (all rows, 2n)
    diag: np.ndarray  #: the column norms of ``A`` and the diagonal weights, (2, L)
    #: the pair moves' table (:func:`~mpcq.solvers.kernels.local_search.pair_table`), else :data:`NO_GRAM`
    G: np.ndarray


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


def check_searchable(sc: Scenario, horizon: int) -> None:
    """Refuse, in one line, what the level search cannot decode: switching terms or step limits
    (``J`` is then not the condensed quadratic), or no horizon."""
    if not sc.standard:
        raise MpcqInputError(
            f"scenario '{sc.name}' has switching terms or step limits: the level search decodes the "
            "standard class only; use decode='argmax'"
        )
    if horizon < 1:
        raise MpcqInputError("this checkpoint names no MPC horizon for the level search; retrain it")


def plan_start(
    sc: Scenario, horizon: int, warm_start: Any, grid: np.ndarray, allowed: np.ndarray
) -> np.ndarray:
    """``warm_start`` (N, m) checked, as the search's start (N·m,) float: its shape here, each entry
    one of its channel's levels (``grid`` float and ``allowed`` of :func:`channel_grid`) in one
    compiled pass, as a numpy check of N·m entries costs a third of a search; one line naming the
    first bad entry otherwise.

    >>> import mpcq
    >>> sc = mpcq.load_scenario("paper")
    >>> grid, allowed = channel_grid(sc)
    >>> plan_start(sc, 2, [[1, 0, 0, 0], [0, -1, 0, 0]], grid.astype(float), allowed).tolist()
    [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0]
    """
    m = sc.m
    raw = np.asarray(warm_start)
    if raw.shape != (horizon, m) or raw.dtype.kind not in "iuf":
        raise MpcqInputError(
            f"`warm_start` must be an ({horizon}, {m}) array of each channel's levels, got shape {raw.shape}"
        )
    start = np.ascontiguousarray(raw, dtype=float).ravel()
    bad = channel_kernels()[3](start, grid, allowed)
    if bad >= 0:
        raise MpcqInputError(
            f"`warm_start` must hold each channel's levels: step {bad // m}, channel {bad % m} is "
            f"{start[bad]:g}, not one of {list(sc.levels[bad % m])}"
        )
    return start


def search_arrays(sc: Scenario, horizon: int, pairs: bool) -> SearchArrays:
    """The compiled search's arrays for ``sc`` over ``horizon`` steps (the pair table only when
    ``pairs``: about (N·m)² floats, 3.3 MB for m = 128 at N = 5)."""
    form = least_squares_form(HorizonModel(sc, horizon))
    grid, allowed = channel_grid(sc)
    G = NO_GRAM
    if pairs:
        G = pair_table(form.At, form.root_index, form.root_value, form.norms, form.d, grid, allowed)
    diag = np.ascontiguousarray(np.vstack([form.norms, form.d]))
    return SearchArrays(form.At, form.root_index, form.root_value, np.ascontiguousarray(form.offset), diag, G)


class LevelSearchPolicy:
    """The level search on the MPC's cost from ``u = 0``: no network (the baseline above).

    Parameters
    ----------
    scenario : Scenario or str
        A scenario of the standard class (no switching terms or step limits).
    horizon : int
        The horizon of the cost searched.
    moves : str
        ``"search"`` (single-variable level changes), ``"pairs"`` (then two-variable moves) or
        ``"drops"`` (pairs, then restarts with one move dropped) (:data:`MOVES`).
    """

    kind = "search"
    has_labels = False

    def __init__(self, scenario: Scenario | str, horizon: int, moves: str = "pairs") -> None:
        sc = load_scenario(scenario)
        if moves not in MOVES:
            raise MpcqInputError(f"unknown moves '{moves}'; choose {' or '.join(MOVES)}")
        check_searchable(sc, horizon)
        self.scenario, self.horizon, self.moves = sc, int(horizon), moves
        self.description = f"level search from u = 0 ({moves}, N={self.horizon})"
        grid, self._allowed = channel_grid(sc)
        self._grid = grid.astype(float)
        # scores under which level 0 wins every channel: the heads' decoder then starts from u = 0
        self._zero = np.zeros(sc.m * len(grid))
        self._zero[int(np.flatnonzero(grid == 0)[0]) :: len(grid)] = 1.0
        self._arrays = search_arrays(sc, self.horizon, moves in PAIR_MOVES)
        L = self._arrays.At.shape[0]
        # one state's search works in these (the sequence, residual, bounds, pair work space)
        self._work = (np.zeros(L), np.zeros(self._arrays.offset.shape[0]), np.zeros(L), np.zeros(L),
                      pair_work(len(grid), L))  # fmt: skip
        self._free = np.ones(sc.m, bool)

    @property
    def warm_starts(self) -> bool:
        """Whether the closed loop seeds each search with the previous plan (``SequencePolicy``):
        for the pair moves, as a channel policy decoding by pairs."""
        return self.moves in PAIR_MOVES

    def __repr__(self) -> str:
        return f"LevelSearchPolicy({self.scenario.name!r}, N={self.horizon}, moves={self.moves!r})"

    def act_sequence_batch(self, Xqs: Any, Xref: Any = None, available: Any = None) -> np.ndarray:
        """The searched sequences (B, N, m) int8 for states (B, n); ``available`` (m,) or (B, m)
        masks the first step. Each is a local minimum of ``J`` in the search's moves, not a proven
        optimum."""
        n, m = self.scenario.n, self.scenario.m
        X = as_states(Xqs, n, "Xqs")
        Xr = np.zeros_like(X) if Xref is None else as_states(Xref, n, "Xref")
        masks = batch_masks(available, len(X), m)
        masks = np.ones((len(X), m), bool) if masks is None else np.ascontiguousarray(masks, dtype=bool)
        a = self._arrays
        out = np.zeros((len(X), a.At.shape[0]))
        scores = np.ascontiguousarray(np.broadcast_to(self._zero, (len(X), len(self._zero))))
        channel_kernels()[1](
            scores, np.ascontiguousarray(X), np.ascontiguousarray(Xr), self._grid, self._allowed, masks,
            MOVES[self.moves], a.At, a.root_index, a.root_value, a.offset, a.diag, a.G, out,
        )  # fmt: skip
        return out.astype(np.int8).reshape(len(X), self.horizon, m)

    def act_pattern_batch(
        self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any
    ) -> np.ndarray:
        """Patterns (B, m) int8 for states (B, n): the searched sequences' first steps (``general``
        keywords are accepted and unused: the standard class needs none)."""
        return self.act_sequence_batch(Xqs, Xref, available)[:, 0]

    def act_sequence(
        self, x_qs: Any, x_ref: Any = None, available: Any = None, warm_start: Any = None
    ) -> np.ndarray:
        """The searched sequence (N, m) int8 for one state pair (see :meth:`act_sequence_batch`),
        from ``warm_start`` (N, m; the first step's dropped channels at 0) as well as from u = 0
        where one is given (in closed loop the previous plan shifted by one step)."""
        start = None
        if warm_start is not None:
            start = plan_start(self.scenario, self.horizon, warm_start, self._grid, self._allowed)
        searched = self._searched(x_qs, x_ref, available, start)
        return searched.astype(np.int8).reshape(self.horizon, self.scenario.m)

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The pattern (m,) int8 for one state pair (see :meth:`act_pattern_batch`)."""
        return self._searched(x_qs, x_ref, available)[: self.scenario.m].astype(np.int8)

    def _searched(self, x_qs: Any, x_ref: Any, available: Any, start: np.ndarray | None = None) -> np.ndarray:
        """One state's searched sequence (N·m,) float from ``start`` (and from 0) or 0: the compiled
        search alone, in the policy's work arrays (the batch path's setup costs more than the search
        at these sizes)."""
        n, m = self.scenario.n, self.scenario.m
        xq = np.ascontiguousarray(as_state(x_qs, n, "x_qs"))
        xr = np.zeros(n) if x_ref is None else np.ascontiguousarray(as_state(x_ref, n, "x_ref"))
        mask = self._free
        if available is not None:
            mask = np.ascontiguousarray(available, dtype=bool)
            if mask.shape != (m,):
                raise MpcqInputError(f"available must be a bool array of shape ({m},), got {mask.shape}")
        a = self._arrays
        U, r, lo, hi, work = self._work
        U[:] = 0.0 if start is None else start
        if start is not None and available is not None:
            U[:m][~mask] = 0.0  # the first step's dropped channels
        channel_kernels()[2](
            xq, xr, a.At, a.root_index, a.root_value, a.offset, a.diag[0], a.diag[1], self._grid,
            self._allowed, mask, U, r, lo, hi, MOVES[self.moves], a.G, work,
        )  # fmt: skip
        return U.copy()
