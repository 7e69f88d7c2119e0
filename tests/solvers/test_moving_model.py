"""A model passed to the solve (docs/design.md §7): the answers of a scenario built with that model,
held or per stage, against brute force, rebuilt scenarios and SCIP; one-line refusals."""

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model
from mpcq.solvers.general import SLICE
from mpcq.solvers.kernels.lq import (
    cost_to_go,
    directions_by_product,
    lq_cost_to_go,
    product_pays,
    stage_directions,
    switching_cost_to_go,
    symmetric_ginv,
)


def _rebuilt(sc: Scenario, Ad, Bd, w=None) -> Scenario:
    data = {k: v for k, v in sc.to_dict().items() if k not in ("A", "B", "Ad", "Bd", "w")}
    return Scenario.from_matrices(**data, Ad=Ad, Bd=Bd, w=w)


@pytest.fixture(scope="module")
def drive():
    return mpcq.load_scenario("npc-drive")


def test_a_held_model_gives_the_answer_of_the_scenario_built_with_it(drive):
    rng = np.random.default_rng(0)
    N = 2
    mpc = mpcq.MPC(drive, N)
    for _ in range(4):
        Ad = drive.Ad + 0.01 * rng.normal(size=drive.Ad.shape)
        Bd = drive.Bd * (1 + 0.1 * rng.normal(size=drive.Bd.shape))
        x, ref = rng.normal(size=drive.n), rng.normal(size=(N + 1, drive.p))
        sol = mpc.solve(x, reference=ref, Ad=Ad, Bd=Bd)
        rebuilt = mpcq.MPC(_rebuilt(drive, Ad, Bd), N).solve(x, reference=ref)
        assert sol.status == rebuilt.status == "optimal"
        np.testing.assert_array_equal(sol.u, rebuilt.u)
        assert sol.cost == pytest.approx(rebuilt.cost, rel=1e-9)


def test_per_stage_models_equal_brute_force_and_scip(drive):
    rng = np.random.default_rng(1)
    N = 3
    exact, brute = mpcq.MPC(drive, N), mpcq.MPC(drive, N, solver="enumerate")
    scip = mpcq.MPC(drive, N, solver="scip")
    for trial in range(6):
        Ad = drive.Ad + 0.01 * rng.normal(size=(N, *drive.Ad.shape))
        Bd = drive.Bd * (1 + 0.2 * rng.normal(size=(N, *drive.Bd.shape)))
        keys = dict(
            reference=rng.normal(size=(N + 1, drive.p)),
            u_prev=rng.integers(-1, 2, size=drive.m),
            Ad=Ad,
            Bd=Bd,
            w=0.1 * rng.normal(size=(N, drive.n)),
        )
        x = rng.normal(size=drive.n)
        a, b = exact.solve(x, **keys), brute.solve(x, **keys)
        assert a.status == b.status == "optimal"
        np.testing.assert_array_equal(a.u, b.u)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        assert exact.cost(x, None, a.u, **keys) == pytest.approx(a.cost, rel=1e-12)
        if trial < 2:
            s = scip.solve(x, **keys)
            assert s.status == "optimal" and s.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)


def test_a_time_varying_scenario_takes_a_moving_bd_and_labels_by_pattern():
    paper = mpcq.load_scenario("paper")
    sc = Scenario.from_matrices(**paper.to_dict(), time_varying=True)
    assert sc.pattern_labels and not sc.standard and len(sc.alphabet()) == 81
    rng = np.random.default_rng(2)
    N = 2
    exact, brute = mpcq.MPC(sc, N), mpcq.MPC(sc, N, solver="enumerate")
    for _ in range(4):
        Bd = paper.Bd * (1 + 0.3 * rng.normal(size=(N, *paper.Bd.shape)))
        x, xr = rng.normal(size=2), rng.normal(size=2)
        a, b = exact.solve(x, xr, Bd=Bd), brute.solve(x, xr, Bd=Bd)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
    batch = exact.solve_batch(rng.normal(size=(3, 2)), rng.normal(size=(3, 2)), Bd=paper.Bd * 1.1)
    assert list(batch.status) == ["optimal"] * 3


def test_an_ad_or_w_moves_on_any_scenario_and_solve_batch_takes_one_per_instance():
    paper = mpcq.load_scenario("paper")
    rng = np.random.default_rng(3)
    N = 3
    mpc = mpcq.MPC(paper, N)
    X, Xr = rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    Ad = paper.Ad + 0.02 * rng.normal(size=(4, N, 2, 2))
    batch = mpc.solve_batch(X, Xr, Ad=Ad)
    for b in range(4):
        one = mpc.solve(X[b], Xr[b], Ad=Ad[b])
        rebuilt = mpcq.MPC(_rebuilt(paper, Ad[b][0], paper.Bd), N)
        if np.allclose(Ad[b], Ad[b][0]):
            np.testing.assert_array_equal(one.u, rebuilt.solve(X[b], Xr[b]).u)
        np.testing.assert_array_equal(batch.u[b], one.u)
        brute = mpcq.MPC(paper, N, solver="enumerate").solve(X[b], Xr[b], Ad=Ad[b])
        assert one.cost == pytest.approx(brute.cost, rel=1e-9)


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        ({"Bd": np.ones((2, 4))}, "labels its moves by their direction"),
        ({"Ad": np.ones((3, 3))}, r"`Ad` must have shape \(2, 2\)"),
        ({"Ad": np.ones((5, 2, 2))}, "one per stage of the N=3 horizon"),
        ({"Ad": np.full((2, 2), np.nan)}, "`Ad` contains NaN"),
        ({"w": [1e300, 0.0]}, "would overflow"),
    ],
)
def test_bad_models_are_refused_in_one_line(keys, message):
    with pytest.raises(MpcqInputError, match=message):
        mpcq.MPC("paper", 3).solve([0.1, 0.0], [0.2, 0.0], **keys)


def test_solvers_of_the_scenarios_own_model_refuse_one_passed_to_the_solve(drive):
    with pytest.raises(MpcqInputError, match="needs exact, enumerate or scip"):
        mpcq.MPC(drive, 2, solver="highs").solve(np.zeros(6), reference=np.zeros((3, 2)), Ad=drive.Ad)


def test_the_compiled_generalised_inverse_and_recursion_against_numpy():
    rng = np.random.default_rng(4)
    for m, rank in ((1, 1), (1, 0), (3, 3), (3, 2), (4, 1), (6, 4), (6, 6), (5, 0)):
        F = rng.normal(size=(m, rank))
        A = F @ F.T
        out, scratch, perm = np.zeros((m, m)), np.zeros((m, m)), np.zeros(m, np.int64)
        assert symmetric_ginv(A, out, scratch, perm) == rank
        np.testing.assert_allclose(out, out.T, atol=0)
        np.testing.assert_allclose(A @ out @ A, A, atol=1e-10 * max(1.0, np.abs(A).max()))
        if rank == m:
            np.testing.assert_allclose(out, np.linalg.inv(A), rtol=1e-8, atol=1e-10)
        # what the recursion takes from it: bᵀGb for b in A's range, the pseudo-inverse's value
        b = A @ rng.normal(size=m)
        np.testing.assert_allclose(
            b @ out @ b, b @ np.linalg.pinv(A, hermitian=True) @ b, rtol=1e-8, atol=1e-12
        )
    # a bridge's three legs with R = 0: the common mode is exactly in the null space
    B = np.array([[2.0, -1.0, -1.0], [0.0, np.sqrt(3.0), -np.sqrt(3.0)]]) / 3.0
    A = B.T @ np.diag([4.0, 5.0]) @ B
    out, scratch, perm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3, np.int64)
    assert symmetric_ginv(A, out, scratch, perm) == 2
    np.testing.assert_allclose(B @ out @ B.T, B @ np.linalg.pinv(A, hermitian=True) @ B.T, atol=1e-12)
    # the recursion is the LQ optimum: V_0(x) = min over real inputs of the horizon cost
    n, m, N = 3, 2, 4
    Ad, Bd = rng.normal(size=(N, n, n)) * 0.5, rng.normal(size=(N, n, m))
    Q, P, R = np.eye(n), 2 * np.eye(n), 0.1 * np.eye(m)
    S = lq_cost_to_go(Ad, Bd, Q, P, R, N)[0]
    x0 = rng.normal(size=n)
    # condensed: x_j = Φ_j x0 + Σ Γ_ji u_i
    Phi = [np.eye(n)]
    for j in range(N):
        Phi.append(Ad[j] @ Phi[-1])
    G = np.zeros(((N + 1) * n, N * m))
    for j in range(1, N + 1):
        for i in range(j):
            M = Bd[i]
            for k in range(i + 1, j):
                M = Ad[k] @ M
            G[j * n : (j + 1) * n, i * m : (i + 1) * m] = M
    W = np.kron(np.eye(N + 1), Q)
    W[N * n :, N * n :] = P
    z = np.concatenate([p @ x0 for p in Phi])
    H = G.T @ W @ G + np.kron(np.eye(N), R)
    f = G.T @ W @ z
    best = z @ W @ z - f @ np.linalg.solve(H, f)
    assert x0 @ S[0] @ x0 == pytest.approx(best, rel=1e-9)


def test_the_switching_recursion_equals_the_dense_one_on_the_augmented_state():
    """switching_cost_to_go takes F = [[A, B], [0, I]] and G = [[B], [I]] through A and B: the same
    S, T, K, L as cost_to_go on the dense augmented model, per stage and held, with a singular
    increment weight (a bridge with only a 1-norm on some legs) and a definite one."""
    rng = np.random.default_rng(11)
    n, m, N = 2, 3, 4
    for weight in (np.diag([0.3, 0.0, 0.1]), 0.2 * np.eye(m) + 0.05):
        for Ad, Bd in (
            (rng.normal(size=(N, n, n)) * 0.6, rng.normal(size=(N, n, m))),
            (rng.normal(size=(n, n)) * 0.6, rng.normal(size=(n, m))),
        ):
            Ads = np.broadcast_to(Ad, (N, n, n)) if Ad.ndim == 2 else Ad
            Bds = np.broadcast_to(Bd, (N, n, m)) if Bd.ndim == 2 else Bd
            F = np.zeros((N, n + m, n + m))
            G = np.zeros((N, n + m, m))
            F[:, :n, :n], F[:, :n, n:], F[:, n:, n:] = Ads, Bds, np.eye(m)
            G[:, :n], G[:, n:] = Bds, np.eye(m)
            Wx, Wn = np.zeros((n + m, n + m)), np.zeros((n + m, n + m))
            Wx[:n, :n], Wn[:n, :n] = np.eye(n), 2 * np.eye(n)
            Wx[n:, n:] = Wn[n:, n:] = 0.01 * np.eye(m)
            dense = [np.zeros((N + 1, n + m, n + m))] + [np.zeros((N, n + m, n + m)) for _ in range(3)]
            cost_to_go(F, G, Wx, Wn, weight, *dense)
            fast = [np.zeros_like(a) for a in dense]
            switching_cost_to_go(Ad, Bd, Wx, Wn, weight, *fast)
            for got, want in zip(fast, dense, strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_read_only_models_are_taken(drive):
    """Arrays a user cannot write (e.g. zero-copy views of a Parquet column) are solved as any other."""
    Ad, Bd = np.repeat(drive.Ad[None], 2, 0), np.repeat(drive.Bd[None], 2, 0)
    Ad.flags.writeable = Bd.flags.writeable = False
    mpc, ref = mpcq.MPC(drive, 2), np.ones((3, drive.p))
    moving = mpc.solve(np.zeros(drive.n), reference=ref, Ad=Ad, Bd=Bd)
    fixed = mpc.solve(np.zeros(drive.n), reference=ref)
    np.testing.assert_array_equal(moving.u, fixed.u)
    assert moving.cost == pytest.approx(fixed.cost, rel=1e-12)


def test_a_sliced_moving_solve_equals_the_one_call_solve():
    """A solve with a time limit runs its search in slices of nodes (the clock checked between them):
    on pmsm-drive far from its reference at N = 10 (tens of thousands of nodes, with the switching
    bound's augmented state) the sliced solves reach the one-call solve's sequence, cost and node
    count; a limit too short for the first slice says time_limit with a sequence no better than it."""
    sc = mpcq.load_scenario("pmsm-drive")
    N = 10
    rng = np.random.default_rng(5)
    target = np.array([PMSM.i_d_ref, PMSM.i_q_ref])
    ref = np.tile(target, (N + 1, 1))
    whole, sliced, rushed = (
        mpcq.MPC(sc, N),
        mpcq.MPC(sc, N, time_limit=60.0),
        mpcq.MPC(sc, N, time_limit=1e-6),
    )
    hard = 0
    for _ in range(4):
        x, prev = target + rng.uniform(-100, 100, 2), rng.integers(0, 2, 3)
        Bd = pmsm_model(PMSM, rng.uniform(0, 6) + PMSM.omega * PMSM.tau * np.arange(N))
        a = whole.solve(x, reference=ref, u_prev=prev, Bd=Bd)
        b = sliced.solve(x, reference=ref, u_prev=prev, Bd=Bd)
        assert a.status == b.status == "optimal"
        assert np.array_equal(a.u, b.u) and a.cost == b.cost and a.nodes == b.nodes
        if a.nodes > 2 * SLICE:  # more than the first slice: the sliced solve continued
            hard += 1
            c = rushed.solve(x, reference=ref, u_prev=prev, Bd=Bd)
            assert c.status == "time_limit" and c.cost >= a.cost * (1 - 1e-12)
    assert hard >= 2


def _pmsm_solve_keys() -> dict:
    N = 3
    return {
        "x_qs": np.array([PMSM.i_d_ref, PMSM.i_q_ref]),
        "reference": np.tile([PMSM.i_d_ref, PMSM.i_q_ref], (N + 1, 1)),
        "u_prev": np.array([0, 1, 1]),
        "Bd": pmsm_model(PMSM, 0.4 + 0.01 * np.arange(N)),
        "Ad": np.tile(mpcq.load_scenario("pmsm-drive").Ad, (N, 1, 1)),
        "w": np.zeros((N, 2)),
    }


@pytest.mark.parametrize(
    ("culprit", "entry", "value", "message"),
    [
        ("x_qs", (1,), np.nan, "x_qs contains NaN or infinite"),
        ("x_qs", (0,), 1e200, "x_qs is too large"),
        ("reference", (2, 1), np.inf, "reference contains NaN or infinite"),
        ("reference", (0, 0), -1e200, "reference is too large"),
        ("Bd", (1, 0, 2), np.nan, "`Bd` contains NaN"),
        ("Bd", (2, 1, 0), 1e13, "`Bd` has entries up to 1e\\+13"),
        ("Ad", (0, 1, 1), -np.inf, "`Ad` contains NaN"),
        ("w", (2, 0), np.nan, "`w` contains NaN"),
    ],
)
def test_each_bad_value_of_a_moving_solve_is_named_in_one_line(culprit, entry, value, message):
    # the values of x, the reference and the model are checked in one compiled pass; where it
    # fails, the line still names the array at fault
    keys = _pmsm_solve_keys()
    mpc = mpcq.MPC("pmsm-drive", 3)
    good = mpc.solve(**keys)
    assert good.status == "optimal"
    keys[culprit] = keys[culprit].astype(float)
    keys[culprit][entry] = value
    with pytest.raises(MpcqInputError, match=message) as err:
        mpc.solve(**keys)
    assert "\n" not in str(err.value)


def test_label_quadratics_by_the_product_equal_the_quadratic_forms():
    # npc-drive's sizes (27 three-level patterns on the 9-entry (x, u_prev)) take the product,
    # pmsm-drive's (8 on 5) the forms; both give the same moves and, up to rounding, the same dSd
    rng = np.random.default_rng(7)
    for n, m, K, N, product in ((9, 3, 27, 3, True), (5, 3, 8, 2, False), (12, 4, 81, 2, True)):
        assert product_pays(np.full(N, K), n, m) == product
        levels = np.array(np.meshgrid(*[[-1, 0, 1]] * m)).reshape(m, -1).T[:K]
        pat = np.ascontiguousarray(np.broadcast_to(levels, (N, K, m)), dtype=np.int8)
        cnt = np.full(N, K, dtype=np.int64)
        G = rng.normal(size=(N, n, m))
        F = rng.normal(size=(N + 1, n, n))
        S = np.einsum("jab,jcb->jac", F, F)
        by_forms = (np.zeros((N, K, n)), np.zeros((N, K)))
        by_product = (np.zeros((N, K, n)), np.zeros((N, K)))
        stage_directions(G, pat, cnt, S, *by_forms)
        directions_by_product(G, pat, cnt, S, *by_product)
        np.testing.assert_array_equal(by_product[0], by_forms[0])
        np.testing.assert_allclose(by_product[1], by_forms[1], rtol=1e-12, atol=1e-12)
        want = np.einsum("jka,jab,jkb->jk", by_forms[0], S[1:], by_forms[0])
        np.testing.assert_allclose(by_product[1], want, rtol=1e-12, atol=1e-12)
