"""The level searches of :mod:`mpcq.solvers.kernels.local_search` against brute force on their
whole input class: five-level grids with per-channel allowed levels, held variables, a coupled
``R``'s sparse root rows, starts anywhere in the grid. Their screens (the gradient interval that
skips a variable's exact test, the bounds that skip pairs) must never hide a move that lowers J."""

import itertools

import numpy as np
import pytest

from mpcq.solvers.kernels.local_search import (
    descend,
    descend_drops,
    descend_pairs,
    pair_table,
    pair_work,
    residual,
)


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


def assert_pair_minimum(A, b, d, m, grid, allowed, lo, hi, U, case):
    """No single change and no move of the pair neighbourhood the search scans (a variable in use
    with any other, or a channel's two idle steps) lowers J below ``U``'s."""
    J = value(A, b, d, U)
    tol = 1e-9 * (1.0 + J)
    L = len(U)
    for i in range(L):  # single changes
        for v in levels_of(i, m, grid, allowed, lo, hi):
            W = U.copy()
            W[i] = v
            assert value(A, b, d, W) >= J - tol, (case, i, v)
    for i, j in itertools.permutations(range(L), 2):
        same_channel_idle = i % m == j % m and U[i] == 0.0 and U[j] == 0.0
        if U[i] == 0.0 and not same_channel_idle:
            continue
        for vi in levels_of(i, m, grid, allowed, lo, hi):
            for vj in levels_of(j, m, grid, allowed, lo, hi):
                W = U.copy()
                W[i], W[j] = vi, vj
                assert value(A, b, d, W) >= J - tol, (case, i, j, vi, vj)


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
        assert_pair_minimum(A, b, d, m, grid, allowed, lo, hi, U, trial)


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


def brute_force_minimum(A, b, d, m, grid, allowed, lo, hi):
    L = A.shape[1]
    best = np.inf
    for U in itertools.product(*[levels_of(i, m, grid, allowed, lo, hi) for i in range(L)]):
        best = min(best, value(A, b, d, np.array(U, float)))
    return best


def test_drop_restarts_end_in_a_pair_minimum_no_higher_than_the_pair_search():
    """descend_drops: the pair search, then restarts with one move of the first ``dropped``
    variables held at 0. Its end is a pair minimum (single and pair neighbourhood, brute force), never
    above the pair search's end from the same start, and below it (towards the brute-force optimum)
    on some instances; the residual is the sequence's; held variables stay held; restarts are
    bounded by ``max_drops``."""
    m, N, p = 3, 2, 3
    L = m * N
    improved = reached = reached_by_pairs = 0
    for seed in range(24):
        At, Ci, Cv, d, grid, allowed, A, norms, rng = problem(100 + seed, m, N, p, seed % 2)
        pairs = pair_table(At, Ci, Cv, norms, d, grid, allowed)
        b = np.concatenate([rng.normal(scale=2.0, size=p), rng.normal(scale=0.3, size=L)])
        held = rng.random(L) < 0.15
        lo, hi = np.where(held, 0.0, -np.inf), np.where(held, 0.0, np.inf)
        start = np.array([rng.choice(levels_of(i, m, grid, allowed, lo, hi)) for i in range(L)])
        U, r = start.copy(), np.empty(p + L)
        residual(At, Ci, Cv, b, U, r)
        descend_pairs(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, U, r, pair_work(5, L), 32)
        pairs_cost = value(A, b, d, U)
        V, s = start.copy(), np.empty(p + L)
        residual(At, Ci, Cv, b, V, s)
        work = pair_work(5, L)
        restarts = descend_drops(At, Ci, Cv, pairs, norms, d, grid, allowed, lo, hi, V, s, work, 32, 3, L)
        cost = value(A, b, d, V)
        np.testing.assert_allclose(s, b + A @ V, atol=1e-9)
        assert cost <= pairs_cost + 1e-12 and 0 <= restarts <= 3 and not V[held].any()
        assert_pair_minimum(A, b, d, m, grid, allowed, lo, hi, V, seed)
        tol = 1e-9 * (1.0 + cost)
        optimum = brute_force_minimum(A, b, d, m, grid, allowed, lo, hi)
        improved += cost < pairs_cost - 1e-12
        reached += cost <= optimum + tol
        reached_by_pairs += pairs_cost <= optimum + tol
    assert improved >= 2, "the restarts never improved on the pair search"
    assert reached >= reached_by_pairs and reached >= 22
