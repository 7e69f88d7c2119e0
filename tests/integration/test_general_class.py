"""The general problem class (docs/design.md §2): every exact solver equals brute force on it, the
paper's case is unchanged, and every new scenario key is validated in one line."""

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario

from ..helpers import agree, general_scenario, random_problem, solve


@pytest.mark.parametrize("switching", [True, False])
@pytest.mark.parametrize("N", [1, 2, 3])
def test_exact_equals_brute_force_label_for_label(switching, N):
    rng = np.random.default_rng(N)
    statuses = set()
    for seed in range(4):
        sc = general_scenario(seed, switching=switching)
        exact, brute = mpcq.MPC(sc, N), mpcq.MPC(sc, N, solver="enumerate")
        for _ in range(25):
            problem = random_problem(sc, N, rng)
            a, b = solve(exact, problem), solve(brute, problem)
            assert agree(a, b), (seed, a, b)
            if a.status == "optimal":
                np.testing.assert_array_equal(a.u, b.u)  # the same canonical sequence
                assert a.first == b.first
            statuses.add(a.status)
    assert statuses == {"optimal"}


@pytest.mark.parametrize("solver", ["scip", "gurobi"])
def test_the_mip_solvers_equal_brute_force(solver):
    pytest.importorskip("gurobipy") if solver == "gurobi" else None
    rng = np.random.default_rng(7)
    for seed in range(3):
        sc = general_scenario(seed)
        for N in (1, 2, 3):
            mip, brute = mpcq.MPC(sc, N, solver=solver), mpcq.MPC(sc, N, solver="enumerate")
            for _ in range(6):
                problem = random_problem(sc, N, rng)
                assert agree(solve(mip, problem), solve(brute, problem))


def test_exact_scip_and_gurobi_agree_at_longer_horizons():
    pytest.importorskip("gurobipy")
    rng = np.random.default_rng(11)
    sc = general_scenario(1)
    for N in (4, 5, 6):
        solvers = [mpcq.MPC(sc, N, solver=name) for name in ("exact", "scip", "gurobi")]
        for _ in range(3):
            problem = random_problem(sc, N, rng)
            problem["available"] = None
            sols = [solve(mpc, problem) for mpc in solvers]
            assert {s.status for s in sols} == {"optimal"}
            costs = [s.cost for s in sols]
            assert max(costs) - min(costs) <= 1e-8 * (1 + abs(costs[0]))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), N=st.integers(1, 3), outputs=st.integers(1, 2))
def test_random_systems_exact_equals_brute_force(seed, N, outputs):
    sc = general_scenario(seed, outputs=outputs)
    rng = np.random.default_rng(seed)
    exact, brute = mpcq.MPC(sc, N), mpcq.MPC(sc, N, solver="enumerate")
    for _ in range(5):
        problem = random_problem(sc, N, rng)
        assert agree(solve(exact, problem), solve(brute, problem))


def test_the_paper_problem_through_the_general_search_is_unchanged(paper):
    """10 000 paper instances: the general branch and bound (given the default reference
    explicitly) returns the same sequences, labels and costs as the paper-shape search."""
    mpc = mpcq.MPC(paper, 3)
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (10_000, 2))
    Xr = X + rng.normal(scale=0.05, size=(10_000, 2))
    masks = rng.random((10_000, 4)) > 0.2
    old = mpc.solve_batch(X, Xr, available=masks)
    for i in range(10_000):
        reference = mpc.model.phi_powers @ Xr[i]
        new = mpc.solve(X[i], Xr[i], masks[i], reference=reference)
        assert new.first == old.first[i] and abs(new.cost - old.cost[i]) <= 1e-9 * (1 + old.cost[i])


def test_a_step_limit_that_cannot_be_met_is_infeasible_never_optimal():
    sc = Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=[[0.01]], levels=[-2, -1, 0, 1, 2], max_step=1
    )
    mpc = mpcq.MPC(sc, 2)
    sol = mpc.solve([0.0], None, [False], reference=np.zeros((3, 1)), u_prev=[2])
    assert sol.status == "infeasible" and not sol.optimal and sol.cost == np.inf
    ok = mpc.solve([0.0], None, reference=np.full((3, 1), 0.3), u_prev=[2])
    assert ok.optimal and abs(int(ok.u[0, 0]) - 2) <= 1


def test_tracking_scenarios_need_a_reference_and_toml_round_trips(tmp_path):
    sc = general_scenario(3)
    path = tmp_path / "g.toml"
    path.write_text(sc.to_toml())
    again = mpcq.load_scenario(path)
    assert again.fingerprint == sc.fingerprint and again.levels == sc.levels
    track = Scenario.from_matrices(
        Ad=[[1.0]], Bd=[[0.1, -0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=0.1 * np.eye(2)
    )
    assert track.tracking
    with pytest.raises(MpcqInputError, match="give a reference"):
        mpcq.MPC(track, 2).solve([0.0])
    assert mpcq.load_scenario("paper").fingerprint == "371669c184fde626"  # the paper's key set is unchanged


BAD_KEYS = [
    ({"levels": [1, 2]}, "must contain 0"),
    ({"levels": [[0, 1]] * 3}, "levels must be one list for all channels or m=4 lists"),
    ({"levels": [0, 0.5]}, "must be integers"),
    ({"max_step": 0}, "max_step must be integers >= 1"),
    ({"C": [[1.0, 0.0, 0.0]]}, "C must have n=2 columns"),
    ({"S": [[1.0, 0.0], [0.0, 1.0]]}, "S must be 4x4"),
    ({"S": (-np.eye(4)).tolist()}, "S must be positive semidefinite"),
    ({"S1": [1.0, 2.0]}, "S1 must have 4 entries"),
    ({"S1": [-1.0, 0.0, 0.0, 0.0]}, "S1 must be >= 0"),
    ({"w": [1.0]}, "w must have 2 entries"),
    (
        {"Ad": np.eye(2).tolist(), "Bd": np.ones((2, 4)).tolist()},
        "give the continuous model A, B or the discrete",
    ),
    ({"colour": 3}, "unknown key 'colour'"),
]


@pytest.mark.parametrize("change, words", BAD_KEYS)
def test_each_bad_key_is_one_clear_line(paper, change, words):
    with pytest.raises(MpcqInputError, match=words.replace("(", r"\(")) as err:
        Scenario.from_dict({**paper.to_dict(), **change})
    assert "\n" not in str(err.value)


def test_bad_keys_through_the_cli_exit_2(tmp_path, paper):
    for i, (change, words) in enumerate(BAD_KEYS[:4]):
        path = tmp_path / f"bad{i}.toml"
        text = paper.to_toml() + "".join(f"{k} = {v!r}\n" for k, v in change.items())
        path.write_text(text)
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mpcq",
                "solve",
                "--x-qs",
                "0,0",
                "--x-ref",
                "1,0",
                "--scenario",
                str(path),
            ],
            capture_output=True,
            text=True,
        )
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], proc.stderr


# the others solve it (tests/integration/test_general_peers.py)
@pytest.mark.parametrize("solver", ["alphabet-bnb"])
def test_solvers_of_the_paper_shape_refuse_the_general_class_clearly(solver):
    with pytest.raises(MpcqInputError, match="solves only the paper's problem shape"):
        mpcq.MPC(general_scenario(0), 2, solver=solver)
