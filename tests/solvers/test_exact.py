"""The exact solvers (mpcq.solvers.exact and the alphabet branch and bound): exactness at scale,
batching, warm starts, large m."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpcq
import mpcq.solvers.kernels.alphabet as alphabet_kernel
import mpcq.solvers.kernels.general as general_kernel
from mpcq.core.horizon import HorizonModel, switching_effort
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.overcomplete import ternary16
from mpcq.solvers.general import GeneralBranchAndBound, output_cost_to_go, switching_weight
from mpcq.solvers.kernels.lq import affine_cost_to_go, lq_cost_to_go

from ..helpers import random_scenario
from ..integration.behaviour import tracking_scenario


def draw(rng, count, n=2, spread=0.1):
    x_ref = rng.uniform(-1, 1, (count, n))
    return x_ref + rng.normal(scale=spread, size=(count, n)), x_ref


@pytest.mark.parametrize("horizon, count", [(1, 3000), (2, 3000), (3, 4000)])
def test_exact_equals_enumerate_on_10000_paper_instances(paper, horizon, count):
    rng = np.random.default_rng(horizon)
    X, Xr = draw(rng, count)
    masks = rng.random((count, 4)) > 0.3
    masks[: count // 2] = True  # half without dropout
    fast = mpcq.MPC(paper, horizon).solve_batch(X, Xr, available=masks)
    ref = mpcq.MPC(paper, horizon, solver="enumerate")
    for i in range(count):
        sol = ref.solve(X[i], Xr[i], available=masks[i])
        # the same canonical sequence, hence the same label and the same cost
        np.testing.assert_array_equal(fast.u[i], sol.u)
        assert fast.first[i] == sol.first
        assert abs(fast.cost[i] - sol.cost) <= 1e-12 * (1 + sol.cost)


def test_solve_batch_matches_solve(paper):
    rng = np.random.default_rng(0)
    X, Xr = draw(rng, 200)
    mpc = mpcq.MPC(paper, 3)
    batch = mpc.solve_batch(X, Xr)
    for i in range(200):
        sol = mpc.solve(X[i], Xr[i])
        np.testing.assert_array_equal(batch.u[i], sol.u)
        assert batch.cost[i] == pytest.approx(sol.cost, rel=1e-14)
        assert batch.nodes[i] == sol.nodes
    assert set(batch.status) == {"optimal"}
    # other solvers take the same entry point (looping over solve)
    slow = mpcq.MPC(paper, 3, solver="osqp-bnb").solve_batch(X[:5], Xr[:5])
    np.testing.assert_allclose(slow.cost, batch.cost[:5], rtol=1e-8)


@pytest.mark.parametrize("horizon", [5, 6, 7, 8])
def test_exact_agrees_with_scip_at_long_horizons(paper, horizon):
    rng = np.random.default_rng(horizon)
    X, Xr = draw(rng, 3, spread=0.05)
    exact, scip = mpcq.MPC(paper, horizon), mpcq.MPC(paper, horizon, solver="scip")
    for i in range(3):
        a, b = exact.solve(X[i], Xr[i]), scip.solve(X[i], Xr[i])
        assert a.status == b.status == "optimal"
        assert a.cost == pytest.approx(b.cost, rel=1e-8)


def test_exact_agrees_with_scip_on_random_systems_at_horizon_5():
    for seed in (1, 2):
        sc = random_scenario(seed, n=3, m=4, integer_b=True)
        rng = np.random.default_rng(seed)
        X, Xr = draw(rng, 2, n=3, spread=0.05)
        exact, scip = mpcq.MPC(sc, 5), mpcq.MPC(sc, 5, solver="scip")
        for i in range(2):
            assert exact.solve(X[i], Xr[i]).cost == pytest.approx(scip.solve(X[i], Xr[i]).cost, rel=1e-8)


def test_sixteen_channels_fall_back_to_sphere_decoding():
    sc = ternary16()
    exact = mpcq.MPC(sc, 3)
    assert exact.method == "sphere"
    scip = mpcq.MPC(sc, 3, solver="scip")
    rng = np.random.default_rng(1)
    X, Xr = draw(rng, 4, n=3, spread=0.05)
    mask = np.ones(16, bool)
    mask[[2, 7, 11]] = False
    for i in range(4):
        for available in (None, mask):
            a, b = exact.solve(X[i], Xr[i], available), scip.solve(X[i], Xr[i], available)
            assert a.status == b.status == "optimal"
            assert a.cost == pytest.approx(b.cost, rel=1e-8)
            if available is not None:
                assert np.all(a.u[:, ~mask] == 0)
    with pytest.raises(mpcq.MpcqInputError, match="too many to enumerate"):
        mpcq.MPC(sc, 3, solver="alphabet-bnb")


@settings(max_examples=60, deadline=None)
@given(
    x=st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4),
    horizon=st.integers(1, 4),
    solver=st.sampled_from(["exact", "sphere"]),
    mask=st.lists(st.booleans(), min_size=4, max_size=4),
)
def test_reported_cost_is_j_of_u(paper, x, horizon, solver, mask):
    mpc = mpcq.MPC(paper, horizon, solver=solver)
    sol = mpc.solve(x[:2], x[2:], available=mask)
    assert sol.cost == pytest.approx(mpc.cost(x[:2], x[2:], sol.u), rel=1e-12, abs=1e-14)


def test_closed_loop_warm_start_changes_nothing_but_work(paper):
    """simulate() seeds each solve with the shifted previous solution: same moves, fewer nodes."""
    mpc = mpcq.MPC(paper, 6)
    warm = mpcq.simulate(paper, mpc, x0=[0.0, 1.0], steps=60)
    x_ref, x_qs = warm.x_ref, warm.x_qs
    cold_nodes = warm_nodes = 0
    shifted = None
    for k in range(60):
        a = mpc.solve(x_qs[k], x_ref[k])
        b = mpc.solve(x_qs[k], x_ref[k], warm_start=shifted)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.first == warm.labels[k]
        cold_nodes += a.nodes
        warm_nodes += b.nodes
        shifted = np.vstack([b.u[1:], np.zeros((1, 4), np.int8)])
    assert warm_nodes <= cold_nodes


@pytest.mark.parametrize("peer", ["gurobi", "daqp"])
def test_optional_peers_agree_with_exact(paper, peer):
    pytest.importorskip({"gurobi": "gurobipy", "daqp": "daqp"}[peer])
    rng = np.random.default_rng(8)
    for horizon in (1, 2, 3):
        exact, other = mpcq.MPC(paper, horizon), mpcq.MPC(paper, horizon, solver=peer)
        X, Xr = draw(rng, 40, spread=0.05)
        for i in range(40):
            mask = None if i % 2 else rng.random(4) > 0.3
            a, b = exact.solve(X[i], Xr[i], mask), other.solve(X[i], Xr[i], mask)
            assert b.status == "optimal"
            assert a.cost == pytest.approx(b.cost, rel=1e-8)


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_first_move_costs_by_enumeration(paper, horizon):
    """min over first moves is J*, and each entry is the best cost with that first move."""
    rng = np.random.default_rng(horizon)
    X, Xr = draw(rng, 30)
    masks = rng.random((30, 4)) > 0.3
    mpc = mpcq.MPC(paper, horizon)
    table = mpc.first_move_costs(X, Xr, available=masks)
    ref = mpcq.MPC(paper, horizon, solver="enumerate")
    full = paper.alphabet()
    for b in range(30):
        sol = ref.solve(X[b], Xr[b], available=masks[b])
        assert table[b].min() == pytest.approx(sol.cost, rel=1e-12)
        al = paper.alphabet(masks[b])
        assert np.all(np.isinf(np.delete(table[b], al.labels)))
        for label in al.labels[:: max(1, len(al) // 5)]:
            # brute force with u_0 fixed to that direction's cheapest available pattern
            import itertools

            pats = al.patterns
            first = pats[al.position(label)]
            best = min(
                ref.cost(X[b], Xr[b], np.vstack([first, *rest]))
                for rest in itertools.product(pats, repeat=horizon - 1)
            )
            assert table[b, label] == pytest.approx(best, rel=1e-12)
    assert full.zero_label in range(table.shape[1])
    # one chosen first move per row, unavailable ones cost inf
    labels = rng.integers(0, table.shape[1], 30)
    np.testing.assert_allclose(
        mpc.first_move_cost(X, Xr, labels, available=masks), table[np.arange(30), labels], rtol=1e-12
    )


def lq_affine_oracle(Ad, Bd, R, C, Q, P, S, g, ref):
    """``(s, c)`` of ``V_j(x) = xᵀS_jx + 2s_jᵀx + c_j`` in numpy, by completing the square at each
    step around ``h = S_{j+1} g_j + s_{j+1}`` (``M⁺`` recomputed; not the kernels' ``T``/``K``/``L``
    form): ``V_j(x) = (Cx − r_j)ᵀQ(Cx − r_j) + min_u [uᵀRu + V_{j+1}(Ad x + g_j + Bd u)]``."""
    N, n = g.shape
    s, c = np.zeros((N + 1, n)), np.zeros(N + 1)
    s[N], c[N] = -C.T @ P @ ref[N], ref[N] @ P @ ref[N]
    for j in range(N - 1, -1, -1):
        gain = Bd @ np.linalg.pinv(R + Bd.T @ S[j + 1] @ Bd, hermitian=True) @ Bd.T
        h = S[j + 1] @ g[j] + s[j + 1]
        s[j] = Ad.T @ (h - S[j + 1] @ gain @ h) - C.T @ Q @ ref[j]
        c[j] = ref[j] @ Q @ ref[j] + g[j] @ S[j + 1] @ g[j] + 2 * s[j + 1] @ g[j] + c[j + 1] - h @ gain @ h
    return s, c


def test_compiled_bound_equals_a_numpy_oracle():
    """Both kernels' affine LQ bound (kernels.lq.affine_cost_to_go) against the numpy oracle: the
    alphabet search's error form (A != 0, drifts, r = 0) and the general kernel's state space
    (an output matrix, a reference and affine terms)."""
    sc = random_scenario(9, n=3, m=4)
    N = 4
    model = HorizonModel(sc, N)
    solver = mpcq.MPC(sc, N, solver="alphabet-bnb")._solver
    S = lq_cost_to_go(sc.Ad, sc.Bd, sc.Q, sc.P, sc.R, N)[0]
    no_ref = np.zeros((N + 1, 3))
    rng = np.random.default_rng(0)
    for _ in range(5):
        x_qs, x_ref = rng.normal(size=3), rng.normal(size=3)
        err0, w, s, c = np.zeros(3), np.zeros((N, 3)), np.zeros((N + 1, 3)), np.zeros(N + 1)
        alphabet_kernel.prepare(x_qs, x_ref, *solver._consts, err0, w, s, c)
        s_ref, c_ref = lq_affine_oracle(sc.Ad, sc.Bd, sc.R, np.eye(3), sc.Q, sc.P, S, w, no_ref)
        np.testing.assert_allclose(w, model.drift(x_ref), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(s, s_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(c, c_ref, rtol=1e-10, atol=1e-12)
        # the error form is the general recursion with C = I, r = 0, g = w: the same bits
        T, K, L = solver._consts[1:4]
        s_gen, c_gen = np.zeros_like(s), np.zeros_like(c)
        affine_cost_to_go(sc.Ad, T, K, L, w, s_gen, c_gen, np.eye(3), sc.Q, sc.P, no_ref)
        np.testing.assert_array_equal(s_gen, s)
        np.testing.assert_array_equal(c_gen, c)
    drive = mpcq.load_scenario("pmsm-drive")  # no switching terms: the bound's state is x
    settings = {k: v for k, v in drive.to_dict().items() if k != "S1"}
    drive = Scenario.from_matrices(**settings | {"R": 0.01 * np.eye(3)})
    N = 3
    model = HorizonModel(drive, N)
    solver = GeneralBranchAndBound(model)
    S = output_cost_to_go(model)[0]
    E, F, _, IW, _ = general_kernel.workspace(N, drive.n, drive.p, 8)
    for _ in range(5):
        ref = rng.normal(size=(N + 1, drive.p))
        g = rng.normal(size=(N, drive.n))
        general_kernel.prepare(ref, g, solver._M, solver._CQP, E, F, IW)
        parts = general_kernel.split_workspace(E, F, IW, N)  # (xs, sv, y, Sy, sc, ...)
        sv, c = parts[1], parts[4]
        s_ref, c_ref = lq_affine_oracle(drive.Ad, drive.Bd, drive.R, drive.Cmat, drive.Q, drive.P, S, g, ref)
        scale = 1 + np.abs(c_ref).max()
        np.testing.assert_allclose(sv, s_ref, rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(c, c_ref, rtol=1e-9, atol=1e-9 * scale)


def augmented_lq_oracle(Ad, Bd, C, Q, P, R, W, g, ref):
    """``(S, s, c)`` of ``V_j(z) = zᵀS_jz + 2s_jᵀz + c_j`` over ``z = (x, u_prev)`` in numpy, derived
    apart from the kernels' increment form: the input ``u`` itself, with the switching weight as a
    cross term, ``V_j(z) = (Cx − r_j)ᵀQ(Cx − r_j) + min_u [uᵀRu + (u − p)ᵀW(u − p) + V_{j+1}(Ax + Bu +
    g_j, u)]`` by completing the square over the joint ``(z, u)``."""
    N, n = g.shape
    m = Bd.shape[1]
    nz = n + m
    S, s, c = np.zeros((N + 1, nz, nz)), np.zeros((N + 1, nz)), np.zeros(N + 1)
    S[N, :n, :n] = C.T @ P @ C
    s[N, :n] = -C.T @ P @ ref[N]
    c[N] = ref[N] @ P @ ref[N]
    Fz = np.zeros((nz, nz))
    Fz[:n, :n] = Ad
    Gz = np.vstack([Bd, np.eye(m)])
    for j in range(N - 1, -1, -1):
        h = np.concatenate([g[j], np.zeros(m)])
        Lzz = np.zeros((nz, nz))
        Lzz[:n, :n] = C.T @ Q @ C
        Lzz[n:, n:] = W
        Lzu = np.vstack([np.zeros((n, m)), -W])
        Hzz = Lzz + Fz.T @ S[j + 1] @ Fz
        Hzu = Lzu + Fz.T @ S[j + 1] @ Gz
        Huu = R + W + Gz.T @ S[j + 1] @ Gz
        lin = S[j + 1] @ h + s[j + 1]
        hz = np.concatenate([-C.T @ Q @ ref[j], np.zeros(m)]) + Fz.T @ lin
        hu = Gz.T @ lin
        inv = np.linalg.pinv(Huu, hermitian=True)
        S[j] = Hzz - Hzu @ inv @ Hzu.T
        s[j] = hz - Hzu @ inv @ hu
        c[j] = ref[j] @ Q @ ref[j] + h @ S[j + 1] @ h + 2 * s[j + 1] @ h + c[j + 1] - hu @ inv @ hu
    return S, s, c


@pytest.mark.parametrize("name", ["npc-drive", "pmsm-drive"])
def test_switching_bound_is_the_augmented_cost_to_go(name):
    """With switching terms the general kernel bounds by the LQ cost-to-go of (x, u_prev) with the
    switching weight (solvers.general.lq_bound, in increments, the input cost carried by the next
    state): equal to an oracle that minimises over u with the weight as a cross term, on the
    scenario's model (S) and for random references and affine terms (s, c; prepare); with a coupled
    R on npc-drive's copy so that the input cost is not zero."""
    sc = mpcq.load_scenario(name)
    if name == "npc-drive":
        sc = Scenario.from_matrices(**sc.to_dict() | {"R": 0.02 * np.eye(sc.m) + 0.01})
    N = 3
    model = HorizonModel(sc, N)
    solver = GeneralBranchAndBound(model)
    W = switching_weight(sc)
    rng = np.random.default_rng(1)
    n, m = sc.n, sc.m
    E, F, _, IW, _ = general_kernel.workspace(N, n + m, sc.p, 4)
    for _ in range(5):
        ref = rng.normal(size=(N + 1, sc.p))
        g = rng.normal(size=(N, n))
        S_ref, s_ref, c_ref = augmented_lq_oracle(sc.Ad, sc.Bd, sc.Cmat, sc.Q, sc.P, sc.R, W, g, ref)
        gz = np.concatenate([g, np.zeros((N, m))], axis=1)
        general_kernel.prepare(ref, gz, solver._M, solver._CQP, E, F, IW)
        parts = general_kernel.split_workspace(E, F, IW, N)
        scale = 1 + np.abs(c_ref).max()
        # S_0 also carries u_prev's own input cost, which no solve pays: the search reads S_1..S_N
        np.testing.assert_allclose(solver._S[1:], S_ref[1:], rtol=1e-9, atol=1e-9 * np.abs(S_ref).max())
        np.testing.assert_allclose(parts[1], s_ref, rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(parts[4], c_ref, rtol=1e-9, atol=1e-9 * scale)


def test_switching_weight_bounds_the_switching_effort():
    """ΔuᵀWΔu <= ΔuᵀSΔu + s1ᵀ|Δu| on every move between levels (and equal on a two-level leg's)."""
    sc = Scenario.from_matrices(
        A=[[0.0, 1.0], [-1.0, -0.5]], B=np.eye(2), C=np.eye(2), Q=np.eye(2), P=np.eye(2), R=np.zeros((2, 2)),
        levels=[(-1, 0, 1), (0, 1, 3)], S=[[0.2, 0.1], [0.1, 0.3]], S1=[1.0, 0.7], h=0.1,
        allow_singular_R=True,
    )  # fmt: skip
    W = switching_weight(sc)
    grid = np.array([(a, b) for a in sc.levels[0] for b in sc.levels[1]], float)
    delta = (grid[:, None, :] - grid[None, :, :]).reshape(-1, 2)
    quadratic = np.einsum("ki,ij,kj->k", delta, W, delta)
    np.testing.assert_array_less(quadratic, switching_effort(sc, delta) + 1e-12)
    legs = mpcq.load_scenario("pmsm-drive")
    np.testing.assert_allclose(switching_weight(legs), np.diag(legs.S1))


@pytest.mark.parametrize(
    ("name", "horizon", "count"),
    [("pmsm-drive", 1, 60), ("pmsm-drive", 2, 60), ("pmsm-drive", 3, 40), ("npc-drive", 2, 40),
     ("binary-neuromimetic", 2, 60), ("tracking-example", 3, 40), ("time-order ties", 2, 100),
     ("time-order ties", 3, 100)],
)  # fmt: skip
def test_general_search_is_canonical_where_it_skips_its_second_pass(name, horizon, count):
    # the search ends after pass 0 where nothing it cut is within the tolerance of J*: the answer
    # must still be enumerate's (the lexicographically smallest optimal sequence) on scenarios full
    # of ties (a bridge's zero vectors, redundant channels, moves whose order in time does not
    # matter), with u_prev and, where pattern-labelled, a model of the solve's own. On the last
    # scenario a search that always skipped pass 1 differs from enumerate on a third of the trials.
    sc = {"tracking-example": tracking_scenario, "time-order ties": _time_order_ties}.get(
        name, lambda: mpcq.load_scenario(name)
    )()
    rng = np.random.default_rng(horizon)
    exact, brute = mpcq.MPC(sc, horizon), mpcq.MPC(sc, horizon, solver="enumerate")
    levels = [np.asarray(lv) for lv in sc.levels]
    skipped = 0
    for trial in range(count):
        keys = {
            "reference": rng.normal(scale=3.0, size=(horizon + 1, sc.p)) * (trial % 3 != 0),
            "u_prev": np.array([rng.choice(lv) for lv in levels]),
        }
        if sc.pattern_labels and trial % 2:
            keys["Bd"] = sc.Bd + rng.normal(scale=0.05 * np.abs(sc.Bd).max(), size=(horizon, sc.n, sc.m))
        x = rng.normal(scale=3.0, size=sc.n)
        a, b = exact.solve(x, **keys), brute.solve(x, **keys)
        assert a.status == b.status == "optimal"
        np.testing.assert_array_equal(a.u, b.u, err_msg=f"{name} N={horizon} trial {trial}")
        assert a.cost == pytest.approx(b.cost, rel=1e-9, abs=1e-12)
        skipped += a.nodes < 2 * horizon
        # an incumbent (an optimal sequence, or any one) changes the work, never the answer
        other = np.random.default_rng(1000 + trial)  # apart, so the instances above stay as drawn
        drawn = np.array([[other.choice(lv) for lv in levels] for _ in range(horizon)])
        warm = b.u if trial % 4 == 1 else drawn
        np.testing.assert_array_equal(exact.solve(x, warm_start=warm, **keys).u, b.u)
    assert skipped  # the skip was taken on some of them


def _time_order_ties() -> Scenario:
    """An integrator with a terminal cost only: the same moves in another order in time cost the
    same, while the bounds after their first steps differ (ties pass 0 alone gets wrong)."""
    return Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[1.0, 2.0, -1.5]], h=0.1, C=[[1.0]], Q=[[0.0]], P=[[1.0]], R=0.1 * np.eye(3),
        levels=[[0, 1], [0, 1], [-1, 0, 1]], name="time-order-ties",
    )  # fmt: skip
