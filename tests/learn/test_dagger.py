"""DAgger (:mod:`mpcq.learn.dagger`): datasets driven by a policy and labelled by the exact MPC,
their merge, and the training loop end to end, on the m = 20 member of the many-channel family."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import mpcq
import mpcq.data as ds
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenarios.overcomplete import overcomplete
from mpcq.learn.dagger import DaggerConfig, base_generation, policy_identity, train_dagger
from mpcq.learn.level_search import LevelSearchPolicy
from mpcq.learn.surrogate import TrainConfig, train_surrogate
from mpcq.loop.rollout import shifted_plan

SC = overcomplete(20)
SMALL = TrainConfig(hidden=(32, 32), epochs=3, threads=1)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    data = root / "base.parquet"
    config = ds.GenerationConfig(n=240, steps=12, scenario=SC.name, scenario_data=SC.to_dict())
    ds.generate(config, data, workers=1)
    policy, _ = train_surrogate(data, SMALL)
    return root, data, policy


def test_a_driven_dataset_follows_its_driver_and_keeps_the_exact_labels(base):
    root, data, policy = base
    config = replace(base_generation(data), n=48, seed=7, driver=policy_identity(policy))
    out = root / "driven.parquet"
    ds.generate(config, out, driver=policy)
    table, meta = ds.load_dataset(out, scenario=SC, horizon=3)
    assert meta["driver"] == config.driver and meta["driver"].startswith(policy.description)
    on_path = ~table.column("perturbed").to_numpy()
    X, Xr = ds.vectors(table, "x_qs")[on_path], ds.vectors(table, "x_ref")[on_path]
    traj, step = table.column("trajectory").to_numpy()[on_path], table.column("step").to_numpy()[on_path]
    patterns, costs = ds.vectors(table, "pattern")[on_path], table.column("cost").to_numpy()[on_path]
    mpc = mpcq.MPC(SC, 3)
    followed = 0
    for k in range(len(X) - 1):
        if traj[k + 1] != traj[k] or step[k + 1] != step[k] + 1:
            continue
        # the trajectory moves by the policy's pattern, not by the label's
        applied = policy.act_pattern(X[k], Xr[k])
        assert np.allclose(X[k + 1], SC.Ad @ X[k] + SC.Bd @ applied, atol=1e-12)
        followed += int(not np.array_equal(applied, patterns[k]))
        # and the row's label is the exact MPC's optimum at the state the policy reached
        assert np.isclose(costs[k], mpc.solve(X[k], Xr[k]).cost, rtol=1e-9)
    assert followed > 0  # the policy is no exact copy: its own states were visited


def test_a_driver_that_plans_carries_each_trajectorys_plan_as_its_closed_loop_does(tmp_path):
    """A driver that plans (here the no-network pair search at N = 5) moves each trajectory as
    PlanController would in its closed loop: every search starts from that trajectory's previous
    plan shifted by one step, which is not what deciding each state alone gives."""
    driver = LevelSearchPolicy(SC, 5, "pairs")
    config = ds.GenerationConfig(
        n=96, steps=12, horizon=5, seed=3, scenario=SC.name, scenario_data=SC.to_dict(), driver="pairs"
    )
    ds.generate(config, tmp_path / "planned.parquet", driver=driver)
    table, _ = ds.load_dataset(tmp_path / "planned.parquet", scenario=SC, horizon=5)
    on_path = ~table.column("perturbed").to_numpy()
    X, Xr = ds.vectors(table, "x_qs")[on_path], ds.vectors(table, "x_ref")[on_path]
    traj, step = table.column("trajectory").to_numpy()[on_path], table.column("step").to_numpy()[on_path]
    checked, differs, warm = 0, 0, None
    for k in range(len(X) - 1):
        warm = None if step[k] == 0 else warm
        plan = driver.act_sequence(X[k], Xr[k], warm_start=warm)
        differs += int(not np.array_equal(plan[0], driver.act_pattern(X[k], Xr[k])))
        warm = shifted_plan(plan)
        if traj[k + 1] == traj[k] and step[k + 1] == step[k] + 1:
            np.testing.assert_allclose(X[k + 1], SC.Ad @ X[k] + SC.Bd @ plan[0], atol=1e-12)
            checked += 1
    assert checked >= len(X) // 2 and differs > 0


def test_a_driver_needs_its_identity_and_runs_in_process(base):
    root, data, policy = base
    plain = replace(base_generation(data), n=24, seed=8)
    with pytest.raises(MpcqInputError, match="needs both"):
        ds.generate(plain, root / "x.parquet", driver=policy)
    with pytest.raises(MpcqInputError, match="in-process"):
        ds.generate(replace(plain, driver="p"), root / "y.parquet", driver=policy, workers=2)


def test_merged_datasets_keep_every_row_with_distinct_trajectories(base, tmp_path):
    root, data, _ = base
    other = tmp_path / "other.parquet"
    ds.generate(replace(base_generation(data), n=48, seed=9), other, workers=1)
    merged = tmp_path / "merged.parquet"
    rows = ds.merge_datasets([data, other], merged)
    table, meta = ds.load_dataset(merged, scenario=SC, horizon=3)
    first, second = ds.load_dataset(data)[0], ds.load_dataset(other)[0]
    assert rows == table.num_rows == first.num_rows + second.num_rows == meta["rows"]
    ids = table.column("trajectory").to_numpy()
    assert set(ids[: first.num_rows]).isdisjoint(ids[first.num_rows :])
    assert [s["seed"] for s in meta["sources"]] == [0, 9]
    longer = tmp_path / "n2.parquet"
    ds.generate(replace(base_generation(data), n=24, horizon=2), longer, workers=1)
    with pytest.raises(MpcqInputError, match="cannot join"):
        ds.merge_datasets([data, longer], tmp_path / "bad.parquet")


def test_train_dagger_adds_the_policys_own_states_round_by_round(base, tmp_path):
    _, data, _ = base
    policy, history = train_dagger(data, SMALL, DaggerConfig(rounds=2, rows=48), work=tmp_path)
    record = policy.meta["training"]["dagger"]
    assert record["rows_trained"] == history.rows == [240, 288, 336]
    assert len(history.trainings) == 3 and len(history.datasets) == 3
    drivers = [ds.read_metadata(tmp_path / f"round-{r}.parquet")["driver"] for r in (1, 2)]
    assert drivers[0] != drivers[1]  # each round is driven by the policy of the round before
    assert policy.act_pattern(np.full(4, 0.2), np.zeros(4)).shape == (20,)
    with pytest.raises(MpcqInputError, match="rounds"):
        DaggerConfig(rounds=-1)
