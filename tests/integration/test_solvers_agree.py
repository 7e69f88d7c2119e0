"""Every solver against every other, against brute force over raw patterns, and honest statuses."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpcq
import mpcq.solvers.kernels.alphabet as alphabet_kernel
import mpcq.solvers.kernels.general as general_kernel
from mpcq.common.errors import AlphabetTooLargeError, MpcqInputError
from mpcq.core.horizon import HorizonModel, general_condensed, general_cost, instance
from mpcq.solvers.bnb import AlphabetBranchAndBound
from mpcq.solvers.general import GeneralBranchAndBound

from ..helpers import draw, random_scenario

ALL = ["exact", "sphere", "enumerate", "scip", "highs", "osqp-bnb"]
RTOL = 1e-8


def draw_instance(rng, sc, masked):
    x_ref = rng.uniform(-1, 1, sc.n)
    x_qs = x_ref + rng.normal(scale=0.15, size=sc.n)
    mask = None
    if masked:
        mask = rng.random(sc.m) > 0.35
        if mask.all():
            mask[rng.integers(sc.m)] = False
    return x_qs, x_ref, mask


def assert_agree(solutions, where):
    costs = {name: sol.cost for name, sol in solutions.items()}
    best = min(costs.values())
    for name, sol in solutions.items():
        assert sol.status == "optimal", (where, name, sol.status)
        assert abs(sol.cost - best) <= RTOL * max(1.0, abs(best)), (where, costs)


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_all_solvers_agree_on_paper(paper, horizon):
    mpcs = {name: mpcq.MPC(paper, horizon=horizon, solver=name) for name in ALL}
    rng = np.random.default_rng(100 + horizon)
    for trial in range(70):
        x_qs, x_ref, mask = draw_instance(rng, paper, masked=trial % 2 == 1)
        sols = {name: mpc.solve(x_qs, x_ref, available=mask) for name, mpc in mpcs.items()}
        assert_agree(sols, (horizon, trial, mask))
        # the two alphabet searches return the same canonical sequence, not just the same cost
        np.testing.assert_array_equal(sols["exact"].u, sols["enumerate"].u)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), horizon=st.integers(1, 2), masked=st.booleans())
def test_all_solvers_agree_on_random_systems(seed, horizon, masked):
    sc = random_scenario(seed, n=3, m=5)
    mpcs = {name: mpcq.MPC(sc, horizon=horizon, solver=name) for name in ALL}
    rng = np.random.default_rng(seed)
    for trial in range(3):
        x_qs, x_ref, mask = draw_instance(rng, sc, masked)
        sols = {name: mpc.solve(x_qs, x_ref, available=mask) for name, mpc in mpcs.items()}
        assert_agree(sols, (seed, horizon, trial))


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), masked=st.booleans())
def test_all_solvers_agree_at_horizon_3_on_random_systems(seed, masked):
    # HiGHS needs seconds on these dense 24-binary MILPs, so one instance per system
    sc = random_scenario(seed, n=3, m=4, integer_b=True)
    mpcs = {name: mpcq.MPC(sc, horizon=3, solver=name) for name in ALL}
    rng = np.random.default_rng(seed)
    for trial in range(1):
        x_qs, x_ref, mask = draw_instance(rng, sc, masked)
        sols = {name: mpc.solve(x_qs, x_ref, available=mask) for name, mpc in mpcs.items()}
        assert_agree(sols, (seed, trial))


def brute_force_over_patterns(sc, horizon, x_qs, x_ref, mask=None):
    """Reference without any alphabet: every pattern sequence, simulated step by step."""
    model = HorizonModel(sc, horizon)
    pats = np.array(list(itertools.product((-1, 0, 1), repeat=sc.m)))
    if mask is not None:
        pats = pats[np.all((pats == 0) | mask, axis=1)]
    seqs = np.array(list(itertools.product(range(len(pats)), repeat=horizon)))
    return model.cost(x_qs, x_ref, pats[seqs]).min()


@pytest.mark.parametrize("masked", [False, True])
def test_exact_matches_brute_force_over_raw_patterns(paper, masked):
    rng = np.random.default_rng(7)
    mpc = mpcq.MPC(paper, horizon=2)
    for _ in range(15):
        x_qs, x_ref, mask = draw_instance(rng, paper, masked)
        sol = mpc.solve(x_qs, x_ref, available=mask)
        ref = brute_force_over_patterns(paper, 2, x_qs, x_ref, mask)
        assert abs(sol.cost - ref) <= 1e-12 * (1 + ref)


def test_reported_cost_is_j_of_u_in_both_forms(paper):
    """MPC.cost rolls the systems out; the condensed quadratic must give the same J."""
    rng = np.random.default_rng(3)
    sc = random_scenario(11)
    for scen in (paper, sc):
        model = HorizonModel(scen, 3)
        for _ in range(20):
            x_qs, x_ref = rng.normal(size=scen.n), rng.normal(size=scen.n)
            U = rng.integers(-1, 2, size=(3, scen.m))
            f, c = model.linear_term(x_qs, x_ref)
            flat = U.ravel()
            condensed = flat @ model.hessian @ flat + 2 * f @ flat + c
            assert np.isclose(model.cost(x_qs, x_ref, U), condensed, rtol=1e-12, atol=1e-14)


def test_tail_bound_is_admissible():
    """The compiled LQ cost-to-go of the alphabet search never exceeds the best ternary tail
    (checked by enumeration) and is the real-valued relaxation's optimum (condensed form)."""
    sc = random_scenario(5, n=3, m=3)
    model = HorizonModel(sc, 3)
    solver = AlphabetBranchAndBound(model, lattice=False)
    rng = np.random.default_rng(0)
    for _ in range(10):
        x_qs, x_ref = rng.normal(size=3), rng.normal(size=3)
        e0, w, s, c = np.zeros(3), np.zeros((3, 3)), np.zeros((4, 3)), np.zeros(4)
        alphabet_kernel.prepare(x_qs, x_ref, *solver._consts, e0, w, s, c)
        bound = e0 @ solver._S[0] @ e0 + 2 * s[0] @ e0 + c[0]
        best = brute_force_over_patterns(sc, 3, x_qs, x_ref)
        assert bound <= best + 1e-12
        # and with real-valued inputs the bound is attained: it is the relaxation's optimum
        f, const = model.linear_term(x_qs, x_ref)
        relaxed = const - f @ np.linalg.solve(model.hessian, f)
        assert np.isclose(bound, relaxed, rtol=1e-9, atol=1e-12)


def test_general_tail_bound_is_the_relaxation():
    """The general kernel's compiled LQ cost-to-go (an output matrix, a reference and a disturbance)
    is the real-valued relaxation's optimum of the condensed general form, so it bounds every
    pattern sequence's cost."""
    sc = mpcq.load_scenario("binary-neuromimetic")  # no switching terms: the relaxation is exact
    N = 3
    model = HorizonModel(sc, N)
    solver = GeneralBranchAndBound(model)
    E, F, _, IW, _ = general_kernel.workspace(N, sc.n, sc.p, 4)
    rng = np.random.default_rng(1)
    for _ in range(10):
        inst = instance(
            model,
            rng.normal(size=sc.n),
            reference=rng.normal(size=(N + 1, sc.p)),
            disturbance=rng.normal(scale=0.1, size=(N, sc.n)),
        )
        general_kernel.prepare(inst.reference, inst.affine, solver._M, solver._CQP, E, F, IW)
        parts = general_kernel.split_workspace(E, F, IW, N)  # (xs, sv, y, Sy, sc, ...)
        s, c = parts[1], parts[4]
        x = inst.x
        bound = x @ solver._S[0] @ x + 2 * s[0] @ x + c[0]
        G, f, const = general_condensed(model, inst)
        relaxed = const - f @ np.linalg.pinv(G, hermitian=True) @ f
        assert np.isclose(bound, relaxed, rtol=1e-9, atol=1e-12)
        patterns = rng.choice(sc.alphabet().patterns, size=(50, N))
        assert np.all(bound <= general_cost(model, inst, patterns) + 1e-12)


# a hard instance: the alphabet search needs ~2.4 million nodes (~0.8 s), sphere decoding far more
HARD = dict(x_qs=[0.431, -0.974], x_ref=[0.395, -0.989], horizon=12)


@pytest.mark.parametrize("solver", ["exact", "sphere", "osqp-bnb", "scip", "highs"])
def test_time_limit_is_never_called_optimal(paper, solver):
    # exact's lattice dynamic program proves this instance in about a millisecond: the search it
    # replaces (lattice=False) is what can run out of time
    options = {"lattice": False} if solver == "exact" else {}
    mpc = mpcq.MPC(paper, horizon=HARD["horizon"], solver=solver, time_limit=0.05, **options)
    sol = mpc.solve(HARD["x_qs"], HARD["x_ref"])
    assert sol.status == "time_limit"
    assert sol.u.shape == (12, 4)
    assert np.isclose(sol.cost, mpc.cost(HARD["x_qs"], HARD["x_ref"], sol.u))


def test_warm_start_keeps_the_canonical_answer(paper):
    mpc = mpcq.MPC(paper, horizon=3)
    x_qs, x_ref = np.array([0.3, 0.4]), np.array([0.35, 0.38])
    cold = mpc.solve(x_qs, x_ref)
    shifted = np.vstack([cold.u[1:], np.zeros((1, 4), dtype=np.int8)])
    warm = mpc.solve(x_qs, x_ref, warm_start=shifted)
    np.testing.assert_array_equal(warm.u, cold.u)
    assert warm.nodes <= cold.nodes
    for name in ("osqp-bnb",):
        assert np.isclose(
            mpcq.MPC(paper, 3, name).solve(x_qs, x_ref, warm_start=shifted).cost, cold.cost, rtol=RTOL
        )


def test_masks_are_honoured_per_step(paper):
    masks = np.array([[1, 1, 0, 1], [0, 1, 1, 1], [1, 0, 1, 0]], dtype=bool)
    sols = {name: mpcq.MPC(paper, 3, name).solve([0.0, 0.0], [0.6, -0.6], available=masks) for name in ALL}
    assert_agree(sols, "per-step masks")
    for sol in sols.values():
        assert np.all(sol.u[~masks] == 0)


def test_first_is_the_label_of_u0(paper):
    sol = mpcq.MPC(paper, 3).solve([0.0, 0.0], [1.0, 0.0])
    al = paper.alphabet()
    np.testing.assert_allclose(al.directions[sol.first], paper.Bd @ sol.u[0])


def test_bad_input(paper):
    with pytest.raises(MpcqInputError, match="horizon"):
        mpcq.MPC(paper, horizon=0)
    with pytest.raises(MpcqInputError, match="unknown solver"):
        mpcq.MPC(paper, solver="magic")
    mpc = mpcq.MPC(paper, 2)
    with pytest.raises(MpcqInputError, match=r"x_qs must have shape \(2,\)"):
        mpc.solve([1.0, 0.0, 0.0], [1.0, 0.0])
    with pytest.raises(MpcqInputError, match="NaN"):
        mpc.solve([np.nan, 0.0], [1.0, 0.0])
    with pytest.raises(MpcqInputError, match="channel mask"):
        mpc.solve([1.0, 0.0], [1.0, 0.0], available=[True, False])
    with pytest.raises(MpcqInputError, match="time_limit"):
        mpcq.MPC(paper, time_limit=-1)


def test_enumeration_refuses_clearly(paper):
    with pytest.raises(AlphabetTooLargeError, match="direction sequences"):
        mpcq.MPC(paper, horizon=6, solver="enumerate").solve([0, 0], [1, 0])
    big = random_scenario(1, n=2, m=16)
    with pytest.raises(AlphabetTooLargeError, match="3\\^16"):
        mpcq.MPC(big, horizon=1, solver="enumerate")
    # u-space solvers (and exact, which falls back to sphere decoding) do not need the alphabet
    names = ("scip", "osqp-bnb", "exact")
    sols = [mpcq.MPC(big, horizon=1, solver=name).solve([0.1, 0.0], [0.0, 0.0]) for name in names]
    assert_agree(dict(zip(names, sols, strict=True)), "m = 16")
    assert sols[0].first == -1


def test_reward_matched_scenario_with_singular_r(paper):
    """Q = P = I, R = 0 (the DQN's objective): the solvers that do not factor R agree."""
    from mpcq.core.scenario import Scenario
    from mpcq.core.scenarios.paper import reward_matched

    sc = reward_matched(paper)
    assert sc.allow_singular_R and np.all(sc.R == 0)
    assert Scenario.from_dict(sc.to_dict()).allow_singular_R
    assert np.all(sc.alphabet().costs == 0)
    rng = np.random.default_rng(4)
    for horizon in (1, 2, 3):
        mpcs = {name: mpcq.MPC(sc, horizon, solver=name) for name in ("exact", "enumerate", "scip", "highs")}
        for trial in range(8):
            x_qs, x_ref, mask = draw_instance(rng, sc, masked=trial % 2 == 1)
            sols = {name: mpc.solve(x_qs, x_ref, available=mask) for name, mpc in mpcs.items()}
            assert_agree(sols, ("reward", horizon, trial))
            np.testing.assert_array_equal(sols["exact"].u, sols["enumerate"].u)
    for name in ("sphere", "osqp-bnb"):
        with pytest.raises(MpcqInputError, match="factors the MPC's Hessian"):
            mpcq.MPC(sc, 2, solver=name)
    with pytest.raises(MpcqInputError, match="allow_singular_R"):  # channels 1 and 3 cancel at no cost
        mpcq.MPC(Scenario.from_matrices(**{**sc.to_dict(), "allow_singular_R": False}), 2)


def test_uninterruptible_solvers_report_an_overrun(paper):
    """enumerate (one vectorised pass) cannot stop midway; past its limit it says time_limit."""
    sol = mpcq.MPC(paper, 3, solver="enumerate", time_limit=1e-7).solve([0.9, 0.0], [1.0, 0.0])
    assert sol.status == "time_limit"
    assert mpcq.MPC(paper, 3, solver="enumerate", time_limit=60).solve([0.9, 0.0], [1.0, 0.0]).optimal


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
