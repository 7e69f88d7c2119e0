"""The level searches of :mod:`mpcq.solvers.kernels.local_search` against brute force on their
whole input class: five-level grids with per-channel allowed levels, held variables, a coupled
``R``'s sparse root rows, starts anywhere in the grid. Their screens (the gradient interval that
skips a variable's exact test, the bounds that skip pairs) must never hide a move that lowers J."""

import itertools

import numpy as np
import pytest

from mpcq.solvers.kernels.local_search import descend, descend_pairs, pair_table, pair_work, residual


def problem(seed: int, m: int, N: int, p: int, width: int):
    """A random least-squares form: dense rows ``At`` (L, p), ``width`` sparse root rows per
    column, effort weights ``d`` (some 0), five levels with each channel's allowed ones (0 always)."""
    rng = np.random.default_rng(seed)
    L = m * N
    At = rng.normal(size=(L, p)) / np.sqrt(p)
    Ci = np.array([[(i + k) % L for k in range(width)] for i in range(L)], dtype=np.int64).reshape(L, width)
    Cv = rng.normal(scale=0.3, size=(L, width))
    d = np.where(rng.random(L) < 0.2, 0.0, rng.uniform(0.0, 0.2, L))
    grid = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    allowed = rng.random((m, 5)) < 0.7
    allowed[:, 2] = True
    A = np.zeros((p + L, L))  # the whole matrix of the form, for brute force
    A[:p] = At.T
    for i in range(L):
        for k in range(width):
            A[p + Ci[i, k], i] += Cv[i, k]
    norms = (A**2).sum(axis=0)
    return At, Ci, Cv, d, grid, allowed, A, norms, rng


def value(A, b, d, U):
    r = b + A @ U
    return float(r @ r + d @ (U * U))


def levels_of(i, m, grid, allowed, lo, hi):
    return [v for k, v in enumerate(grid) if allowed[i % m, k] and lo[i] <= v <= hi[i]]


@pytest.mark.parametrize("seed, m, N, p, width", [(0, 4, 3, 6, 0), (1, 5, 2, 8, 2), (2, 3, 4, 5, 1)])
def test_pair_search_ends_where_no_single_or_pair_move_lowers_j(seed, m, N, p, width):
    At, Ci, Cv, d, grid, allowed, A, norms, rng = problem(seed, m, N, p, width)
    L = m * N
    pairs = pair_table(At, Ci, Cv, norms, d, grid, allowed)
    np.testing.assert_allclose(pairs[:L], A.T @ A, atol=1e-12)
    for trial in range(12):
        root_offset = rng.normal(size=L) * (0.2 if width else 0.0)
        b = np.concatenate([rng.normal(size=p), root_offset])
        held = rng.random(L) < 0.15
        lo, hi = np.where(held, 0.0, -np.inf), np.where(held, 0.0, np.inf)
        U = np.array([rng.choice(levels_of(i, m, grid, allowed, lo, hi)) for i in range(L)])
        if trial % 3 == 0:
            U[:] = 0.0
        start = value(A, b, d, U)
        r = np.empty(p + L)
        residual(At, Ci, Cv, b, U, r)
        moves = descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, pair_work(5, L), 32)
        J = value(A, b, d, U)
        np.testing.assert_allclose(r, b + A @ U, atol=1e-9)
        assert start + 1e-12 >= J and 0 <= moves <= 32
        tol = 1e-9 * (1.0 + J)
        for i in range(L):  # single changes
            for v in levels_of(i, m, grid, allowed, lo, hi):
                W = U.copy()
                W[i] = v
                assert value(A, b, d, W) >= J - tol, (trial, i, v)
        for i, j in itertools.permutations(range(L), 2):  # the pair neighbourhood the search scans
            same_channel_idle = i % m == j % m and U[i] == 0.0 and U[j] == 0.0
            if U[i] == 0.0 and not same_channel_idle:
                continue
            for vi in levels_of(i, m, grid, allowed, lo, hi):
                for vj in levels_of(j, m, grid, allowed, lo, hi):
                    W = U.copy()
                    W[i], W[j] = vi, vj
                    assert value(A, b, d, W) >= J - tol, (trial, i, j, vi, vj)


def test_single_search_ends_where_no_single_change_lowers_j():
    At, Ci, Cv, d, grid, allowed, A, norms, rng = problem(3, 4, 3, 6, 1)
    L = 12
    lo, hi = np.full(L, -np.inf), np.full(L, np.inf)
    for _ in range(10):
        b = rng.normal(size=6 + L)
        U = np.zeros(L)
        r = np.empty(6 + L)
        residual(At, Ci, Cv, b, U, r)
        descend(At, Ci, Cv, norms, d, grid, allowed, lo, hi, U, r, 64)
        J = value(A, b, d, U)
        for i in range(L):
            for v in levels_of(i, 4, grid, allowed, lo, hi):
                W = U.copy()
                W[i] = v
                assert value(A, b, d, W) >= J - 1e-9 * (1.0 + J)
