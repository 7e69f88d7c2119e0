"""The one plant step and the one closed-loop engine (mpcq.loop.plant, mpcq.loop.rollout)."""

import numpy as np
import pytest

import mpcq
from mpcq.loop.plant import Plant
from mpcq.loop.rollout import LoopState, PolicyController, RecedingHorizon, controller_for


def test_a_batch_of_loops_steps_as_the_loops_one_by_one():
    sc = mpcq.load_scenario("npc-drive")  # A != 0 and an affine-free drive: the batched form too
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(5, sc.n)), rng.integers(-1, 2, (5, sc.m)).astype(np.int8)
    plant = Plant(sc)
    batch = plant.step(X, U)
    for b in range(5):
        np.testing.assert_allclose(batch[b], plant.step(X[b], U[b]), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(batch[b], sc.Ad @ X[b] + sc.Bd @ U[b], rtol=1e-14, atol=1e-15)


def test_the_affine_term_joins_the_step_and_the_reference_advances_by_phi():
    sc = mpcq.Scenario.from_matrices(
        A=[[0.0]], B=[[1.0, -1.0]], h=0.1, H=[[-1.0]], P=[[1]], Q=[[1]], R=np.eye(2), w=[0.3]
    )
    state = LoopState(Plant(sc), np.array([0.0]), np.array([1.0]))
    state.advance(np.array([1, 0], np.int8))
    assert state.x_qs == pytest.approx([0.1 + 0.3]) and state.x_ref == pytest.approx(sc.Phi @ [1.0])
    assert state.u_prev.tolist() == [1, 0] and state.k == 1


def test_each_policy_gets_its_controller(paper):
    mpc = mpcq.MPC(paper, 2)
    assert isinstance(controller_for(mpc), RecedingHorizon)
    mapped = mpcq.transfer.map_policy(mpc, [[0.0, 1.0], [-1.0, 0.0]], "paper-rotated")
    assert isinstance(controller_for(mapped), PolicyController)
    ctrl = RecedingHorizon(mpc)
    assert controller_for(ctrl) is ctrl


def test_timed_runs_time_every_decision_and_report_progress(paper):
    seen = []
    run = mpcq.simulate(
        paper, mpcq.MPC(paper, 2), [1.0, 0.0], 150, timed=True, progress=lambda *a: seen.append(a)
    )
    assert run.decision_times.shape == (150,) and np.all(run.decision_times > 0)
    assert seen == [(100, 150), (150, 150)]
