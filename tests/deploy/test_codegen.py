"""``mpcq codegen``: the generated C99 is built with the system compiler and checked against ``exact``.

Every build uses ``cc -O2 -std=c99 -Wall -Wextra -Werror -pedantic -fPIC -shared`` (so each test
that builds also checks that the code is warning-free); tests that build are skipped, with the
reason, where no ``cc`` exists.
"""

import shutil

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel
from mpcq.core.scenario import Scenario
from mpcq.deploy.codegen import (
    BUDGET,
    INFEASIBLE,
    OPTIMAL,
    STRICT_FLAGS,
    CSolver,
    bound_factors,
    compile_object,
    compile_shared,
    generate_c,
)
from mpcq.solvers.general import lq_bound
from mpcq.solvers.kernels.general import split_model

from ..helpers import general_scenario, random_problem, random_scenario

needs_cc = pytest.mark.skipif(
    shutil.which("cc") is None, reason="no C compiler 'cc' on PATH: the generated C cannot be built"
)
#: Instances per (scenario, N), with and without masks (the issue's number).
COUNT = 10_000


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    """``build(scenario, N, node_budget=None) -> CSolver``, generated and compiled once per module."""
    cache = {}

    def make(sc, N, node_budget=None):
        key = (sc.fingerprint, N, node_budget)
        if key not in cache:
            out = tmp_path_factory.mktemp(f"cg-{sc.name}-N{N}")
            generate_c(sc, N, out, node_budget=node_budget)
            cache[key] = CSolver(compile_shared(out, flags=STRICT_FLAGS), sc)
        return cache[key]

    return make


def small_random():
    """The random small scenario: A != 0, integer B (so several patterns share a direction and the
    cheapest available one depends on the mask), non-diagonal R."""
    sc = random_scenario(3, n=2, m=4, integer_b=True)  # 63 directions from 81 patterns
    assert mpcq.MPC(sc, 1).method == "alphabet-bnb"
    return sc


def draw(sc, count, rng):
    """Half near the reference (|e| <= h, the closed-loop size), half farther (up to 0.5)."""
    x_ref = rng.uniform(-1, 1, (count, sc.n))
    spread = np.where(np.arange(count) % 2 == 0, sc.h, 0.5)[:, None]
    return x_ref + rng.uniform(-1, 1, (count, sc.n)) * spread, x_ref


def assert_same_optimum(got_cost, want_cost):
    tol = 1e-9 * (1 + np.abs(want_cost))
    worst = np.max(np.abs(got_cost - want_cost) - tol)
    assert np.all(np.abs(got_cost - want_cost) <= tol), f"cost off by up to {worst:.3g} beyond the tolerance"


@needs_cc
@pytest.mark.parametrize("N", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("which", ["paper", "random"])
def test_the_generated_solver_equals_exact_with_and_without_masks(build, which, N):
    sc = mpcq.load_scenario("paper") if which == "paper" else small_random()
    cs = build(sc, N)
    mpc = mpcq.MPC(sc, N, solver="exact")
    rng = np.random.default_rng(100 + N)
    X, Xr = draw(sc, COUNT, rng)
    masks = rng.integers(0, 2, size=(COUNT, sc.m)).astype(bool)
    assert len(np.unique(masks, axis=0)) == 2**sc.m  # every mask, so every masked alphabet, is checked
    for available in (None, masks):
        want = mpc.solve_batch(X, Xr, available)
        got = cs.batch(X, Xr, available)
        assert np.all(got.status == OPTIMAL)
        assert_same_optimum(got.cost, want.cost)
        # the same tie rule: the canonical (lexicographically smallest) optimal sequence
        # (measured: 100 %; a sequence within 1e-9 of a tie could flip on other hardware, so 99.9 %)
        labels = np.mean(np.all(got.u == want.u, axis=(1, 2)))
        assert labels >= 0.999, f"label agreement {labels:.4%}"
        if available is not None:
            assert not np.any(got.u[np.repeat(~available[:, None, :], N, axis=1)])


@needs_cc
def test_per_step_masks_and_the_single_call_equal_exact(build):
    sc, N = mpcq.load_scenario("paper"), 3
    cs = build(sc, N)
    mpc = mpcq.MPC(sc, N)
    rng = np.random.default_rng(5)
    X, Xr = draw(sc, 300, rng)
    for x, xr in zip(X, Xr, strict=True):
        steps = rng.random((N, sc.m)) > 0.35
        want = mpc.solve(x, xr, steps)
        status, u, cost = cs.solve(x, xr, steps)
        assert status == OPTIMAL
        assert_same_optimum(cost, want.cost)
        np.testing.assert_array_equal(u, want.u)
    with pytest.raises(MpcqInputError, match="fingerprint"):  # a library knows its scenario
        CSolver(cs._lib._name, "paper-rotated")


@needs_cc
@pytest.mark.parametrize("switching", [True, False])
def test_the_general_entry_equals_exact_on_random_general_scenarios(build, switching):
    rng = np.random.default_rng(17)
    for seed in range(3):
        sc = general_scenario(seed, switching=switching)
        for N in (1, 2, 3, 4):
            cs = build(sc, N)
            mpc = mpcq.MPC(sc, N)
            problems = [random_problem(sc, N, rng) for _ in range(150)]
            refs = np.array([p["reference"] for p in problems])
            prevs = np.array([p["u_prev"] for p in problems], dtype=np.int8)
            X = np.array([p["x_qs"] for p in problems])
            masks = np.array(
                [p["available"] if i % 2 else np.ones(sc.m, bool) for i, p in enumerate(problems)]
            )
            got = cs.batch(X, references=refs, u_prev=prevs, available=masks)
            for i, p in enumerate(problems):
                want = mpc.solve(p["x_qs"], None, masks[i], reference=p["reference"], u_prev=p["u_prev"])
                assert want.status == "optimal" and got.status[i] == OPTIMAL
                assert_same_optimum(got.cost[i], want.cost)
                np.testing.assert_array_equal(got.u[i], want.u)
            # the paper's call on a general scenario: r_j = C Φ^j x_ref and u_prev = 0
            for x, xr in zip(X[:20], rng.uniform(-1, 1, (20, sc.n)), strict=True):
                want = mpc.solve(x, xr)
                status, u, cost = cs.solve(x, xr)
                assert status == OPTIMAL
                assert_same_optimum(cost, want.cost)
                np.testing.assert_array_equal(u, want.u)


@needs_cc
def test_npc_drive_in_closed_loop_equals_exact(build):
    """The drive's loop run on the generated N = 5 solver, every step checked against ``exact``."""
    from mpcq.core.scenarios.npc_drive import initial_state

    sc, N = mpcq.load_scenario("npc-drive"), 5
    cs, mpc = build(sc, N), mpcq.MPC(sc, N)
    assert not cs.has_xref  # a tracking scenario: only the general entry point
    x = initial_state()
    prev = np.zeros(sc.m, dtype=np.int8)
    reference = np.zeros((N + 1, sc.p))
    switches = 0
    for _ in range(400):
        status, u, cost = cs.solve_general(x, reference, prev)
        want = mpc.solve(x, None, reference=reference, u_prev=prev)
        assert status == OPTIMAL
        assert_same_optimum(cost, want.cost)
        np.testing.assert_array_equal(u, want.u)
        switches += int(np.any(u[0] != prev))
        x = sc.Ad @ x + sc.Bd @ u[0]
        prev = u[0].copy()
    assert switches > 0  # the loop really moves through different patterns


@needs_cc
def test_infeasible_step_limits_and_bad_u_prev_have_their_codes(build):
    sc = Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=[[0.01]], levels=[-2, -1, 0, 1, 2], max_step=1
    )
    cs = build(sc, 2)
    status, u, cost = cs.solve_general([0.0], np.zeros((3, 1)), [2], [False])
    assert status == INFEASIBLE and cost == np.inf and not u.any()
    assert mpcq.MPC(sc, 2).solve([0.0], None, [False], reference=np.zeros((3, 1)), u_prev=[2]).status == (
        "infeasible"
    )
    status, u, cost = cs.solve_general([0.0], np.full((3, 1), 0.3), [2])
    assert status == OPTIMAL and abs(int(u[0, 0]) - 2) <= 1
    # a u_prev outside the levels: the C code refuses it (code 3); the wrapper refuses it first
    got = cs.batch(np.zeros((1, 1)), references=np.zeros((1, 3, 1)), u_prev=np.array([[3]], np.int8))
    assert got.status[0] == 3
    with pytest.raises(MpcqInputError, match="u_prev"):
        cs.solve_general([0.0], np.zeros((3, 1)), [3])


@needs_cc
@pytest.mark.parametrize("name", ["paper", "npc-drive"])
def test_a_node_budget_returns_a_feasible_sequence_never_a_false_optimum(build, name):
    sc, N = mpcq.load_scenario(name), 5
    tiny, free = build(sc, N, node_budget=N + 2), build(sc, N)
    assert tiny.node_budget == N + 2
    model = mpcq.MPC(sc, N).model
    rng = np.random.default_rng(3)
    count = 2000
    masks = rng.random((count, sc.m)) > 0.3
    if name == "paper":
        X, Xr = draw(sc, count, rng)
        got, best = tiny.batch(X, Xr, masks), free.batch(X, Xr, masks)

        def rollout(i, u):
            return model.cost(X[i], Xr[i], u)
    else:
        from mpcq.core.horizon import general_cost, instance

        X = rng.normal(scale=0.5, size=(count, sc.n))
        refs = np.zeros((count, N + 1, sc.p))
        prevs = rng.integers(-1, 2, size=(count, sc.m)).astype(np.int8)
        got = tiny.batch(X, references=refs, u_prev=prevs, available=masks)
        best = free.batch(X, references=refs, u_prev=prevs, available=masks)

        def rollout(i, u):
            return general_cost(model, instance(model, X[i], reference=refs[i], u_prev=prevs[i]), u)

    assert np.all(best.status == OPTIMAL)
    assert set(got.status.tolist()) == {OPTIMAL, BUDGET}  # the budget bites, and not always
    tol = 1e-9 * (1 + np.abs(best.cost))
    assert np.all(np.isfinite(got.cost)) and np.all(got.cost >= best.cost - tol)
    proven = got.status == OPTIMAL
    assert np.all(np.abs(got.cost[proven] - best.cost[proven]) <= tol[proven])
    np.testing.assert_array_equal(got.u[proven], best.u[proven])
    assert not np.any(got.u[np.repeat(~masks[:, None, :], N, axis=1)])  # feasible under the masks
    for i in np.flatnonzero(~proven)[:200]:  # the reported cost is the cost of the sequence returned
        assert abs(rollout(i, got.u[i]) - got.cost[i]) <= 1e-9 * (1 + abs(got.cost[i]))


def test_the_files_are_deterministic_documented_and_refuse_bad_input(tmp_path):
    sc = mpcq.load_scenario("paper")
    a, b = generate_c(sc, 3, tmp_path / "a"), generate_c("paper", 3, tmp_path / "b")
    assert [p.name for p in a] == ["mpcq_solver.h", "mpcq_solver.c", "README.md"]
    for x, y in zip(a, b, strict=True):
        assert x.read_bytes() == y.read_bytes()
    header = a[0].read_text()
    signature = (
        "int mpcq_solve(const double *x_qs, const double *x_ref, const unsigned char *available,\n"
        "               signed char *u, double *cost);"
    )
    assert signature in header and "mpcq_solve_general(" in header
    for code in ("MPCQ_OPTIMAL 0", "MPCQ_BUDGET 1", "MPCQ_INFEASIBLE 2", "MPCQ_BAD_INPUT 3"):
        assert code in header
    source = a[1].read_text()
    assert "malloc" not in source and "#include <stdlib.h>" not in source
    readme = a[2].read_text()
    assert sc.fingerprint in readme and "cc -O2 -std=c99 -c mpcq_solver.c" in readme
    other = generate_c(mpcq.load_scenario("paper-rotated"), 3, tmp_path / "c")
    assert other[1].read_bytes() != a[1].read_bytes()
    with pytest.raises(MpcqInputError, match="codegen bakes every activation pattern"):
        generate_c("ternary16", 3, tmp_path / "d")
    with pytest.raises(MpcqInputError, match="horizon"):
        generate_c(sc, 0, tmp_path / "d")
    with pytest.raises(MpcqInputError, match="node_budget"):
        generate_c(sc, 3, tmp_path / "d", node_budget=0)


@needs_cc
def test_the_readme_build_line_makes_an_object_and_the_cli_writes_the_files(tmp_path):
    from ..helpers import assert_clean_failure, run

    proc = run("codegen", "--scenario", "npc-drive", "--horizon", "5", "--out", str(tmp_path / "g"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("written:") == 3
    obj = compile_object(tmp_path / "g")
    assert obj.stat().st_size > 0
    assert_clean_failure(run("codegen", "--scenario", "ternary16", "--out", str(tmp_path / "x")), "codegen")
    assert_clean_failure(run("codegen", "--node-budget", "0", "--out", str(tmp_path / "x")), "--node-budget")


@needs_cc
def test_time_varying_c_takes_the_model_of_each_solve_and_equals_exact(tmp_path):
    """``--time-varying``: pmsm-drive N = 3 with each solve's turning Bd (random rotor angles), and
    npc-drive N = 2 with every stage's Ad, Bd and w perturbed, against MPC.solve with the same model;
    the scenario's own model (NULL) against the fixed solve."""
    from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model

    rng = np.random.default_rng(7)
    out = tmp_path / "pmsm"
    generate_c("pmsm-drive", 3, out, time_varying=True)
    c = CSolver(compile_shared(out, flags=STRICT_FLAGS), "pmsm-drive")
    assert c.time_varying and "mpcq_solve_moving(" in (out / "mpcq_solver.h").read_text()
    mpc, count, step = mpcq.MPC("pmsm-drive", 3), 400, PMSM.omega * PMSM.tau
    X = np.array([0.0, 120.0]) + rng.normal(scale=5.0, size=(count, 2))
    refs = np.tile([0.0, 120.0], (count, 4, 1))
    prevs = rng.integers(0, 2, size=(count, 3))
    angles = rng.uniform(0, 2 * np.pi, count)[:, None] + step * np.arange(3)
    Bd = pmsm_model(PMSM, angles)  # (count, 3, 2, 3): each instance's stages
    got = c.batch_moving(X, refs, prevs, Bd=Bd)
    want = [mpc.solve(X[i], reference=refs[i], u_prev=prevs[i], Bd=Bd[i]) for i in range(count)]
    assert np.all(got.status == OPTIMAL)
    np.testing.assert_array_equal(got.u, np.stack([s.u for s in want]))
    assert_same_optimum(got.cost, np.array([s.cost for s in want]))
    code, u, cost = c.solve_moving(X[0], refs[0], prevs[0])  # no model: the scenario's
    fixed = mpc.solve(X[0], reference=refs[0], u_prev=prevs[0])
    assert code == OPTIMAL and np.array_equal(u, fixed.u)
    assert abs(cost - fixed.cost) <= 1e-9 * (1 + fixed.cost)

    sc = mpcq.load_scenario("npc-drive")
    out = tmp_path / "npc"
    generate_c(sc, 2, out, time_varying=True)
    c = CSolver(compile_shared(out, flags=STRICT_FLAGS), sc)
    mpc = mpcq.MPC(sc, 2)
    for _ in range(40):
        Ad = sc.Ad + 0.01 * rng.normal(size=(2, 6, 6))
        Bdn = sc.Bd * (1 + 0.1 * rng.normal(size=(2, 6, 3)))
        w = 0.01 * rng.normal(size=(2, 6))
        x, ref, up = rng.normal(size=6), rng.normal(size=(3, 2)), rng.integers(-1, 2, size=3)
        code, u, cost = c.solve_moving(x, ref, up, Ad=Ad, Bd=Bdn, w=w)
        sol = mpc.solve(x, reference=ref, u_prev=up, Ad=Ad, Bd=Bdn, w=w)
        assert code == OPTIMAL and np.array_equal(u, sol.u) and abs(cost - sol.cost) <= 1e-9 * (1 + sol.cost)
    with pytest.raises(MpcqInputError, match="`Bd` must have shape"):
        c.solve_moving(x, ref, up, Bd=np.zeros((3, 3)))
    # the bound's state is x alone (no switching terms) or (x, u_prev); five-level channels, step
    # limits and per-step masks, every stage's model its own
    for switching in (False, True):
        sc = general_scenario(3, switching=switching, time_varying=True)
        out = tmp_path / f"general-{switching}"
        generate_c(sc, 3, out, time_varying=True)
        c = CSolver(compile_shared(out, flags=STRICT_FLAGS), sc)
        mpc = mpcq.MPC(sc, 3)
        for i in range(60):
            p = random_problem(sc, 3, rng)
            Ad = sc.Ad + 0.1 * rng.normal(size=(3, 2, 2))
            Bdn = sc.Bd * (1 + 0.3 * rng.normal(size=(3, 2, 3)))
            w = 0.05 * rng.normal(size=(3, 2))
            mask = p["available"] if i % 2 else None
            model = dict(Ad=Ad, Bd=Bdn, w=w)
            code, u, cost = c.solve_moving(p["x_qs"], p["reference"], p["u_prev"], mask, **model)
            sol = mpc.solve(p["x_qs"], None, mask, reference=p["reference"], u_prev=p["u_prev"], **model)
            assert sol.status == "optimal" and code == OPTIMAL
            np.testing.assert_array_equal(u, sol.u)
            assert_same_optimum(cost, sol.cost)
    with pytest.raises(MpcqInputError, match="time_varying = true"):
        generate_c("paper", 3, tmp_path / "paper", time_varying=True)


def test_the_baked_factors_give_the_bounds_k_and_l():
    """The C's prepare takes K_j = I - S G M- G' and L_j = G M- G' by their factors: they give
    lq_bound's K and L, with and without the augmented state of switching terms."""
    for name in ("paper", "npc-drive", "pmsm-drive"):
        sc = mpcq.load_scenario(name)
        bound = lq_bound(HorizonModel(sc, 4))
        _, _, K, L, *_ = split_model(bound.M, bound.CQP, 4)
        sgmi, mi = bound_factors(sc, bound)
        G = np.array(sc.Bd) if K.shape[1] == sc.n else np.concatenate([sc.Bd, np.eye(sc.m)])
        scale = max(1.0, np.abs(K).max(), np.abs(L).max())
        np.testing.assert_allclose(np.eye(len(G)) - sgmi @ G.T, K, atol=1e-12 * scale)
        np.testing.assert_allclose(G @ mi @ G.T, L, atol=1e-12 * scale)


@needs_cc
def test_the_generated_observer_follows_the_python_one_step_for_step(tmp_path):
    """``--observer``: a noisy closed loop from one output recorded in Python (observer + MPC), then
    replayed through mpcq_correct, mpcq_solve and mpcq_predict: the same estimates and patterns."""
    from mpcq.loop.observer import Observer

    from ..loop.test_observer import oscillator

    sc = oscillator()
    Cm, W, V = np.array([[1.0, 0.0]]), 1e-4, 4e-4
    obs = Observer.kalman(sc, Cm, W, V, disturbance=None)
    generate_c(sc, 3, tmp_path / "obs", observer=obs)
    c = CSolver(compile_shared(tmp_path / "obs", flags=STRICT_FLAGS), sc)
    assert (c.n_estimated, c.n_measured) == (2, 1)
    run = mpcq.simulate(sc, mpcq.MPC(sc, 3), [0.7, -0.2], 60, observer=obs, measurement_noise=V,
                        process_noise=W, seed=5)  # fmt: skip
    # the measurements the run saw: its estimates undo the gain (y = Cm x̂⁻ + (x̂ − x̂⁻) / L)
    x_hat, x_ref = np.zeros(2), np.array([0.7, -0.2])
    prior = np.zeros(2)
    measured = []
    for k in range(60):
        innovation = (run.x_hat[k] - prior)[0] / obs.gain[0, 0]
        y = Cm @ prior + innovation
        measured.append(y)
        x_hat = c.correct(prior, y)
        np.testing.assert_allclose(x_hat, run.x_hat[k], rtol=1e-9, atol=1e-12)
        code, u, _ = c.solve(x_hat, x_ref)
        assert code == OPTIMAL
        np.testing.assert_array_equal(u[0], run.patterns[k])
        prior = c.predict(x_hat, u[0])
        x_ref = sc.Phi @ x_ref
    np.testing.assert_allclose(prior, run.x_hat[-1], rtol=1e-9, atol=1e-12)
    # the observer alone in one C loop (what benchmarks/output_feedback.py times): the same estimates
    estimates, ns = c.observe_batch(np.zeros(2), np.array(measured), run.patterns, timed=True)
    np.testing.assert_allclose(estimates, run.x_hat[:60], rtol=1e-9, atol=1e-12)
    assert ns.shape == (60,) and np.all(ns >= 0)
    with pytest.raises(MpcqInputError, match="measurements"):
        c.observe_batch(np.zeros(2), np.zeros((3, 2)), run.patterns[:3])
    with pytest.raises(MpcqInputError, match="built for scenario"):
        generate_c("paper", 3, tmp_path / "other", observer=obs)
