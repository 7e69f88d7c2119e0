"""Compiled decisions of :class:`~mpcq.learn.heads.ChannelPolicy`: network, per-channel argmax and the
level search of its ``decode="search"``, ``"pairs"`` and ``"drops"`` settings, in one numba call.

The network is the one compiled forward pass of :func:`mpcq.learn.forward.network`; the search is
the one level search of :func:`mpcq.solvers.kernels.local_search.descend`, minimising the MPC's own
cost over the whole sequence in the least-squares form of
:func:`mpcq.solvers.least_squares.least_squares_form`,

    J(U) = const + ‖b + AU‖² + Σ_i d_i U_i²,    b = offset @ [x_qs, x_ref],

by single-variable level changes (the best level of each variable in turn, until a pass changes
nothing), started from the heads' first pattern with the tail the caller sets (0, or in closed
loop the previous plan shifted by one step: :class:`~mpcq.loop.rollout.PlanController`). Each
change is priced in ``O(p + w)`` with the residual ``r = b + AU`` kept up to date (``p = N·n``
dense rows, 12 for ``n = 4``, ``N = 3``; ``w`` the band of a coupled ``R``'s sparse root rows, 0
for a diagonal one),
so a pass over the ``N·m`` variables costs about what one layer of the network does.
It ends in a local minimum of ``J`` (no single level change lowers it), or after
:data:`MAX_PASSES` passes, a bound that keeps the decision's time bounded. ``"pairs"`` goes on with
the two-variable moves of :func:`~mpcq.solvers.kernels.local_search.descend_pairs` (an exchange of
channels, or a channel's move shifted to another step), at most :data:`MAX_PAIR_MOVES` of them, and
runs the same search from ``u = 0`` too, keeping whichever ends at the lower ``J``. ``"drops"``
runs the pair search from the heads' start alone, then restarts it from its minimum with one move
of the first :data:`DROP_STEPS` steps held at 0 at a time, at most :data:`MAX_DROPS` restarts
(:func:`~mpcq.solvers.kernels.local_search.descend_drops`), keeping the lowest ``J``.
The kernels are compiled on a policy's first decision and cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq.common.compiled import compile_entry
from mpcq.learn.forward import network, screen_state
from mpcq.solvers.kernels.local_search import (
    descend,
    descend_drops,
    descend_pairs,
    offset_term,
    pair_work,
    residual,
    residual_value,
)

__all__ = [
    "DROP_SEARCH",
    "MAX_DROPS",
    "MAX_PAIR_MOVES",
    "MAX_PASSES",
    "NO_SEARCH",
    "OUTSIDE_FLAG",
    "PAIR_SEARCH",
    "SINGLE_SEARCH",
    "channel_kernels",
]

#: the bit the single-decision kernel sets when the state leaves the support box
OUTSIDE_FLAG = 2
#: passes of the level search at most (it stops at a local minimum, in a few passes in practice)
MAX_PASSES = 32
#: two-variable moves of the ``"pairs"`` search at most (each lowers ``J``; a handful in practice)
MAX_PAIR_MOVES = 32
#: restarts of the ``"drops"`` search at most (each a pair search; the first two steps of a
#: closed-loop decision hold two or three moves, so the bound is rarely reached)
MAX_DROPS = 4
#: the steps whose moves the ``"drops"`` search drops: the one the loop applies and the one its next
#: search starts from. On the closed-loop decisions of a trained policy on ``overcomplete-m128`` at
#: N = 5, dropping the moves of all five steps left 15 % of the decisions above the exact optimum of
#: ``J`` in 71 µs a search, of the first two 18 % in 62 µs, of the first alone 23 % in 44 µs (the
#: pair search from two starts: 25 % in 49 µs); in closed loop over five training seeds the first
#: two gave the lowest median cost of the three (``benchmarks/results/learning_at_scale.md``)
DROP_STEPS = 2
#: the ``search`` argument of the kernels: the heads' pattern alone, single-variable moves, then
#: pairs (from two starts), then pairs with restarts (from one start)
NO_SEARCH, SINGLE_SEARCH, PAIR_SEARCH, DROP_SEARCH = 0, 1, 2, 3


@njit(cache=True)
def _argmax_levels(scores, grid, allowed, mask, U):
    """``U[:m]`` = each channel's best allowed level (0 where ``mask`` drops it); the rest of ``U``
    is left as the caller set it (the search's start beyond the first step: 0, or a warm start)."""
    m, G = allowed.shape
    for c in range(m):
        U[c] = 0.0
        if not mask[c]:
            continue
        best, arg = -np.inf, -1
        for g in range(G):
            # strict: the first maximum, as np.argmax
            if allowed[c, g] and (arg < 0 or scores[c * G + g] > best):
                best, arg = scores[c * G + g], g
        U[c] = grid[arg]


@njit(cache=True)
def _search(
    xq, xr, At, Ci, Cv, offset, norms, d, grid, allowed, mask, U, r, lo, hi, search, pairs, work
):  # pragma: no cover
    """The level search on ``J`` from ``U`` (in place; :func:`~mpcq.solvers.kernels.local_search.descend`,
    then :func:`~mpcq.solvers.kernels.local_search.descend_pairs` when ``search`` is
    :data:`PAIR_SEARCH`, with ``pairs`` its pair table and ``work`` its work space, from ``U`` and
    from ``u = 0``, keeping the lower; :func:`~mpcq.solvers.kernels.local_search.descend_drops` from
    ``U`` when it is :data:`DROP_SEARCH`): each variable over its channel's levels, the first
    step's channels that ``mask`` drops held at 0."""
    m = allowed.shape[0]
    for i in range(U.shape[0]):
        held = i < m and not mask[i]
        lo[i] = 0.0 if held else -np.inf
        hi[i] = 0.0 if held else np.inf
    offset_term(offset, xq, xr, r)
    residual(At, Ci, Cv, r, U, r)
    if search == SINGLE_SEARCH:
        descend(At, Ci, Cv, norms, d, grid, allowed, lo, hi, U, r, MAX_PASSES)
        return
    if search == DROP_SEARCH:
        descend_drops(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, MAX_PAIR_MOVES,
                      MAX_DROPS, DROP_STEPS * m)  # fmt: skip
        return
    # whether the start is u = 0 (then a second search from there would repeat the first)
    from_zero = True
    for i in range(U.shape[0]):
        from_zero = from_zero and U[i] == 0.0
    descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, MAX_PAIR_MOVES)
    if from_zero:
        return
    # the same search from u = 0 as well: pair minima from different starts differ, and the heads'
    # start is kept only where it ends lower (benchmarks/results/learning_at_scale.md)
    V = np.zeros(U.shape[0])
    s = np.empty(r.shape[0])
    offset_term(offset, xq, xr, s)
    descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, V, s, work, MAX_PAIR_MOVES)
    if residual_value(s, d, V) < residual_value(r, d, U) - 1e-15:
        U[:] = V
        r[:] = s


def _decide(xq, xr, first, plain, layers, dims, box, grid, allowed, mask, search, At, Ci, Cv,
            offset, diag, U, r, lo, hi, pairs, work):  # fmt: skip
    """One decision into ``U`` (N·m,): the heads' first pattern (the rest of ``U`` as the caller set
    it), then the level search that ``search`` names (:data:`NO_SEARCH`, :data:`SINGLE_SEARCH` or
    :data:`PAIR_SEARCH`); returns -1 for a non-finite input, else :data:`OUTSIDE_FLAG` when the state
    leaves the support box (``box``: the linear features' matrix (2n rows), their low and high rows).
    ``first``, ``plain`` (no quantised features: 2n zero rows), ``layers`` and ``dims`` are the
    network of :func:`mpcq.learn.forward.network`."""
    screen = screen_state(xq, xr, box)
    if screen < 0:
        return -1
    flag = OUTSIDE_FLAG if screen else 0
    scores = network(xq, xr, first, plain, layers, dims)
    _argmax_levels(scores, grid, allowed, mask, U)
    if search != NO_SEARCH:
        _search(xq, xr, At, Ci, Cv, offset, diag[0], diag[1], grid, allowed, mask, U, r, lo, hi,
                search, pairs, work)  # fmt: skip
    return flag


@njit(cache=True)
def _decode_batch(scores, Xq, Xr, grid, allowed, masks, search, At, Ci, Cv, offset, diag, pairs,
                  out):  # fmt: skip
    """:func:`_decide`'s decoding for precomputed scores (B, m·G): sequences into ``out`` (B, N·m),
    each started from its row's tail as given (beyond the first step)."""
    r = np.zeros(offset.shape[0])
    lo, hi = np.zeros(At.shape[0]), np.zeros(At.shape[0])
    work = pair_work(allowed.shape[1], At.shape[0])
    for b in range(scores.shape[0]):
        _argmax_levels(scores[b], grid, allowed, masks[b], out[b])
        if search != NO_SEARCH:
            _search(Xq[b], Xr[b], At, Ci, Cv, offset, diag[0], diag[1], grid, allowed, masks[b],
                    out[b], r, lo, hi, search, pairs, work)  # fmt: skip


def _off_levels(U, grid, allowed):  # pragma: no cover - compiled
    """The first entry of ``U`` (N·m,) that is not one of its channel's levels (``grid[g]`` where
    ``allowed[c, g]``), else -1."""
    m, G = allowed.shape
    for t in range(U.shape[0] // m):  # step by step: no integer division per entry
        for c in range(m):
            i = t * m + c
            found = False
            for g in range(G):
                if allowed[c, g] and U[i] == grid[g]:
                    found = True
                    break
            if not found:
                return i
    return -1


_SIG_DECIDE = (
    "int64(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[:, :, ::1], int64[::1], "
    "float64[:, ::1], float64[::1], boolean[:, ::1], boolean[::1], int64, float64[:, ::1], "
    "int64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], "
    "float64[::1], float64[::1], float64[:, ::1], float64[:, ::1])"
)
_SIG_SEARCH = (
    "void(float64[::1], float64[::1], float64[:, ::1], int64[:, ::1], float64[:, ::1], float64[:, ::1], "
    "float64[::1], float64[::1], float64[::1], boolean[:, ::1], boolean[::1], float64[::1], float64[::1], "
    "float64[::1], float64[::1], int64, float64[:, ::1], float64[:, ::1])"
)
_KERNELS: list = []


def channel_kernels() -> tuple:
    """``(decide, decode_batch, search, off_levels)``, compiled on first use: one decision
    (:func:`_decide`), a batch's decoding of precomputed scores, one state's level search alone
    (:func:`_search`, for :class:`~mpcq.learn.level_search.LevelSearchPolicy`), and the check of a
    warm start's levels (:func:`_off_levels`). All but ``decode_batch`` have one fixed signature and
    are called through their entry points (:func:`mpcq.common.compiled.compile_entry`)."""
    if not _KERNELS:
        _KERNELS.extend(
            [
                compile_entry(_decide, _SIG_DECIDE),
                _decode_batch,
                compile_entry(_search.py_func, _SIG_SEARCH),
                compile_entry(_off_levels, "int64(float64[::1], float64[::1], boolean[:, ::1])"),
            ]
        )
    return tuple(_KERNELS)
