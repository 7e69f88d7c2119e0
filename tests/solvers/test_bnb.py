"""The alphabet branch and bound (mpcq.solvers.bnb): the lattice dynamic program, the admissibility of
the LQ tail bound, warm starts and time limits."""

import itertools

import numpy as np
import pytest

import mpcq
import mpcq.solvers.kernels.alphabet as alphabet_kernel
from mpcq.core.horizon import HorizonModel
from mpcq.solvers.base import Deadline
from mpcq.solvers.bnb import AlphabetBranchAndBound, lattice_basis

from ..helpers import draw, random_scenario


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
