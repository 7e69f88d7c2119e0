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
:func:`descend_pairs` goes on from there with two-variable moves (below). Two users share them:
``box-bnb`` polishes its rounded incumbents with it (ternary levels inside a node's box) and the
per-channel policies of :mod:`mpcq.learn.heads` decode their heads' pattern with it (each channel's
levels, the first step's dropped channels held at 0).

Why pairs: at long horizons the MPC's optimum is sparse (on ``overcomplete-m64`` at N = 5 about one
channel per step, the last step idle) and a single-variable local minimum is often one *exchange*
away from it: a channel in use replaced by another, or one channel's move shifted to another step.
Neither is one level change (each half alone raises ``J``). :func:`descend_pairs` prices every
move of two variables ``i, j`` exactly, ``ΔJ = Δ_i + Δ_j + 2 s_i s_j a_iᵀa_j`` with the Gram matrix
of ``A``'s columns, over the pairs where ``i`` is in use (any ``j``) or ``j`` is ``i``'s channel at
another step, and takes the best: ``O(|support|·L + L·N)`` prices per move. Three things keep that
near 10 µs a move at ``L = N·m = 320`` on the 2-core machine (measured with the same decisions on
``overcomplete-m64`` at N = 5: a search from u = 0 in 48 µs instead of 64): the gradient ``Aᵀr`` is
kept up to date from the Gram rows rather than recomputed, each in-use variable's partners are
screened by a vectorised minimum before the exact scan, and a pair of variables not in use is
priced once (from its earlier step; a partner in use prices its pairs itself).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "add_column",
    "column_dot",
    "descend",
    "descend_pairs",
    "least_squares_value",
    "offset_term",
    "pair_table",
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
    return _descend(
        At, Ci, Cv, np.empty((0, 0)), norms, d, grid, allowed, lo, hi, U, r, np.empty(0), max_passes
    )


@njit(cache=True)
def _descend(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, grad, max_passes):  # pragma: no cover
    """:func:`descend`'s passes. With an empty ``grad`` each variable's gradient entry is its column
    against ``r`` (``O(p + w)``); else ``grad`` is ``Aᵀr``, read in ``O(1)`` and kept up to date from
    the Gram rows ``pairs`` (:func:`_move`)."""
    L = At.shape[0]
    m = allowed.shape[0]
    kept = grad.shape[0] > 0
    passes = 0
    changed = True
    while changed and passes < max_passes:
        changed = False
        passes += 1
        for i in range(L):
            if lo[i] == hi[i]:
                continue
            u = U[i]
            g = grad[i] if kept else column_dot(At, Ci, Cv, i, r)
            level = _best_level(g, norms[i], d[i], u, i % m, lo[i], hi[i], grid, allowed)
            if level == u:
                continue
            if kept:
                _move(At, Ci, Cv, pairs, i, level - u, U, r, grad)
            else:
                add_column(At, Ci, Cv, i, level - u, r)
                U[i] = level
            changed = True
    return passes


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

    ``pairs`` is :func:`pair_table` (L, L + N): row ``i`` holds ``a_iᵀa_j`` for every ``j`` (the Gram
    matrix of ``At``'s rows), then for ``i``'s channel at each step ``t`` (``j = i % m + t m``), so
    the partners of a variable not in use are read from one short run of its row. ``work`` (K + 1, L)
    is work space (``K`` the grid's levels: each variable's price of each level alone, then the
    gradient ``Aᵀr``, kept up to date from the Gram rows: ``O(L)`` per change instead of ``O(L p)``
    per pass). Levels and bounds as in :func:`descend`, and its single-variable moves first; ties go
    to the first pair found (in variable order, then level order).
    """
    L = At.shape[0]
    m, K = allowed.shape
    N = L // m
    grad = work[K]
    for i in range(L):
        grad[i] = column_dot(At, Ci, Cv, i, r)
    moves = 0
    while True:
        _descend(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, grad, 64)
        if moves >= max_moves:
            return moves
        # each variable's price of each level alone (inf where not allowed): a pair adds 2 s_i s_j G_ij
        for i in range(L):
            s = grad[i]
            u = U[i]
            c = i % m
            for k in range(K):
                v = grid[k]
                if not allowed[c, k] or v == u or v < lo[i] or v > hi[i]:
                    work[k, i] = np.inf
                else:
                    step = v - u
                    work[k, i] = 2.0 * s * step + norms[i] * step * step + d[i] * (v * v - u * u)
        best, bi, bj, bsi, bsj = -1e-15, -1, -1, 0.0, 0.0
        for i in range(L):
            ui = U[i]
            c, stage = i % m, i // m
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
                        # most partners cannot beat the best: find the lowest first (vectorised), then
                        # search for it only where it might
                        low = _lowest_partner(row, U, pairs[i], coef, vj)
                        if di + low - 1e-12 * (1.0 + abs(low)) >= best:
                            continue
                        for j in range(L):
                            total = di + row[j] + coef * (vj - U[j]) * pairs[i, j]
                            if total < best and j != i:
                                best, bi, bj, bsi, bsj = total, i, j, si, vj - U[j]
                continue
            # one not in use: its channel at the later steps, also not in use (a move of the channel
            # at two steps; a partner in use, or an earlier one, has priced the pair already)
            for t in range(stage + 1, N):
                j = c + t * m
                if U[j] != 0.0:
                    continue
                gij, uj = pairs[i, L + t], U[j]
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
        _move(At, Ci, Cv, pairs, bi, bsi, U, r, grad)
        _move(At, Ci, Cv, pairs, bj, bsj, U, r, grad)
        moves += 1


@njit(cache=True, fastmath={"nnan", "nsz", "reassoc"})
def _lowest_partner(row, U, gram, coef, vj):  # pragma: no cover - compiled
    """``min_j row_j + coef (vj − U_j) gram_j``: a lower bound on the best partner's price (the
    minimum of exact terms, in any order: the flags let it vectorise; no term is NaN)."""
    low = np.inf
    for j in range(row.shape[0]):
        low = min(low, row[j] + coef * (vj - U[j]) * gram[j])
    return low


@njit(cache=True)
def _move(At, Ci, Cv, pairs, i, step, U, r, grad):  # pragma: no cover - compiled
    """``U_i += step`` with its residual and gradient (``grad_j += step a_iᵀa_j``, a Gram row)."""
    U[i] += step
    add_column(At, Ci, Cv, i, step, r)
    for j in range(U.shape[0]):
        grad[j] += step * pairs[i, j]


def pair_table(At: np.ndarray, Ci: np.ndarray, Cv: np.ndarray, m: int) -> np.ndarray:
    """The ``pairs`` argument (L, L + N) of :func:`descend_pairs` for the columns of ``A`` (``At``
    (L, p) and the root rows) of ``m`` channels: their Gram matrix, then each row's entries of its
    own channel at every step."""
    L = At.shape[0]
    G = At @ At.T
    if Ci.shape[1]:
        root = np.zeros((L, L))  # the root rows' Aᵀ (L rows of them: one per variable)
        for k in range(Ci.shape[1]):
            np.add.at(root, (np.arange(L), Ci[:, k]), Cv[:, k])
        G += root @ root.T
    rows = np.arange(L)[:, None]
    same = G[rows, rows % m + m * np.arange(L // m)[None, :]]
    return np.ascontiguousarray(np.hstack([G, same]))
