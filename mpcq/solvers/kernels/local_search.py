"""The single-variable level search on the least-squares form of the MPC cost (compiled).

With :func:`~mpcq.solvers.least_squares.least_squares_form`,

    J(U) = e_0ᵀQe_0 + ‖r‖² + Σ_i d_i U_i²,    r = b + AU,   b = offset @ [x_qs, x_ref],

where ``A``'s rows are the ``p`` dense rows of the weighted errors (``At``, (L, p)) and, for a
coupled ``R``, the sparse rows of its coupled part's root ``C`` below them (``Ci``, ``Cv`` (L, w):
column ``i``'s nonzeros in ``C``, their rows counted from ``p``, and their values, zero-padded;
``w = 0`` for a diagonal ``R``). :func:`column_dot` and :func:`add_column` are the two operations every kernel
here and in ``box-bnb`` needs of a column, ``O(p + w)`` each.

:func:`descend` changes one variable at a time to its best level (each change priced exactly in
``O(p + w)`` with the residual ``r`` kept up to date), pass after pass, until a pass changes nothing:
a local minimum of ``J`` (no single level change lowers it), or ``max_passes``.
:func:`descend_pairs` goes on from there with two-variable moves (below), and :func:`descend_drops`
restarts that search from its minimum with one move held at 0 (last below). Two users share them:
``box-bnb`` polishes its rounded incumbents with it (ternary levels inside a node's box) and the
per-channel policies of :mod:`mpcq.learn.heads` decode their heads' pattern with it (each channel's
levels, the first step's dropped channels held at 0).

Why pairs: at long horizons the MPC's optimum is sparse (on ``overcomplete-m64`` at N = 5 about one
channel per step, the last step idle) and a single-variable local minimum is often one *exchange*
away from it: a channel in use replaced by another, or one channel's move shifted to another step.
Neither is one level change (each half alone raises ``J``). :func:`descend_pairs` prices every
move of two variables ``i, j`` exactly, ``ΔJ = Δ_i + Δ_j + 2 s_i s_j a_iᵀa_j`` with the Gram matrix
of ``A``'s columns, over the pairs where ``i`` is in use (any ``j``) or ``j`` is ``i``'s channel at
another step, and takes the best: ``O(|support|·L + L·N)`` prices per move. What keeps that fast
at ``L = N·m = 640`` (``overcomplete-m128`` at N = 5; measured on the closed-loop decisions of a
trained policy, the same moves and results before and after each):

* the gradient ``Aᵀr`` is kept up to date from the Gram rows rather than recomputed, and formed at
  the start from ``Aᵀ``'s rows (the same sums in the same order, for all columns at once);
* each variable's single-level test is skipped while its gradient entry stays inside its *screen*
  (:func:`_screen`: each level's change of ``J`` is linear in the entry, so the entries where no
  level lowers it are an interval, computed when the variable moves): a pass that changes little
  costs a comparison per variable;
* an in-use variable's partners are first counted, vectorised, against the price that would beat
  the best so far (a count vectorises where a minimum does not), and scanned only where one might;
  a pair of variables not in use is bounded by their lowest single prices and ``|G_ij|`` before it
  is priced (all such bounds at once, vectorised, :func:`_idle_pairs`), and priced once (from its
  earlier step; a partner in use prices its pairs itself);
* the single prices are formed level by level over each step's variables (:func:`_price_table`,
  with the level flags transposed so that the loop reads them in order: it then vectorises);
* the screens a search starts from are read from a table of every variable's screen at every level
  (:func:`pair_table`'s last rows; the rows of the level nearest 0 copied whole, the few variables
  elsewhere looked up, :func:`_start_screens`) instead of computed one by one: 5.6 -> 1.6 µs of
  each search's set-up on ``overcomplete-m128`` at N = 5 (a selection level by level took 3.4:
  those loops did not vectorise);
* the scan's channel and step of a variable (an integer division each) are computed only for the
  idle variables whose pairs it prices.

Together: the search from a trained policy's start on ``overcomplete-m128`` at N = 5 in 55 µs
instead of 117, from u = 0 in 44 instead of 105 (``overcomplete-m64``: 37 and 25 instead of 73 and
50), on the 2-core AMD machine, before the screen table; with it, on the Intel one of 12-18, 23 and
28 µs instead of 28 and 34. What is left is mostly the set-up (the gradient 2.1 µs, the screens
1.6) and one or two pair scans of about 5 µs each: on a planning policy's closed-loop decisions
the single moves take a median of two passes from its start and four from u = 0.

Why restarts: on the closed-loop decisions of a trained policy on ``overcomplete(48, seed=1,
coupling=0.05)`` at N = 5, 29 % of the pair search's ends were above the exact optimum of ``J``,
and every one of them differed from it in three or more entries, mostly four: two exchanges, each
raising ``J`` alone, so that no pair move leads from one to the other. :func:`descend_drops` holds
one move of the minimum at 0 (the first exchange forced) and runs the pair search from there (which
then finds the second), for each move in use in the first steps, keeping the lowest end. A restart
reuses the minimum's gradient and screens (one Gram row and one screen change) and costs about one
pair search (20–25 µs on ``overcomplete-m128`` at N = 5, mostly its two or three pair scans):
restarts from the better end of the pair search's two starts, of the moves of all five steps,
halved the share above the optimum there (25 -> 13 %), on ``overcomplete-m64`` (21 -> 10 %) and on
the m = 48 member (29 -> 16 %). The policies' decode restarts the search from the heads' start
alone, and only for the first two steps' moves (:data:`mpcq.learn.heads_kernel.DROP_STEPS`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "add_column",
    "column_dot",
    "descend",
    "descend_drops",
    "descend_pairs",
    "least_squares_value",
    "offset_term",
    "pair_table",
    "pair_work",
    "residual",
    "residual_value",
]


@njit(cache=True)
def offset_term(offset, xq, xr, b):  # pragma: no cover - compiled
    """``b = offset @ [x_qs, x_ref]``: the residual of the zero sequence."""
    n = xq.shape[0]
    for a in range(b.shape[0]):
        s = 0.0
        for i in range(n):
            s += offset[a, i] * xq[i] + offset[a, n + i] * xr[i]
        b[a] = s


@njit(cache=True)
def column_dot(At, Ci, Cv, i, r):  # pragma: no cover - compiled
    """``a_iᵀr``: column ``i`` of ``A`` (its dense rows, then its sparse root rows) against ``r``."""
    p = At.shape[1]
    g = 0.0
    for a in range(p):
        g += At[i, a] * r[a]
    for k in range(Ci.shape[1]):
        g += Cv[i, k] * r[p + Ci[i, k]]
    return g


@njit(cache=True)
def add_column(At, Ci, Cv, i, step, r):  # pragma: no cover - compiled
    """``r += step · a_i``: the residual after variable ``i`` moves by ``step``."""
    p = At.shape[1]
    for a in range(p):
        r[a] += At[i, a] * step
    for k in range(Ci.shape[1]):
        r[p + Ci[i, k]] += Cv[i, k] * step


@njit(cache=True)
def residual(At, Ci, Cv, b, U, r):  # pragma: no cover - compiled
    """``r = b + A U`` (``At`` is the dense rows' ``Aᵀ``, (L, p); ``r`` and ``b`` hold the root rows
    too); zero entries of ``U`` are skipped."""
    for a in range(r.shape[0]):
        r[a] = b[a]
    for i in range(At.shape[0]):
        if U[i] != 0.0:
            add_column(At, Ci, Cv, i, U[i], r)


@njit(cache=True)
def _best_level(g, nrm, di, u, c, low, high, grid, allowed):  # pragma: no cover - compiled
    """The level of one variable (channel ``c``, now at ``u``, gradient entry ``g``) that lowers ``J``
    most by more than 1e-15, else ``u``; the first of equally good levels, in grid order, wins."""
    best, level = 0.0, u
    for k in range(grid.shape[0]):
        v = grid[k]
        if not allowed[c, k] or v == u or v < low or v > high:
            continue
        step = v - u
        # J(U + step e_i) - J(U), exactly
        change = 2.0 * g * step + nrm * step * step + di * (v * v - u * u)
        if change < best - 1e-15:
            best, level = change, v
    return level


@njit(cache=True)
def descend(At, Ci, Cv, norms, d, grid, allowed, lo, hi, U, r, max_passes):  # pragma: no cover
    """Single-variable level changes on ``U`` (L,) in place, ``r`` its residual; returns the passes.

    Variable ``i`` takes the levels ``grid[k]`` that ``allowed[i % m, k]`` permits (``m`` the rows
    of ``allowed``) within ``[lo[i], hi[i]]``; a change is taken when it lowers ``J`` by more than
    1e-15 (the first of equally good levels, in grid order, wins).
    """
    none = np.empty((0, 0))
    return _descend(At, Ci, Cv, none, norms, d, grid, allowed, lo, hi, U, r, none, max_passes)


@njit(cache=True)
def _descend(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_passes):  # pragma: no cover
    """:func:`descend`'s passes. With an empty ``work`` each variable's gradient entry is its column
    against ``r`` (``O(p + w)``). With :func:`descend_pairs`' ``work`` it is read from its gradient
    row, kept up to date from the Gram rows ``pairs`` (:func:`_move`), and the variable's exact test
    (:func:`_best_level`) is skipped where the entry lies inside its screen (:func:`_screen`): the
    same changes, in the same order."""
    L = At.shape[0]
    m, K = allowed.shape
    screened = work.shape[0] > 0
    grad = below = above = np.empty(0)
    if screened:
        grad, below, above = work[K], work[K + 3], work[K + 4]
    passes = 0
    changed = True
    while changed and passes < max_passes:
        changed = False
        passes += 1
        for i in range(L):
            if screened:
                g = grad[i]
                if below[i] <= g and g <= above[i]:  # no level of it lowers J (held ones included)
                    continue
            else:
                if lo[i] == hi[i]:
                    continue
                g = column_dot(At, Ci, Cv, i, r)
            u = U[i]
            level = _best_level(g, norms[i], d[i], u, i % m, lo[i], hi[i], grid, allowed)
            if level == u:
                continue
            if screened:
                _move(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, i, level - u, U, r, work)
            else:
                add_column(At, Ci, Cv, i, level - u, r)
                U[i] = level
            changed = True
    return passes


@njit(cache=True)
def _price_table(grad, norms, d, grid, levels, lo, hi, U, work):  # pragma: no cover - compiled
    """``work``'s rows ``0..K-1``: each variable's change of ``J`` at each level alone
    (:func:`_best_level`'s arithmetic, inf where not allowed), and row ``K + 1`` the lowest of them;
    level by level, step by step (``levels`` (K, m): ``allowed`` transposed, so that a step's
    channels read their level's flags in order: the loop vectorises; 1.55 -> 1.04 µs on a random
    instance of ``overcomplete-m128``'s size at N = 5)."""
    K, m = levels.shape
    L = U.shape[0]
    low = work[K + 1]
    for i in range(L):
        low[i] = np.inf
    for k in range(K):
        v, level, row = grid[k], levels[k], work[k]
        for t in range(L // m):
            for c in range(m):
                i = t * m + c
                u = U[i]
                step = v - u
                price = 2.0 * grad[i] * step + norms[i] * step * step + d[i] * (v * v - u * u)
                ok = level[c] & (v != u) & (v >= lo[i]) & (v <= hi[i])
                price = price if ok else np.inf
                row[i] = price
                lowest = low[i]
                low[i] = price if price < lowest else lowest


@njit(cache=True)
def _idle_pairs(low_i, low_j, reach_i, reach_j, gram, U_i, U_j, flag):  # pragma: no cover - compiled
    """``flag`` set where an idle variable and its channel's idle variable at a later step might
    form a pair that lowers ``J``: the bound of :func:`descend_pairs` below -1e-15 (vectorised: one
    store per element, no short-circuit)."""
    for c in range(flag.shape[0]):
        bound = low_i[c] + low_j[c] - 2.0 * abs(gram[c]) * reach_i[c] * reach_j[c]
        might = (U_i[c] == 0.0) & (U_j[c] == 0.0) & (bound - 1e-12 * (1.0 + abs(bound)) < -1e-15)
        flag[c] = 1.0 if might else flag[c]


@njit(cache=True)
def _screen(norms, d, grid, allowed, lo, hi, U, i, work):  # pragma: no cover - compiled
    """Variable ``i``'s screen (``work``'s rows ``K + 3``, ``K + 4``): an interval of its gradient
    entry ``g`` inside which none of its levels lowers ``J`` by more than 1e-15; and its largest step
    to another allowed level (row ``K + 2``). Each level's change ``2 g s + n s² + d (v² − u²)`` is
    linear in ``g``, so the levels that do not lower ``J`` hold on an interval; it is taken narrower
    by a relative 1e-9, so that the rounding of the exact test cannot differ from it (held
    variables, and ones with no other level: the whole line)."""
    K = grid.shape[0]
    u, c = U[i], i % allowed.shape[0]
    below, above, furthest = -np.inf, np.inf, 0.0
    if lo[i] != hi[i]:
        for k in range(K):
            v = grid[k]
            if not allowed[c, k] or v == u or v < lo[i] or v > hi[i]:
                continue
            step = v - u
            quadratic, effort = norms[i] * step * step, d[i] * (v * v - u * u)
            per = 0.5 / step
            edge = (-1e-15 - quadratic - effort) * per  # the change is -1e-15 there
            slack = 1e-9 * (1.0 + abs(edge) + (quadratic + abs(effort)) * abs(per))
            if step > 0.0:
                below = max(below, edge + slack)
            else:
                above = min(above, edge - slack)
            furthest = max(furthest, abs(step))
    work[K + 2, i], work[K + 3, i], work[K + 4, i] = furthest, below, above


@njit(cache=True)
def _start_screens(pairs, norms, d, grid, allowed, lo, hi, U, work):  # pragma: no cover - compiled
    """Every variable's :func:`_screen` at the search's start, read from :func:`pair_table`'s screens
    where the variable is unbounded at one of its channel's levels (the same numbers: the table is
    :func:`_screen`'s), computed for the rest (held variables, other bounds). A start is mostly at
    the level nearest 0: that level's rows are copied whole (vectorised), and only the variables
    elsewhere, found by a vectorised count, are looked up one by one."""
    K = grid.shape[0]
    base = pairs.shape[0] - 3 * K
    usual = 0
    for k in range(K):
        if abs(grid[k]) < abs(grid[usual]):
            usual = k
    v = grid[usual]
    for q in range(3):
        _copy_row(pairs[base + 3 * usual + q], work[K + 2 + q])
    if _elsewhere(v, U, lo, hi, work[K + 3]) == 0:
        return
    for i in range(U.shape[0]):
        free = lo[i] == -np.inf and hi[i] == np.inf
        if free and U[i] == v and work[K + 3, i] == work[K + 3, i]:
            continue
        k = _level_index(grid, U[i]) if free else -1
        if k >= 0 and allowed[i % allowed.shape[0], k]:
            for q in range(3):
                work[K + 2 + q, i] = pairs[base + 3 * k + q, i]
        else:
            _screen(norms, d, grid, allowed, lo, hi, U, i, work)


@njit(cache=True)
def _copy_row(source, target):  # pragma: no cover - compiled
    """``target[:] = source``, row by row (the 2-D slice assignment measured 0.4 µs slower)."""
    for i in range(source.shape[0]):
        target[i] = source[i]


@njit(cache=True)
def _elsewhere(v, U, lo, hi, below):  # pragma: no cover - compiled
    """How many variables the copied rows of level ``v`` do not screen: not at ``v``, bounded, or
    at a level their channel does not allow (a NaN in the table) (vectorised: a count)."""
    count = 0
    for i in range(U.shape[0]):
        b = below[i]
        count += (U[i] != v) | (lo[i] != -np.inf) | (hi[i] != np.inf) | (b != b)
    return count


@njit(cache=True)
def _level_index(grid, u):  # pragma: no cover - compiled
    """The index of level ``u`` in ``grid``, else -1."""
    for k in range(grid.shape[0]):
        if grid[k] == u:
            return k
    return -1


@njit(cache=True)
def _screen_table(norms, d, grid, allowed, out):  # pragma: no cover - compiled
    """:func:`pair_table`'s last ``3 K`` rows (``out``): for each level ``k``, every unbounded
    variable's :func:`_screen` at ``grid[k]`` (its largest step, then the interval's two ends; NaN where
    its channel does not allow the level)."""
    L, K = out.shape[1], grid.shape[0]
    lo, hi = np.full(L, -np.inf), np.full(L, np.inf)
    work = np.zeros((K + 5, L))
    out[:] = np.nan
    for k in range(K):
        U = np.full(L, grid[k])
        for i in range(L):
            if allowed[i % allowed.shape[0], k]:
                _screen(norms, d, grid, allowed, lo, hi, U, i, work)
                for row in range(3):
                    out[3 * k + row, i] = work[K + 2 + row, i]


@njit(cache=True)
def least_squares_value(At, Ci, Cv, offset, d, xq, xr, U):  # pragma: no cover - compiled
    """``‖b + AU‖² + Σ_i d_i U_i²`` for one sequence ``U`` (N·m,) (``J`` less ``e_0ᵀQe_0``)."""
    r = np.empty(offset.shape[0])
    offset_term(offset, xq, xr, r)
    residual(At, Ci, Cv, r, U, r)
    return residual_value(r, d, U)


@njit(cache=True)
def residual_value(r, d, U):  # pragma: no cover - compiled
    """``‖r‖² + Σ_i d_i U_i²`` for a sequence ``U`` and its residual ``r``: :func:`least_squares_value`
    without recomputing ``r``."""
    total = 0.0
    for a in range(r.shape[0]):
        total += r[a] * r[a]
    for i in range(U.shape[0]):
        total += d[i] * U[i] * U[i]
    return total


@njit(cache=True)
def descend_pairs(
    At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_moves
):  # pragma: no cover - compiled
    """:func:`descend`, then the best two-variable move (see the module docs), in turn, until neither
    lowers ``J`` by more than 1e-15 or ``max_moves`` pair moves were made; returns the pair moves.

    ``pairs`` is :func:`pair_table` (L + N + p + 3K, L) of the same ``norms``, ``d``, ``grid`` and
    ``allowed``: row ``i`` holds ``a_iᵀa_j`` for every ``j`` (the Gram matrix of ``At``'s rows), row
    ``L + t`` each variable's entry with its channel at step ``t`` (``j = i % m + t m``), then ``At``
    transposed, then the screens of unbounded variables at each level. ``work`` (K + 6, L,
    :func:`pair_work`) is work space (``K`` the grid's levels: each variable's price of each level
    alone, then the gradient ``Aᵀr``, kept up to date from the Gram rows: ``O(L)`` per change
    instead of ``O(L p)`` per pass; each variable's lowest price alone and its largest step; its
    screen, :func:`_screen`; whether an idle pair might start from it). Levels and bounds as in
    :func:`descend`, and its single-variable moves first; ties go to the first pair found (in
    variable order, then level order).
    """
    _start_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work)
    return _pair_moves(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_moves)


@njit(cache=True)
def _start_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work):  # pragma: no cover
    """:func:`descend_pairs`' set-up: ``work``'s gradient row (``Aᵀr``) and every variable's screen."""
    L, p = At.shape
    m, K = allowed.shape
    N = L // m
    # the gradient Aᵀr: column_dot's sums, in its order, for all columns at once from Aᵀ's rows
    grad, columns = work[K], pairs[L + N :]
    for i in range(L):
        grad[i] = 0.0
    for a in range(p):
        ra = r[a]
        for i in range(L):
            grad[i] += columns[a, i] * ra
    for k in range(Ci.shape[1]):
        for i in range(L):
            grad[i] += Cv[i, k] * r[p + Ci[i, k]]
    _start_screens(pairs, norms, d, grid, allowed, lo, hi, U, work)


@njit(cache=True)
def _pair_moves(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_moves):  # noqa: E501  # pragma: no cover
    """:func:`descend_pairs` after its set-up (``work``'s gradient and screens those of ``U``)."""
    L = At.shape[0]
    m, K = allowed.shape
    N = L // m
    grad = work[K]
    levels = np.ascontiguousarray(allowed.T)
    moves = 0
    while True:
        _descend(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, 64)
        if moves >= max_moves:
            return moves
        # each variable's price of each level alone (inf where not allowed): a pair adds 2 s_i s_j G_ij;
        # and for a variable not in use the lowest of them and its largest step, which bound its
        # pairs with another variable not in use from below
        low, reach, candidate = work[K + 1], work[K + 2], work[K + 5]
        _price_table(grad, norms, d, grid, levels, lo, hi, U, work)
        # the idle variables with an idle partner at a later step whose pair might lower J (each
        # bounded as below, against the best there can be: -1e-15), all at once (vectorised)
        for i in range(L):
            candidate[i] = 0.0
        for t in range(N):
            a, b = t * m, t * m + m
            for later in range(t + 1, N):
                e, f = later * m, later * m + m
                _idle_pairs(low[a:b], low[e:f], reach[a:b], reach[e:f], pairs[L + later, a:b], U[a:b], U[e:f],
                            candidate[a:b])  # fmt: skip
        best, bi, bj, bsi, bsj = -1e-15, -1, -1, 0.0, 0.0
        for i in range(L):
            ui = U[i]
            if ui != 0.0:  # a variable in use: every partner (an exchange of channels)
                for ki in range(K):
                    di = work[ki, i]
                    if di == np.inf:
                        continue
                    si = grid[ki] - ui
                    coef = 2.0 * si
                    for kj in range(K):
                        row = work[kj]
                        vj = grid[kj]
                        # most partners cannot beat the best: count those that might first
                        # (vectorised), and search only where one might
                        beat = best - di
                        if _partners_below(row, U, pairs[i], coef, vj, beat + 1e-12 * (1.0 + abs(beat))) == 0:
                            continue
                        for j in range(L):
                            total = di + row[j] + coef * (vj - U[j]) * pairs[i, j]
                            if total < best and j != i:
                                best, bi, bj, bsi, bsj = total, i, j, si, vj - U[j]
                continue
            # one not in use: its channel at the later steps, also not in use (a move of the channel
            # at two steps; a partner in use, or an earlier one, has priced the pair already); most
            # such pairs cannot beat the best: |2 s_i s_j G_ij| <= 2 |G_ij| reach_i reach_j
            if candidate[i] == 0.0 or low[i] == np.inf:
                continue
            c, stage = i % m, i // m  # here only: dividing for every variable cost 0.4 of a 5 µs scan
            for t in range(stage + 1, N):
                j = c + t * m
                if U[j] != 0.0:
                    continue
                gij = pairs[L + t, i]
                bound = low[i] + low[j] - 2.0 * abs(gij) * reach[i] * reach[j]
                if bound - 1e-12 * (1.0 + abs(bound)) >= best:
                    continue
                uj = U[j]
                for ki in range(K):
                    di = work[ki, i]
                    if di == np.inf:
                        continue
                    coef = 2.0 * (grid[ki] - ui) * gij
                    for kj in range(K):
                        dj = work[kj, j]
                        if dj == np.inf:
                            continue
                        total = di + dj + coef * (grid[kj] - uj)
                        if total < best:
                            best, bi, bj, bsi, bsj = total, i, j, grid[ki] - ui, grid[kj] - uj
        if bi < 0:
            return moves
        _move(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, bi, bsi, U, r, work)
        _move(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, bj, bsj, U, r, work)
        moves += 1


@njit(cache=True)
def descend_drops(
    At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_moves, max_drops, dropped
):  # pragma: no cover - compiled
    """:func:`descend_pairs`, then restarts from its minimum: each of the first ``dropped`` variables
    in use held at 0 in turn and the pair search run again from there, its minimum kept where it is
    lower (then searched once more with the variable free), at most ``max_drops`` restarts; returns
    the restarts made.

    Why: a pair minimum that is not the optimum is mostly two exchanges away from it, each raising
    ``J`` alone (see the module docs); holding one move at 0 forces the first exchange, and the pair
    search then finds the second. Variables held (``lo == hi``) or bounded away from 0 are not
    dropped. Arguments as :func:`descend_pairs` (``U`` and ``r`` in place)."""
    descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, work, max_moves)
    L, K = U.shape[0], grid.shape[0]
    best = residual_value(r, d, U)
    V, s = np.empty(L), np.empty(r.shape[0])
    # the minimum's gradient and screens (work's rows K, K + 2 .. K + 4): each restart starts from
    # them less one variable's move (a Gram row and one screen) instead of a set-up of its own
    kept = work[K : K + 5].copy()
    drops = 0
    for i in range(min(dropped, L)):
        low, high = lo[i], hi[i]
        if U[i] == 0.0 or low == high or low > 0.0 or high < 0.0:
            continue
        if drops == max_drops:
            break
        V[:] = U
        s[:] = r
        for row in (0, 2, 3, 4):
            _copy_row(kept[row], work[K + row])
        lo[i], hi[i] = 0.0, 0.0
        _move(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, i, -U[i], V, s, work)
        _pair_moves(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, V, s, work, max_moves)
        lo[i], hi[i] = low, high
        drops += 1
        if residual_value(s, d, V) < best - 1e-15:
            descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, V, s, work, max_moves)
            U[:] = V
            r[:] = s
            best = residual_value(r, d, U)
            kept[:] = work[K : K + 5]
    return drops


@njit(cache=True, fastmath={"nnan", "nsz", "reassoc"})
def _partners_below(row, U, gram, coef, vj, threshold):  # pragma: no cover - compiled
    """How many ``j`` have ``row_j + coef (vj − U_j) gram_j`` below ``threshold``: whether a partner
    might beat the best (the terms in any order: the flags let it vectorise, as a minimum does not;
    no term is NaN)."""
    count = 0
    for j in range(row.shape[0]):
        count += row[j] + coef * (vj - U[j]) * gram[j] < threshold
    return count


@njit(cache=True)
def _move(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, i, step, U, r, work):  # noqa: E501  # pragma: no cover
    """``U_i += step`` with its residual, the gradient (``work``'s row ``K``: ``grad_j += step
    a_iᵀa_j``, a Gram row) and the variable's screen."""
    U[i] += step
    add_column(At, Ci, Cv, i, step, r)
    grad = work[grid.shape[0]]
    for j in range(U.shape[0]):
        grad[j] += step * pairs[i, j]
    _screen(norms, d, grid, allowed, lo, hi, U, i, work)


def pair_table(
    At: np.ndarray, Ci: np.ndarray, Cv: np.ndarray, norms: np.ndarray, d: np.ndarray, grid: np.ndarray,
    allowed: np.ndarray,
) -> np.ndarray:
    """The ``pairs`` argument (L + N + p + 3K, L) of :func:`descend_pairs` for the columns of ``A``
    (``At`` (L, p) and the root rows) of ``m`` channels (``allowed``'s rows): their Gram matrix;
    ``N`` rows of each variable's entry with its own channel at step ``t`` (row ``L + t``,
    contiguous over the variables: the scan of pairs not in use reads it in order instead of one
    entry per Gram row); ``Aᵀ``'s ``p`` dense rows as rows (``At`` transposed: the gradient of all
    columns at once); then each unbounded variable's screen at each of the ``K`` levels
    (:func:`_screen`, three rows per level: a search's start reads them instead of computing one
    per variable, a third of its set-up on ``overcomplete-m128`` at N = 5)."""
    L, m, K = At.shape[0], allowed.shape[0], grid.shape[0]
    G = At @ At.T
    if Ci.shape[1]:
        root = np.zeros((L, L))  # the root rows' Aᵀ (L rows of them: one per variable)
        for k in range(Ci.shape[1]):
            np.add.at(root, (np.arange(L), Ci[:, k]), Cv[:, k])
        G += root @ root.T
    rows = np.arange(L)[:, None]
    same = G[rows, rows % m + m * np.arange(L // m)[None, :]]
    screens = np.zeros((3 * K, L))
    _screen_table(
        np.ascontiguousarray(norms, dtype=float), np.ascontiguousarray(d, dtype=float),
        np.ascontiguousarray(grid, dtype=float), np.ascontiguousarray(allowed, dtype=bool), screens,
    )  # fmt: skip
    return np.ascontiguousarray(np.vstack([G, same.T, At.T, screens]))


@njit(cache=True)
def pair_work(levels: int, variables: int) -> np.ndarray:  # pragma: no cover - compiled
    """The ``work`` argument of :func:`descend_pairs` for ``levels`` grid levels and ``variables``
    (``N·m``) variables (compiled: the batch decoders allocate it too)."""
    return np.zeros((levels + 6, variables))
