"""The peer solvers on the general problem class (docs/design.md §2): ``highs``, ``osqp-bnb``, ``daqp``
and ``sphere`` each equal brute force (``enumerate``) in cost and status, say ``infeasible`` when no
sequence exists, and never call a solve cut short by a time limit optimal with a worse cost."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario

from ..helpers import agree, general_scenario, random_problem, solve

PEERS = ["highs", "osqp-bnb", "daqp", "sphere"]


def gapped_scenario(seed: int) -> Scenario:
    """Level sets with gaps (``{-2, 0, 2}``, ``{0, 3}``) beside a ternary channel, step limits that
    let the gapped channels move but not jump from end to end, a singular ``S`` and ``C ≠ I``."""
    rng = np.random.default_rng(seed)
    n, m = 2, 3
    s = rng.normal(size=(m, 1))
    return Scenario.from_matrices(
        name=f"gapped-{seed}",
        A=rng.normal(scale=0.3, size=(n, n)),
        B=rng.normal(size=(n, m)),
        h=0.1,
        H=-np.eye(n),
        P=2 * np.eye(1),
        Q=np.eye(1),
        R=0.02 * np.eye(m),
        C=rng.normal(size=(1, n)),
        levels=[[-2, 0, 2], [0, 3], [-1, 0, 1]],
        S=0.05 * s @ s.T,
        S1=[0.1, 0.05, 0.02],
        max_step=[2, 3, 1],
    )


def assert_all_agree(sc: Scenario, N: int, rng: np.random.Generator, count: int, solvers=PEERS) -> set:
    brute = mpcq.MPC(sc, N, solver="enumerate")
    peers = {name: mpcq.MPC(sc, N, solver=name) for name in solvers}
    statuses = set()
    for _ in range(count):
        problem = random_problem(sc, N, rng)
        truth = solve(brute, problem)
        statuses.add(truth.status)
        for name, mpc in peers.items():
            sol = solve(mpc, problem)
            assert agree(sol, truth), (name, sc.name, N, sol, truth)
    return statuses


@pytest.mark.parametrize("switching", [True, False])
@pytest.mark.parametrize("N", [1, 2, 3])
def test_every_peer_equals_brute_force(switching, N):
    """3 systems × 8 instances per horizon and switching case (144 solves per peer in all)."""
    rng = np.random.default_rng(100 + N)
    statuses = set()
    for seed in range(3):
        statuses |= assert_all_agree(
            general_scenario(seed, switching=switching, outputs=1 + seed % 2), N, rng, 8
        )
    assert "optimal" in statuses


@pytest.mark.parametrize("N", [1, 2, 3])
def test_level_sets_with_gaps_and_a_singular_S(N):
    rng = np.random.default_rng(200 + N)
    assert "optimal" in assert_all_agree(gapped_scenario(N), N, rng, 10)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), N=st.integers(1, 3), outputs=st.integers(1, 2), gapped=st.booleans())
def test_random_systems_every_peer_equals_brute_force(seed, N, outputs, gapped):
    sc = gapped_scenario(seed) if gapped else general_scenario(seed, outputs=outputs)
    assert_all_agree(sc, N, np.random.default_rng(seed), 3)


@pytest.mark.parametrize("solver", PEERS)
def test_an_unreachable_step_limit_is_infeasible_for_every_peer(solver):
    sc = Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=[[0.01]], levels=[-2, -1, 0, 1, 2], max_step=1
    )
    mpc = mpcq.MPC(sc, 2, solver=solver)
    sol = mpc.solve([0.0], None, [False], reference=np.zeros((3, 1)), u_prev=[2])
    assert sol.status == "infeasible" and not sol.optimal and sol.cost == np.inf
    ok = mpc.solve([0.0], None, reference=np.full((3, 1), 0.3), u_prev=[2])
    brute = mpcq.MPC(sc, 2, solver="enumerate").solve([0.0], None, reference=np.full((3, 1), 0.3), u_prev=[2])
    assert agree(ok, brute)


@pytest.mark.parametrize("solver", PEERS)
def test_a_tiny_time_limit_is_never_optimal_with_a_worse_cost(solver):
    sc = general_scenario(2)
    rng = np.random.default_rng(5)
    rushed = mpcq.MPC(sc, 3, solver=solver, time_limit=1e-6)
    brute = mpcq.MPC(sc, 3, solver="enumerate")
    for _ in range(5):
        problem = random_problem(sc, 3, rng)
        sol, truth = solve(rushed, problem), solve(brute, problem)
        assert sol.status in ("optimal", "time_limit")
        if sol.status == "optimal":
            assert abs(sol.cost - truth.cost) <= 1e-8 * (1 + abs(truth.cost))


@pytest.mark.parametrize("solver", PEERS)
def test_the_paper_problem_through_the_general_path_matches_the_paper_path(paper, solver):
    """A given reference sends a paper solve down ``solve_general``: same optimal cost."""
    mpc = mpcq.MPC(paper, 3, solver=solver)
    rng = np.random.default_rng(3)
    for _ in range(4):
        x, x_ref = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        mask = rng.random(4) > 0.2
        old = mpc.solve(x, x_ref, mask)
        new = mpc.solve(x, x_ref, mask, reference=mpc.model.phi_powers @ x_ref)
        assert old.status == new.status == "optimal"
        assert abs(old.cost - new.cost) <= 1e-8 * (1 + old.cost)


def test_the_drive_with_a_singular_R_is_solved_or_refused_in_one_line():
    """npc-drive has R = 0: the peers that handle a semidefinite Hessian equal exact; sphere
    decoding needs it definite and says so."""
    N = 2
    exact = mpcq.MPC("npc-drive", N)
    peers = [mpcq.MPC("npc-drive", N, solver=name) for name in ("highs", "osqp-bnb", "daqp")]
    rng = np.random.default_rng(0)
    reference = np.zeros((N + 1, 2))
    for _ in range(4):
        x, u_prev = rng.normal(scale=0.5, size=6), rng.integers(-1, 2, 3)
        truth = exact.solve(x, None, reference=reference, u_prev=u_prev)
        for mpc in peers:
            assert agree(mpc.solve(x, None, reference=reference, u_prev=u_prev), truth), mpc.solver_name
    with pytest.raises(MpcqInputError, match="needs the MPC's Hessian positive definite") as err:
        mpcq.MPC("npc-drive", N, solver="sphere")
    assert "\n" not in str(err.value)


def test_osqp_bnb_stays_exact_with_a_loose_osqp():
    """The node bounds hold for any OSQP point and multipliers: a relaxation stopped after 8
    iterations at 1e-2 accuracy costs nodes, never the optimum."""
    rng = np.random.default_rng(9)
    for sc in (general_scenario(4), gapped_scenario(4)):
        rough = mpcq.MPC(sc, 3, solver="osqp-bnb", max_iter=8, eps_abs=1e-2, eps_rel=1e-2)
        brute = mpcq.MPC(sc, 3, solver="enumerate")
        for _ in range(6):
            problem = random_problem(sc, 3, rng)
            assert agree(solve(rough, problem), solve(brute, problem))
