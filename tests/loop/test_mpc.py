"""The MPC entry points (mpcq.loop.mpc): states whose cost overflows are refused, a non-finite cost is
never called optimal, and large but safe states still solve exactly."""

import subprocess
import sys

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.loop.mpc import _group_rows
from mpcq.solvers.base import RawSolution
from mpcq.solvers.status import ERROR, OPTIMAL, TIME_LIMIT, reported_status, reported_statuses

from ..helpers import random_scenario

HUGE = 1e308


@pytest.fixture(scope="module")
def mpc(paper):
    return mpcq.MPC(paper, horizon=3)


def assert_one_line(err: Exception, *words: str) -> None:
    text = str(err)
    assert text and "\n" not in text
    for word in words:
        assert word in text, (word, text)


@pytest.mark.parametrize(
    "x_qs, x_ref, culprit",
    [
        ([HUGE, HUGE], [1.0, 0.0], "x_qs"),
        ([0.9, 0.0], [0.0, -HUGE], "x_ref"),
        ([1e200, 0.0], [1.0, 0.0], "x_qs"),
    ],
)
def test_solve_refuses_states_whose_cost_overflows(mpc, x_qs, x_ref, culprit):
    with pytest.raises(MpcqInputError) as err:
        mpc.solve(np.array(x_qs), np.array(x_ref))
    assert_one_line(err.value, culprit, "overflow", "scale the states", f"{mpc.model.state_limit:.2g}")


BATCH_CALLS = {
    "solve_batch": lambda mpc, a, b: mpc.solve_batch(a, b),
    "solve_batch-masks": lambda mpc, a, b: mpc.solve_batch(a, b, available=[[1, 1, 0, 1]] * 3),
    "first_move_costs": lambda mpc, a, b: mpc.first_move_costs(a, b),
    "first_move_cost": lambda mpc, a, b: mpc.first_move_cost(a, b, labels=[0, 0, 0]),
}


@pytest.mark.parametrize("entry", list(BATCH_CALLS))
def test_batch_entry_points_refuse_states_whose_cost_overflows(mpc, entry):
    X = np.array([[0.9, 0.0], [0.5, 0.5], [HUGE, HUGE]])
    Xr = np.array([[1.0, 0.0], [0.5, 0.4], [1.0, 0.0]])
    for a, b, culprit in ((X, Xr, "Xqs (row 2)"), (Xr, X, "Xref (row 2)")):
        with pytest.raises(MpcqInputError) as err:
            BATCH_CALLS[entry](mpc, a, b)
        assert_one_line(err.value, culprit, "overflow")


def test_solve_batch_with_a_time_limit_refuses_them_too(paper):
    # the slow path (one solve per instance) checks the same way
    with pytest.raises(MpcqInputError, match="overflow"):
        mpcq.MPC(paper, 3, time_limit=10.0).solve_batch(np.array([[0.0, HUGE]]), np.zeros((1, 2)))


def test_nan_and_inf_still_get_their_own_message(mpc):
    with pytest.raises(MpcqInputError, match="NaN or infinite"):
        mpc.solve(np.array([np.inf, 0.0]), np.array([1.0, 0.0]))
    with pytest.raises(MpcqInputError, match=r"NaN or infinite entries \(row 1\)"):
        mpc.solve_batch(np.array([[0.0, 0.0], [np.nan, 0.0]]), np.zeros((2, 2)))


def test_states_just_below_the_limit_solve_with_a_finite_optimal_cost(paper):
    for N in (1, 3):
        mpc = mpcq.MPC(paper, horizon=N)
        s = 0.999 * mpc.model.state_limit
        assert 1e148 < s < 1e150  # "|x| up to about 1e150 is safe"
        for x, r in (([s, -s], [-s, s]), ([s, s], [0.0, 0.0]), ([0.0, 0.0], [s, -s])):
            sol = mpc.solve(np.array(x), np.array(r))
            assert sol.status == "optimal" and np.isfinite(sol.cost)
            batch = mpc.solve_batch(np.array([x]), np.array([r]))
            assert batch.status[0] == "optimal" and np.isfinite(batch.cost[0])
            # the tail solves from Ad x + d are not refused by the horizon-(N-1) limit
            costs = mpc.first_move_costs(np.array([x]), np.array([r]))
            assert np.isclose(costs.min(), sol.cost, rtol=1e-9)


@pytest.mark.parametrize("scale", [1e3, 1e6, 1e100])
def test_large_finite_states_agree_between_exact_and_enumerate(paper, scale):
    rng = np.random.default_rng(int(np.log10(scale)))
    exact, brute = mpcq.MPC(paper, 2), mpcq.MPC(paper, 2, solver="enumerate")
    X = scale * rng.uniform(-1, 1, (6, 2))
    Xr = X + scale * rng.normal(scale=0.1, size=(6, 2))
    batch = exact.solve_batch(X, Xr)
    assert set(batch.status) == {"optimal"}
    for i in range(len(X)):
        a, b = exact.solve(X[i], Xr[i]), brute.solve(X[i], Xr[i])
        assert a.status == b.status == "optimal"
        assert np.isfinite(a.cost)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(batch.u[i], b.u)
        assert abs(a.cost - b.cost) <= 1e-12 * (1 + b.cost)


def test_state_limit_bounds_the_free_cost():
    for seed in range(3):
        model = mpcq.MPC(random_scenario(seed), horizon=4).model
        s = model.state_limit
        rng = np.random.default_rng(seed)
        for _ in range(20):
            x, r = s * rng.uniform(-1, 1, (2, model.n))
            assert model.cost(x, r, np.zeros((model.N, model.m))) <= mpcq.core.horizon.COST_LIMIT


def test_reported_status_never_calls_a_non_finite_cost_optimal():
    assert reported_status(OPTIMAL, 1.5) == OPTIMAL
    for bad in (np.inf, -np.inf, np.nan):
        assert reported_status(OPTIMAL, bad) == ERROR
        assert reported_status(TIME_LIMIT, bad) == TIME_LIMIT  # not proven either way: kept
    statuses = reported_statuses(np.array([OPTIMAL, OPTIMAL, TIME_LIMIT]), np.array([1.0, np.inf, np.nan]))
    assert list(statuses) == [OPTIMAL, ERROR, TIME_LIMIT]


def test_mpc_reports_a_solver_claiming_optimal_for_an_infinite_cost_as_error(paper, monkeypatch):
    mpc = mpcq.MPC(paper, horizon=2)
    zeros = np.zeros((2, paper.m), dtype=np.int8)
    raw = RawSolution(u=zeros, status=OPTIMAL, cost=float("inf"))
    monkeypatch.setattr(mpc._solver, "solve", lambda *args, **kwargs: raw)
    sol = mpc.solve(np.array([0.9, 0.0]), np.array([1.0, 0.0]))
    assert sol.status == "error" and not sol.optimal

    def solve_many(X, Xr, masks):
        cost = np.arange(len(X), dtype=float)
        cost[1] = np.inf
        return np.zeros((len(X), 2, paper.m), dtype=np.int8), cost, np.zeros(len(X), dtype=np.int64)

    monkeypatch.setattr(mpc._solver, "solve_many", solve_many)
    batch = mpc.solve_batch(np.zeros((3, 2)), np.zeros((3, 2)))
    assert list(batch.status) == ["optimal", "error", "optimal"]


def test_group_rows_is_one_group_per_distinct_mask_in_sorted_order():
    masks = np.random.default_rng(0).random((200, 4)) > 0.5
    groups = _group_rows(masks)
    uniq, inverse = np.unique(masks, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    assert len(groups) == len(uniq)
    for g, (mask, rows) in enumerate(groups):
        np.testing.assert_array_equal(mask, uniq[g])
        np.testing.assert_array_equal(rows, np.flatnonzero(inverse == g))
    assert sorted(np.concatenate([rows for _, rows in groups])) == list(range(200))


def test_cli_refuses_an_overflowing_state_with_exit_code_2():
    out = subprocess.run(
        [sys.executable, "-m", "mpcq", "solve", "--x-qs", "1e308,1e308", "--x-ref", "1,0", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "overflow" in lines[0], out.stderr
    assert "Infinity" not in out.stdout and "optimal" not in out.stdout
