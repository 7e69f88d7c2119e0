"""The learned pipeline on the general class (docs/design.md §2): first-move costs with u_prev and a
reference, datasets with u_prev and reference columns, a surrogate with u_prev among its features
that never breaks a step limit, and the npc-drive closed loop driven by it."""

import numpy as np
import pytest

import mpcq
import mpcq.data as ds
from mpcq.common.errors import MpcqInputError
from mpcq.core.labels import breaks_step_limits
from mpcq.core.scenarios.npc_drive import initial_state, operating_points
from mpcq.evaluate.drives import simulate_drive
from mpcq.learn.features import default_features
from mpcq.learn.surrogate import TrainConfig, mirror_labels, train_surrogate

from ..helpers import general_scenario, random_problem


@pytest.mark.parametrize("N", [1, 2, 3])
def test_general_first_move_costs_are_the_optimum_per_first_move(N):
    """min_k costs[k] = J*, the solver's first move attains it, and each entry equals the best
    cost of the sequences that start with that move (brute force)."""
    rng = np.random.default_rng(N)
    for seed in range(4):
        sc = general_scenario(seed)
        mpc = mpcq.MPC(sc, N)
        brute = mpcq.MPC(sc, N, solver="enumerate")
        problems = [random_problem(sc, N, rng) for _ in range(6)]
        X = np.array([p["x_qs"] for p in problems])
        ups = np.array([p["u_prev"] for p in problems])
        refs = np.array([p["reference"] for p in problems])
        masks = np.array([p["available"] for p in problems])
        costs = mpc.first_move_costs(X, None, masks, u_prev=ups, reference=refs)
        full = sc.alphabet()
        for b, p in enumerate(problems):
            sol = brute.solve(p["x_qs"], None, p["available"], reference=p["reference"], u_prev=p["u_prev"])
            if sol.status == "infeasible":
                assert np.all(np.isinf(costs[b]))
                continue
            assert np.isclose(costs[b].min(), sol.cost, rtol=1e-9, atol=1e-12)
            assert np.isclose(costs[b, sol.first], sol.cost, rtol=1e-9, atol=1e-12)
            # a first move that breaks a step limit or uses a dropped channel is never admissible
            delta = full.patterns - ups[b]
            bad = breaks_step_limits(sc, delta) | np.any(full.patterns[:, ~masks[b]] != 0, axis=1)
            assert np.all(np.isinf(costs[b, bad]))


def test_first_move_costs_of_the_drive_match_its_solves():
    sc = mpcq.load_scenario("npc-drive")
    mpc = mpcq.MPC(sc, 3)
    rng = np.random.default_rng(0)
    X = operating_points(rng.uniform(0, 2 * np.pi, 8)) + rng.normal(scale=0.02, size=(8, 6))
    ups = rng.integers(-1, 2, size=(8, 3))
    ref = np.zeros((4, sc.p))
    costs = mpc.first_move_costs(X, None, u_prev=ups, reference=ref)
    for b in range(8):
        sol = mpc.solve(X[b], None, reference=ref, u_prev=ups[b])
        assert np.isclose(costs[b].min(), sol.cost, rtol=1e-9)
        assert costs[b, sol.first] == pytest.approx(sol.cost, rel=1e-9)


def test_operating_points_lie_on_the_drive_orbit():
    """Rotating the steady state by the angle the reference advances in one step equals one step of
    the reference oscillator (its block of Ad)."""
    sc = mpcq.load_scenario("npc-drive")
    theta = 2 * np.pi * 50.0 * 25e-6
    x0 = operating_points(np.array([0.0]))[0]
    assert np.allclose(x0, initial_state())
    step = sc.Ad[4:6, 4:6] @ x0[4:6]
    assert np.allclose(step, operating_points(np.array([theta]))[0, 4:6], atol=1e-9)


@pytest.fixture(scope="module")
def drive_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    train, test = root / "train.parquet", root / "test.parquet"
    ds.generate(ds.GenerationConfig(scenario="npc-drive", horizon=2, n=1200, steps=100), train, workers=1)
    ds.generate(ds.test_split_config("npc-drive", 2, n=200, steps=50), test, workers=1)
    return train, test


def test_drive_dataset_has_u_prev_and_reference_and_true_labels(drive_data):
    train, _ = drive_data
    table, meta = ds.load_dataset(train, scenario="npc-drive", horizon=2)
    cols = set(table.column_names)
    assert {"u_prev", "reference"} <= cols and not ({"x_ref", "e", "v"} & cols)
    assert "electrical angles" in meta["initial_points"] and meta["reference"]
    context = ds.row_context(table, 2)
    assert context["reference"].shape == (table.num_rows, 3, 2) and not context["reference"].any()
    X = ds.vectors(table, "x_qs")
    labels = table.column("label").to_numpy()
    mpc = mpcq.MPC("npc-drive", 2)
    for i in range(0, table.num_rows, 97):
        sol = mpc.solve(X[i], None, reference=context["reference"][i], u_prev=context["u_prev"][i])
        assert sol.first == labels[i]
    # u_prev of step k is the pattern applied at step k-1 on the trajectory's path
    frame = table.to_pandas()
    on_path = frame[~frame.perturbed].sort_values(["trajectory", "step"])
    first = on_path[on_path.trajectory == on_path.trajectory.iloc[0]]
    applied = np.stack(first.pattern.to_numpy())[:-1]
    assert np.array_equal(np.stack(first.u_prev.to_numpy())[1:], applied)


def test_a_drive_surrogate_uses_u_prev_and_never_breaks_a_step_limit(drive_data):
    train, test = drive_data
    sc = mpcq.load_scenario("npc-drive")
    assert default_features(sc) == ["x_qs", "u_prev"]
    assert mirror_labels(sc) is not None  # symmetric levels, zero reference: mirroring is exact
    policy, _ = train_surrogate(train, TrainConfig(epochs=4, hidden=(32, 32)))
    assert policy.features == ["x_qs", "u_prev"]
    rng = np.random.default_rng(1)
    X = operating_points(rng.uniform(0, 2 * np.pi, 300))
    ups = rng.integers(-1, 2, size=(300, 3)).astype(np.int8)
    labels = policy.act_batch(X, None, u_prev=ups)
    patterns = sc.alphabet().patterns[labels]
    assert not breaks_step_limits(sc, patterns - ups).any()
    single = [policy.act_pattern(X[i], u_prev=ups[i]) for i in range(300)]
    assert np.array_equal(np.array(single), patterns)
    # decisions scored with the general first-move costs
    from mpcq.apps.pipeline import score_test_split

    scores = score_test_split(policy, test)
    assert scores["rows"] == 200 and 0.0 < scores["optimal_aware_accuracy"] <= 1.0
    assert np.isfinite(scores["mean_regret"])
    # the drive's closed loop runs on the policy
    result = simulate_drive(2, periods=1, settle_periods=0, policy=policy)
    summary = result.summary()
    assert summary["statuses"] == {"policy": 800} and summary["solver"] == "surrogate"
    assert np.isfinite(summary["thd_percent"])
    with pytest.raises(MpcqInputError, match="default reference"):
        policy.act(X[0], reference=np.ones((3, 2)), u_prev=ups[0])


def test_the_closed_loop_gives_a_learned_policy_its_previous_pattern(tmp_path):
    """simulate() hands u_prev to a learned policy of a switching scenario, so its moves keep the
    step limits along the whole loop (u_{-1} = 0)."""
    sc = general_scenario(0)  # emulation (has H), mixed levels, C != I, w, S, S1, max_step
    config = ds.GenerationConfig(scenario_data=sc.to_dict(), horizon=2, n=400, steps=40)
    with_table = ds.generate_chunk(config, 0)[0]
    assert "u_prev" in with_table.column_names
    data = tmp_path / "rows.parquet"
    ds.generate(config, data, workers=1)
    policy, _ = train_surrogate(data, TrainConfig(epochs=3, hidden=(16, 16)))
    assert "u_prev" in policy.features
    traj = mpcq.simulate(sc, policy, x0=[0.6, -0.2], steps=40)
    patterns = np.vstack([np.zeros((1, sc.m), np.int8), traj.patterns])
    assert not breaks_step_limits(sc, np.diff(patterns.astype(int), axis=0)).any()


def test_simulate_follows_a_reference_on_a_tracking_scenario():
    """A tracking scenario's closed loop: each step solves with its reference window and the
    applied u_prev; the recorded run equals the same loop written by hand."""
    sc = mpcq.Scenario.from_matrices(
        Ad=[[1.0, 0.1], [0.0, 1.0]],
        Bd=[[0.0, 0.005], [0.1, 0.05]],
        h=0.1,
        C=[[1.0, 0.0]],
        Q=[[1.0]],
        P=[[5.0]],
        R=0.01 * np.eye(2),
        levels=[[0, 1], [-2, -1, 0, 1, 2]],
        S1=[0.02, 0.01],
        max_step=[1, 1],
    )
    mpc = mpcq.MPC(sc, 4)
    ref = 0.2 * np.sin(0.05 * np.arange(40))[:, None]
    traj = mpcq.simulate(sc, mpc, [0.0, 0.0], 30, reference=ref)
    x, u_prev = np.zeros(2), np.zeros(2, np.int8)
    for k in range(30):
        sol = mpc.solve(x, reference=ref[k : k + 5], u_prev=u_prev)
        assert np.array_equal(sol.u[0], traj.patterns[k])
        x, u_prev = sc.Ad @ x + sc.Bd @ sol.u[0], sol.u[0]
    assert np.allclose(traj.x_qs[-1], x)
    assert traj.errors.shape == (31, 1) and traj.tracking_cost < np.sum(ref[1:31] ** 2)
    callable_run = mpcq.simulate(sc, mpc, [0.0, 0.0], 30, reference=lambda k: [0.2 * np.sin(0.05 * k)])
    assert np.array_equal(callable_run.patterns, traj.patterns)
    with pytest.raises(MpcqInputError, match="reference"):
        mpcq.simulate(sc, mpc, [0.0, 0.0], 30)
    with pytest.raises(MpcqInputError, match="at least 34 rows"):
        mpcq.simulate(sc, mpc, [0.0, 0.0], 30, reference=ref[:10])
