"""Exact solving at scale (issue 14): the lattice dynamic program, the box/L1-relaxation branch and
bound, the admissibility of their bounds, warm starts and time limits."""

import itertools

import numpy as np
import pytest

import mpcq
import mpcq.solvers.kernels.alphabet as alphabet_kernel
import mpcq.solvers.kernels.sphere as sphere_kernel
from mpcq.core.horizon import HorizonModel
from mpcq.solvers.base import Deadline
from mpcq.solvers.bnb import AlphabetBranchAndBound, lattice_basis
from mpcq.solvers.box import BoxBranchAndBound

from .conftest import random_scenario


def draw(rng, count, n, spread=0.05):
    x_ref = rng.uniform(-1, 1, (count, n)) / np.sqrt(n)
    return x_ref + rng.normal(scale=spread, size=(count, n)), x_ref


def test_overcomplete_family_is_seeded_and_documented():
    a, b = mpcq.load_scenario("overcomplete-m64"), mpcq.load_scenario("overcomplete-m64")
    np.testing.assert_array_equal(a.B, b.B)
    assert (a.n, a.m) == (4, 64) and np.any(a.A != 0)
    np.testing.assert_allclose(a.R, 0.02 * np.eye(64))
    assert np.max(np.linalg.eigvals(a.H).real) < 0
    assert mpcq.MPC(a, 3).method == "box-bnb"


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_exact_matches_gurobi_and_scip_on_overcomplete_m32(horizon):
    sc = mpcq.load_scenario("overcomplete-m32")
    X, Xr = draw(np.random.default_rng(horizon), 3, 4)
    exact = mpcq.MPC(sc, horizon)
    peers = [mpcq.MPC(sc, horizon, solver="scip", time_limit=20)] if horizon <= 2 else []
    try:
        import gurobipy  # noqa: F401

        peers.append(mpcq.MPC(sc, horizon, solver="gurobi", time_limit=20))
    except ImportError:
        pass
    for i in range(3):
        a = exact.solve(X[i], Xr[i])
        assert a.status == "optimal"
        for peer in peers:
            b = peer.solve(X[i], Xr[i])
            if b.status == "optimal":
                assert a.cost == pytest.approx(b.cost, rel=1e-7)
            assert a.cost <= b.cost + 1e-9 * (1 + b.cost)  # never worse, even where the peer stopped


def brute_force(sc, horizon, x_qs, x_ref, available=None):
    """The optimum over every ternary sequence (3^(N·m) of them)."""
    model = HorizonModel(sc, horizon)
    m = sc.m
    mask = np.ones(m, bool) if available is None else np.asarray(available)
    levels = [(-1, 0, 1) if mask[i] else (0,) for i in range(m)] * horizon
    U = np.array(list(itertools.product(*levels)), dtype=float).reshape(-1, horizon, m)
    return model.cost(x_qs, x_ref, U).min()


@pytest.mark.parametrize("seed", [3, 4])
def test_box_bnb_equals_brute_force_with_coupled_R(seed):
    """A != 0, a non-diagonal R (split as λ_min I + R'), masks: the optimum of every sequence."""
    sc = random_scenario(seed, n=2, m=3)
    rng = np.random.default_rng(seed)
    X, Xr = draw(rng, 4, 2, spread=0.3)
    for horizon in (1, 2, 3):
        solver = BoxBranchAndBound(HorizonModel(sc, horizon))
        for i in range(4):
            mask = None if i % 2 else rng.random(3) > 0.3
            masks = None if mask is None else np.tile(mask, (horizon, 1))
            raw = solver.solve(X[i], Xr[i], masks, Deadline(None))
            assert raw.status == "optimal"
            if mask is not None:
                assert np.all(raw.u[:, ~mask] == 0)
            best = brute_force(sc, horizon, X[i], Xr[i], mask)
            cost = solver.model.cost(X[i], Xr[i], raw.u)
            assert cost == pytest.approx(best, rel=1e-10, abs=1e-12)


def test_box_relaxation_and_its_dual_bound_are_admissible():
    """J(U) = c0 + ‖b + AU‖² + Σ d|U| on ternary U, and the dual bound at any multiplier and on any
    sub-box stays below the best integer point of that box (brute force)."""
    sc = random_scenario(5, n=2, m=3)
    horizon = 2
    model = HorizonModel(sc, horizon)
    solver = BoxBranchAndBound(model)
    rng = np.random.default_rng(5)
    x_qs, x_ref = rng.normal(size=2), rng.normal(size=2)
    z = model.free_error(x_qs, x_ref)
    b = np.zeros(solver._p)
    b[: solver._p_err] = solver._Cw @ z[2:]
    c0 = z[:2] @ sc.Q @ z[:2]
    points = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=6)))
    values = np.array([np.sum((b + solver._At.T @ u) ** 2) + solver._d @ np.abs(u) for u in points])
    np.testing.assert_allclose(values + c0, model.cost(x_qs, x_ref, points.reshape(-1, 2, 3)), rtol=1e-10)
    for _ in range(60):
        lo = rng.integers(-1, 1, 6).astype(float)
        hi = np.maximum(lo, rng.integers(-1, 2, 6)).astype(float)
        inside = np.all((points >= lo) & (points <= hi), axis=1)
        nu = b + solver._At.T @ rng.uniform(lo, hi) + rng.normal(scale=0.1, size=b.shape)
        bound = sphere_kernel._dual_bound(solver._At, b, solver._d, lo, hi, nu)
        assert bound <= values[inside].min() + 1e-12


def test_lq_tail_bound_is_admissible_by_brute_force():
    """The alphabet search's compiled bound V_j(e) never exceeds the true best tail (enumerated)."""
    sc = random_scenario(6, n=2, m=3)
    horizon = 3
    model = HorizonModel(sc, horizon)
    al = sc.alphabet()
    rng = np.random.default_rng(6)
    x_ref = rng.normal(size=2)
    solver = AlphabetBranchAndBound(model, lattice=False)
    e0, w, s, c = np.zeros(2), np.zeros((horizon, 2)), np.zeros((horizon + 1, 2)), np.zeros(horizon + 1)
    alphabet_kernel.prepare(x_ref, x_ref, *solver._consts, e0, w, s, c)
    S = solver._S
    for _ in range(5):
        e = rng.normal(size=2)
        for j in range(horizon):
            best = np.inf
            for seq in itertools.product(range(len(al)), repeat=horizon - j):
                err, total = e.copy(), 0.0
                for step, k in zip(range(j, horizon), seq, strict=True):
                    total += err @ sc.Q @ err + al.costs[k]
                    err = sc.Ad @ err + w[step] + al.directions[k]
                best = min(best, total + err @ sc.P @ err)
            assert e @ S[j] @ e + 2 * s[j] @ e + c[j] <= best + 1e-10 * (1 + best)


def test_lattice_basis_detection(paper):
    assert lattice_basis(paper.Ad, paper.Bd) is not None
    assert lattice_basis(mpcq.load_scenario("paper-skewed").Ad, mpcq.load_scenario("paper-skewed").Bd)
    sc = random_scenario(1, n=2, m=4, integer_b=True)  # A != 0: no lattice of errors
    assert lattice_basis(sc.Ad, sc.Bd) is None


@pytest.mark.parametrize("horizon", [6, 10])
def test_lattice_dp_returns_the_branch_and_bound_sequence(paper, horizon):
    """The dynamic program and the search (lattice switched off) agree on the canonical sequence."""
    rng = np.random.default_rng(horizon)
    X, Xr = draw(rng, 12, 2)
    model = HorizonModel(paper, horizon)
    dp, search = AlphabetBranchAndBound(model), AlphabetBranchAndBound(model, lattice=False)
    assert dp._lattice is not None
    for i in range(12):
        masks = None if i % 3 else np.tile(rng.random(4) > 0.3, (horizon, 1))
        a = dp.solve(X[i], Xr[i], masks, Deadline(None))
        b = search.solve(X[i], Xr[i], masks, Deadline(None))
        np.testing.assert_array_equal(a.u, b.u)
        assert a.cost == pytest.approx(b.cost, rel=1e-12)
    U, cost, _ = dp.solve_many(X, Xr, None)
    for i in range(12):
        np.testing.assert_array_equal(U[i], search.solve(X[i], Xr[i], None, Deadline(None)).u)


def test_warm_starts_never_change_the_answer(paper):
    rng = np.random.default_rng(11)
    # the alphabet search off the lattice (A != 0): same canonical sequence from any warm start
    sc = random_scenario(2, n=2, m=3)
    mpc = mpcq.MPC(sc, 5)
    X, Xr = draw(rng, 6, 2, spread=0.3)
    for i in range(6):
        cold = mpc.solve(X[i], Xr[i])
        for warm in (cold.u, rng.integers(-1, 2, (5, 3)).astype(np.int8)):
            hot = mpc.solve(X[i], Xr[i], warm_start=warm)
            np.testing.assert_array_equal(hot.u, cold.u)
            assert hot.cost == pytest.approx(cold.cost, rel=1e-13)  # summed in another order
    # the lattice program and box-bnb: the same sequence / the same optimal cost
    lat = mpcq.MPC(paper, 12)
    Xp, Xpr = draw(rng, 3, 2)
    for i in range(3):
        cold = lat.solve(Xp[i], Xpr[i])
        np.testing.assert_array_equal(lat.solve(Xp[i], Xpr[i], warm_start=np.roll(cold.u, 1, 0)).u, cold.u)
    box = mpcq.MPC("overcomplete-m32", 3)
    Xo, Xor = draw(rng, 4, 4)
    for i in range(4):
        cold = box.solve(Xo[i], Xor[i])
        for warm in (cold.u, np.roll(cold.u, -1, 0), rng.integers(-1, 2, (3, 32)).astype(np.int8)):
            hot = box.solve(Xo[i], Xor[i], warm_start=warm)
            assert hot.status == "optimal"
            assert hot.cost == pytest.approx(cold.cost, rel=1e-9)


def test_a_time_limit_is_never_reported_optimal():
    """A solve stopped by its limit says time_limit; one that says optimal has the proven optimum."""
    rng = np.random.default_rng(12)
    X, Xr = draw(rng, 4, 4)
    free = mpcq.MPC("overcomplete-m64", 5)
    box = mpcq.MPC("overcomplete-m64", 5, time_limit=1e-6)
    box._solver.SLICE = 1  # check the clock after every node
    statuses = []
    for i in range(4):
        sol = box.solve(X[i], Xr[i])
        statuses.append(sol.status)
        assert sol.u.shape == (5, 64) and np.all(np.abs(sol.u) <= 1)
        if sol.status == "optimal":
            assert sol.cost == pytest.approx(free.solve(X[i], Xr[i]).cost, rel=1e-9)
    assert "time_limit" in statuses
    sc = random_scenario(2, n=2, m=3)
    search, full = mpcq.MPC(sc, 12, time_limit=1e-6), mpcq.MPC(sc, 12)
    X2, Xr2 = draw(rng, 4, 2, spread=0.5)
    statuses = []
    for i in range(4):
        sol = search.solve(X2[i], Xr2[i])
        statuses.append(sol.status)
        if sol.status == "optimal":  # finished within its first slice of nodes
            np.testing.assert_array_equal(sol.u, full.solve(X2[i], Xr2[i]).u)
    assert "time_limit" in statuses
