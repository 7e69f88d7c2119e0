"""The gymnasium environment: gymnasium's own checker, the simulator's dynamics, masks."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpcq
import mpcq.learn.rl  # noqa: F401  (registers mpcq/Emulation-v0)
from mpcq.common.errors import MpcqInputError
from mpcq.learn.rl import EmulationEnv


@pytest.mark.filterwarnings("ignore:.*Box observation space maximum value is infinity")
@pytest.mark.filterwarnings("ignore:.*Box observation space minimum value is -infinity")
@pytest.mark.parametrize("dropout", [0, 1])
def test_check_env_passes(dropout):
    check_env(EmulationEnv(max_steps=20, dropout=dropout), skip_render_check=True)
    env = gym.make("mpcq/Emulation-v0", max_steps=3)
    assert env.observation_space.shape == (4,)


class Replay:
    """A policy that plays back fixed labels (to drive simulate with the env's actions)."""

    kind, horizon, has_labels, description = "dqn", 0, True, "replay"

    def __init__(self, labels, scenario):
        self.labels = list(labels)
        self.scenario = scenario

    def act(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None):
        return self.labels.pop(0)


def test_dynamics_equal_the_simulator(paper):
    env = EmulationEnv(paper, max_steps=60, error_bound=10.0)
    obs, _ = env.reset(options={"x0": [0.6, -0.8]})
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 25, 60)
    rewards = []
    for label in labels:
        obs, reward, terminated, truncated, _ = env.step(label)
        rewards.append(reward)
    traj = mpcq.simulate(paper, Replay(labels, paper), x0=[0.6, -0.8], steps=60)
    np.testing.assert_allclose(env.x_qs, traj.x_qs[-1], atol=1e-12)
    np.testing.assert_allclose(env.x_ref, traj.x_ref[-1], atol=1e-12)
    np.testing.assert_allclose(obs, np.concatenate([traj.errors[-1], traj.x_ref[-1]]), atol=1e-12)
    np.testing.assert_allclose(-np.array(rewards), (traj.errors[1:] ** 2).sum(axis=1), atol=1e-12)
    assert truncated and not terminated


def test_masks_and_invalid_actions(paper):
    env = EmulationEnv(paper, dropout=1)
    obs, info = env.reset(seed=3)
    for _ in range(50):
        mask = info["action_mask"]
        assert np.array_equal(mask, env.action_masks())
        assert mask.sum() == len(paper.alphabet(info["channel_mask"]))
        blocked = np.flatnonzero(~mask)
        action = int(blocked[0]) if len(blocked) else 12
        before = env.x_qs.copy()
        obs, reward, terminated, truncated, info = env.step(action)
        assert info["invalid_action"] == bool(len(blocked))
        if len(blocked):
            np.testing.assert_allclose(env.x_qs, paper.Ad @ before)  # the zero move
        if terminated or truncated:
            obs, info = env.reset()


def test_termination_and_seeding(paper):
    env = EmulationEnv(paper, error_bound=0.1, start="circle")
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    assert np.isclose(np.linalg.norm(a[2:]), 1.0)
    far = paper.alphabet().directions.argmin(axis=0)[0]  # keep moving the wrong way
    for _ in range(10):
        _, _, terminated, _, _ = env.step(far)
        if terminated:
            break
    assert terminated
    with pytest.raises(MpcqInputError):
        EmulationEnv(paper, start="square")


def test_the_environment_on_the_general_class_masks_what_the_step_limits_forbid():
    from gymnasium.utils.env_checker import check_env

    from mpcq.core.loading import load_scenario
    from mpcq.core.scenario import Scenario
    from mpcq.learn.rl import EmulationEnv

    data = load_scenario("paper").to_dict()
    data.update(S1=[0.1] * 4, max_step=1, levels=[[-1, 0, 1], [0, 1], [-1, 0, 1], [-2, -1, 0, 1, 2]])
    env = EmulationEnv(Scenario.from_dict(data), max_steps=40, dropout=1)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (8,) and env.action_space.n == 90
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        mask, available = info["action_mask"], info["channel_mask"]  # for this action
        assert mask.any()
        before = env.u_prev.astype(int)
        obs, reward, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(mask))))
        assert not info["invalid_action"] and np.array_equal(obs[4:], info["pattern"])
        assert np.all(info["pattern"][~available] == 0)
        assert np.all(np.abs(info["pattern"].astype(int) - before)[available] <= 1)
        if terminated or truncated:
            break
