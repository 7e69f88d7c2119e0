"""The single-variable level search on the least-squares form of the MPC cost (compiled).

With :func:`~mpcq.solvers.least_squares.least_squares_form`,

    J(U) = e_0ᵀQe_0 + ‖r‖² + Σ_i d_i U_i²,    r = b + AU,   b = offset @ [x_qs, x_ref],

:func:`descend` changes one variable at a time to its best level (each change priced exactly in
``O(p)`` with the residual ``r`` kept up to date), pass after pass, until a pass changes nothing:
a local minimum of ``J`` (no single level change lowers it), or ``max_passes``. Two users share it:
``box-bnb`` polishes its rounded incumbents with it (ternary levels inside a node's box) and the
per-channel policies of :mod:`mpcq.learn.heads` decode their heads' pattern with it (each channel's
levels, the first step's dropped channels held at 0).
"""

from __future__ import annotations

from numba import njit

__all__ = ["descend", "least_squares_value", "offset_term", "residual"]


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
def residual(At, b, U, r):  # pragma: no cover - compiled
    """``r = b + A U`` (``At`` is ``Aᵀ``, (L, p)); zero entries of ``U`` are skipped."""
    L, p = At.shape
    for a in range(p):
        r[a] = b[a]
    for i in range(L):
        if U[i] != 0.0:
            for a in range(p):
                r[a] += At[i, a] * U[i]


@njit(cache=True)
def descend(At, norms, d, grid, allowed, lo, hi, U, r, max_passes):  # pragma: no cover - compiled
    """Single-variable level changes on ``U`` (L,) in place, ``r`` its residual; returns the passes.

    Variable ``i`` takes the levels ``grid[k]`` that ``allowed[i % m, k]`` permits (``m`` the rows
    of ``allowed``) within ``[lo[i], hi[i]]``; a change is taken when it lowers ``J`` by more than
    1e-15 (the first of equally good levels, in grid order, wins).
    """
    L, p = At.shape
    m, G = allowed.shape
    passes = 0
    changed = True
    while changed and passes < max_passes:
        changed = False
        passes += 1
        for i in range(L):
            if lo[i] == hi[i]:
                continue
            c = i % m
            u = U[i]
            g = 0.0
            for a in range(p):
                g += At[i, a] * r[a]
            best, level = 0.0, u
            for k in range(G):
                v = grid[k]
                if not allowed[c, k] or v == u or v < lo[i] or v > hi[i]:
                    continue
                step = v - u
                # J(U + step e_i) - J(U), exactly
                change = 2.0 * g * step + norms[i] * step * step + d[i] * (v * v - u * u)
                if change < best - 1e-15:
                    best, level = change, v
            if level != u:
                step = level - u
                for a in range(p):
                    r[a] += At[i, a] * step
                U[i] = level
                changed = True
    return passes


@njit(cache=True)
def least_squares_value(At, offset, d, xq, xr, U):  # pragma: no cover - compiled
    """``‖b + AU‖² + Σ_i d_i U_i²`` for one sequence ``U`` (N·m,) (``J`` less ``e_0ᵀQe_0``)."""
    L, p = At.shape
    n = xq.shape[0]
    total = 0.0
    for a in range(p):
        s = 0.0
        for i in range(n):
            s += offset[a, i] * xq[i] + offset[a, n + i] * xr[i]
        for i in range(L):
            s += At[i, a] * U[i]
        total += s * s
    for i in range(L):
        total += d[i] * U[i] * U[i]
    return total
