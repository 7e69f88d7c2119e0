"""The compiled entry points of the alphabet search and of the general class's branch and
bound: one packed call per decision, the sliced path of a time limit and the lean ``Solution`` give
exactly what the plain path gives."""

import dataclasses

import numpy as np
import pytest

import mpcq
from mpcq.core.horizon import HorizonModel, instance
from mpcq.loop.mpc import Solution, _solution
from mpcq.solvers import bnb, general
from mpcq.solvers.base import Deadline

from ..helpers import random_scenario


def cases(sc, N, count, seed):
    """States, (N, m) masks (some none, some one mask held, some per step) and warm starts."""
    rng = np.random.default_rng(seed)
    x_ref = rng.uniform(-1, 1, (count, sc.n))
    X = x_ref + rng.normal(scale=0.1, size=(count, sc.n))
    out = []
    for i in range(count):
        kind = i % 3
        masks = None if kind == 0 else np.broadcast_to(rng.random(sc.m) < 0.7, (N, sc.m)).copy()
        if kind == 2:
            masks = rng.random((N, sc.m)) < 0.7
        warm = rng.integers(-1, 2, (N, sc.m)).astype(np.int8) if i % 2 else None
        if warm is not None and masks is not None:
            warm = np.where(masks, warm, 0).astype(np.int8)
        out.append((X[i], x_ref[i], masks, warm))
    return out


@pytest.mark.parametrize(
    "scenario, N", [("paper", 3), (random_scenario(1), 3), (random_scenario(2, n=2, m=4), 4)]
)
def test_sliced_search_equals_the_one_call(monkeypatch, scenario, N):
    """With a time limit the search runs in slices (here of one node) through ``resume`` and
    ``conclude``: the same sequence, cost, label and node count as the single compiled call."""
    sc = mpcq.load_scenario(scenario)
    model = HorizonModel(sc, N)
    whole = bnb.AlphabetBranchAndBound(model, lattice=False)
    sliced = bnb.AlphabetBranchAndBound(model, lattice=False)
    for x, xr, masks, warm in cases(sc, N, 60, seed=N):
        a = whole.solve(x, xr, masks, Deadline(None), warm)
        monkeypatch.setattr(bnb, "SLICE", 1)
        b = sliced.solve(x, xr, masks, Deadline(60.0), warm)
        monkeypatch.setattr(bnb, "SLICE", 256)
        assert (a.status, b.status) == ("optimal", "optimal")
        np.testing.assert_array_equal(a.u, b.u)
        assert (a.cost, a.first, a.nodes) == (b.cost, b.first, b.nodes)
        assert a.u.dtype == np.int8 and a.u.flags.writeable and a.u.shape == (N, sc.m)
        if masks is not None:
            assert not np.any(a.u[~masks])


@pytest.mark.parametrize("name, N", [("npc-drive", 3), ("binary-neuromimetic", 3)])
def test_general_sliced_search_equals_the_one_call(monkeypatch, name, N):
    """The general branch and bound in slices of one node (``search`` and ``conclude`` from Python
    between slices) gives the one compiled call's sequence, cost, bound, label, status and node count,
    with masks, ``u_prev`` and warm starts (some infeasible under the step limits)."""
    sc = mpcq.load_scenario(name)
    model = HorizonModel(sc, N)
    whole, sliced = general.GeneralBranchAndBound(model), general.GeneralBranchAndBound(model)
    rng = np.random.default_rng(7)
    warm, seen = None, set()
    for i in range(40):
        x = rng.normal(scale=0.5, size=sc.n)
        reference = rng.normal(scale=0.5, size=(N + 1, sc.p))
        u_prev = rng.choice(sc.alphabet().patterns)
        inst = instance(model, x, reference=reference, u_prev=u_prev)
        masks = None if i % 3 else np.broadcast_to(rng.random(sc.m) < 0.8, (N, sc.m)).copy()
        if masks is not None:
            warm = None  # a warm start must respect the masks
        a = whole.solve_general(inst, masks, Deadline(None), warm)
        monkeypatch.setattr(general, "SLICE", 1)
        b = sliced.solve_general(inst, masks, Deadline(60.0), warm)
        monkeypatch.setattr(general, "SLICE", 512)
        assert a.status == b.status and a.status in ("optimal", "infeasible")
        np.testing.assert_array_equal(a.u, b.u)
        assert (a.cost, a.bound, a.first, a.nodes) == (b.cost, b.bound, b.first, b.nodes)
        assert a.u.dtype == np.int8 and a.u.shape == (N, sc.m)
        seen.add((a.status, warm is not None))
        warm = a.u if a.status == "optimal" and i % 2 else None  # the next instance's warm start
    assert ("optimal", True) in seen


def test_one_call_equals_the_batch_and_j_of_u(paper):
    """MPC.solve's packed call and solve_batch's loop in the kernel: one answer; cost is J(u)."""
    mpc = mpcq.MPC(paper, 3)
    rng = np.random.default_rng(4)
    Xr = rng.uniform(-1, 1, (300, 2))
    X = Xr + rng.uniform(-paper.h, paper.h, (300, 2))
    batch = mpc.solve_batch(X, Xr)
    for i in range(300):
        sol = mpc.solve(X[i], Xr[i])
        np.testing.assert_array_equal(sol.u, batch.u[i])
        assert (sol.first, sol.nodes, sol.status) == (batch.first[i], batch.nodes[i], "optimal")
        assert sol.cost == pytest.approx(mpc.cost(X[i], Xr[i], sol.u), rel=1e-12)
    first = mpc.solve(X[0], Xr[0])
    assert mpc.solve(X[0], Xr[0]).u is not first.u  # each Solution owns its u


def test_any_vector_form_reaches_the_fixed_signature_call(paper):
    """Strided, read-only, integer and list states are copied to what the entry point takes."""
    mpc = mpcq.MPC(paper, 3)
    solver = mpc._solver
    X = np.array([[0.93, 7.0, -0.41, 7.0], [1.0, 7.0, 0.0, 7.0]])
    want = mpc.solve(np.array([0.93, -0.41]), np.array([1.0, 0.0]))
    frozen = np.array([0.93, -0.41])
    frozen.flags.writeable = False
    for x_qs, x_ref in ((X[0, ::2], X[1, ::2]), (frozen, [1.0, 0.0]), ([0.93, -0.41], np.array([1, 0]))):
        got = mpc.solve(x_qs, x_ref)
        np.testing.assert_array_equal(got.u, want.u)
        assert (got.cost, got.first, got.nodes) == (want.cost, want.first, want.nodes)
        raw = solver.solve(x_qs, x_ref, None, Deadline(None))
        assert (raw.cost, raw.first) == (want.cost, want.first)
    with pytest.raises(mpcq.MpcqInputError, match=r"x_qs must have shape \(2,\)"):
        solver.solve(np.zeros(3), np.zeros(2), None, Deadline(None))


def test_out_of_time_before_the_first_leaf_does_nothing(paper):
    """A search stopped before any leaf (a horizon deeper than its slices) applies zeros."""
    model = HorizonModel(paper, 600)
    raw = bnb.AlphabetBranchAndBound(model, lattice=False).solve(
        np.array([0.93, -0.4]), np.array([1.0, 0.0]), None, Deadline(0.0)
    )
    assert raw.status == "time_limit" and not raw.u.any() and raw.nodes == 2 * bnb.SLICE
    assert raw.cost == pytest.approx(model.cost(np.array([0.93, -0.4]), np.array([1.0, 0.0]), raw.u))
    assert raw.first == paper.alphabet().zero_label


def test_the_lean_solution_is_the_frozen_dataclass():
    u = np.zeros((3, 4), np.int8)
    values = (u, 0.5, 3, "optimal", 1e-5, "exact", 9)
    lean, plain = _solution(*values), Solution(*values)
    assert type(lean) is Solution and repr(lean) == repr(plain)
    names = [field.name for field in dataclasses.fields(Solution)]
    assert list(vars(lean)) == names and all(getattr(lean, k) is getattr(plain, k) for k in names)
    assert lean.optimal and dataclasses.replace(lean, cost=2.0).cost == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        lean.cost = 1.0


def test_the_compiled_act_names_a_non_finite_state(paper):
    """The surrogate's fixed-signature call takes contiguous float64 states as they are: a NaN or
    inf in one still raises the one-line error, and a strided state gets the same label."""
    torch = pytest.importorskip("torch")
    from mpcq.learn.forward import compiled_forward
    from mpcq.learn.network import build_network
    from mpcq.learn.rl.dqn import q_policy

    torch.manual_seed(0)
    policy = q_policy(build_network(4, [16], len(paper.alphabet())), paper, 16)
    assert compiled_forward(policy) is not None
    with pytest.raises(mpcq.MpcqInputError, match="x_qs contains NaN or infinite"):
        policy.act(np.array([np.nan, 0.0]), np.zeros(2))
    with pytest.raises(mpcq.MpcqInputError, match="x_ref contains NaN or infinite"):
        policy.act(np.zeros(2), np.array([0.0, np.inf]))
    rows = np.array([[0.3, 9.0, -0.2, 9.0], [0.25, 9.0, -0.1, 9.0]])
    assert policy.act(rows[0, ::2], rows[1, ::2]) == policy.act(np.array([0.3, -0.2]), np.array([0.25, -0.1]))
