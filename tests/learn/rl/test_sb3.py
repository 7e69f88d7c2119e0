"""Stable-Baselines3 and sb3-contrib on mpcq/Emulation-v0, and their models as mpcq policies."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import mpcq
from mpcq import MpcqInputError
from mpcq.apps.pipeline import evaluate_model
from mpcq.evaluate.closed_loop import closed_loop_report
from mpcq.learn.rl.env import ENV_ID, EmulationEnv
from mpcq.loop.protocol import ClosedLoopProtocol
from mpcq.loop.rollout import total_cost

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from sb3_contrib import MaskablePPO  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402

from mpcq.learn.rl.sb3 import dqn_like, load_sb3_policy, save_model, sb3_policy, train_sb3  # noqa: E402

#: a short closed loop for the learning check (the full protocol runs in the evaluation tests)
SHORT = ClosedLoopProtocol(starts=4, steps=40)


class RandomPolicy:
    """Uniform over the available directions, seeded: the floor a trained agent must beat."""

    kind, horizon, has_labels, description = "dqn", 0, True, "random"

    def __init__(self, scenario, seed: int = 0) -> None:
        self.scenario = scenario
        self.rng = np.random.default_rng(seed)

    def act(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None):
        return int(self.rng.choice(self.scenario.alphabet(available).labels))


#: a 1-D scenario: observations (2,) and 5 actions, which no model of paper fits
LINE = mpcq.Scenario.from_matrices(
    A=[[0.0]], B=[[1.0, -1.0]], h=0.1, H=[[-1.0]], P=[[1]], Q=[[1]], R=np.eye(2)
)


@pytest.fixture(scope="module")
def dqn():
    """SB3 DQN with our DQNConfig's hyperparameters, 3000 steps without dropout."""
    return train_sb3("dqn", 3000, seed=0, **dqn_like())


@pytest.fixture(scope="module")
def dqn_dropout():
    """The same with 25 % channel dropout while training."""
    return train_sb3("dqn", 3000, dropout=0.25, seed=0, **dqn_like())


@pytest.fixture(scope="module")
def maskable():
    """MaskablePPO (sb3-contrib's defaults but short rollouts), 2048 steps with 25 % dropout."""
    return train_sb3("maskable-ppo", 2048, dropout=0.25, seed=0, n_steps=512, batch_size=64)


@pytest.fixture(scope="module")
def maskable_nominal():
    """The same without dropout."""
    return train_sb3("maskable-ppo", 1024, seed=1, n_steps=512, batch_size=64)


@pytest.mark.parametrize("dropout", [0, 1, 0.25])
def test_environment_passes_the_sb3_checker(dropout):
    check_env(EmulationEnv("paper", dropout=dropout), warn=False, skip_render_check=True)
    check_env(EmulationEnv("binary-neuromimetic", dropout=dropout), warn=False, skip_render_check=True)


@pytest.mark.parametrize("trained_with", ["dqn", "dqn_dropout"])
def test_trained_dqn_beats_a_random_policy_in_closed_loop(trained_with, request):
    agent = request.getfixturevalue(trained_with)
    sc = agent.scenario
    assert agent.meta["training"]["timesteps"] == 3000
    for dropped in (0, 1):
        trained = total_cost(SHORT.run(agent, sc, dropped))
        random = total_cost(SHORT.run(RandomPolicy(sc), sc, dropped))
        assert np.isfinite(trained) and trained < 0.5 * random, (dropped, trained, random)


def test_dqn_adapter_decides_as_the_model_predicts_and_respects_masks(dqn_dropout):
    dqn = dqn_dropout
    env = gym.make(ENV_ID, dropout=1)
    obs, info = env.reset(seed=3)
    for _ in range(60):
        x_ref, e = obs[2:], obs[:2]
        x_qs = x_ref - e
        channels = info["channel_mask"]
        # every direction available: the model's own greedy action
        assert dqn.act(x_qs, x_ref) == int(dqn.model.predict(obs, deterministic=True)[0])
        action = dqn.act(x_qs, x_ref, channels)
        q = dqn.scores(obs[None])[0]
        assert info["action_mask"][action] and q[action] == q[info["action_mask"]].max()
        obs, _, terminated, truncated, info = env.step(action)
        assert not info["invalid_action"]
        if terminated or truncated:
            obs, info = env.reset()


@pytest.mark.parametrize("trained_with", ["maskable", "maskable_nominal"])
def test_maskable_ppo_never_picks_a_masked_action(trained_with, request):
    maskable = request.getfixturevalue(trained_with)
    env = gym.make(ENV_ID, dropout=1)
    obs, info = env.reset(seed=1)
    invalid = steps = 0
    while steps < 300:
        masks = env.unwrapped.action_masks()
        action, _ = maskable.model.predict(obs, deterministic=True, action_masks=masks)
        x_ref = obs[2:]
        assert maskable.act(x_ref - obs[:2], x_ref, info["channel_mask"]) == int(action)
        obs, _, terminated, truncated, info = env.step(int(action))
        invalid += info["invalid_action"]
        steps += 1
        if terminated or truncated:
            obs, info = env.reset()
    assert invalid == 0
    # the batch path agrees with the single decisions
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (32, 2))
    Xr = X + rng.normal(scale=0.05, size=(32, 2))
    masks = rng.random((32, 4)) > 0.3
    masks[:, 0] = True
    labels = maskable.act_batch(X, Xr, masks)
    assert labels.tolist() == [maskable.act(X[i], Xr[i], masks[i]) for i in range(32)]
    assert all(maskable.scenario.alphabet(masks[i]).contains(int(labels[i])) for i in range(32))


def test_closed_loop_report_judges_peers_like_our_dqn(maskable):
    loop = closed_loop_report(maskable)
    assert list(loop.nominal.yardsticks) == ["reward-matched MPC N=3", "paper-weights MPC N=3"]
    for row in loop.rows:
        assert np.isfinite(row.policy_cost) and row.feasible == 1.0 and np.isfinite(row.ratio)


def test_saved_zip_evaluates_in_the_pipeline_and_the_cli(dqn, tmp_path):
    path = save_model(dqn.model, tmp_path / "agent")
    assert path.name == "agent.zip"
    report, folder = evaluate_model(path, out=tmp_path / "report")
    assert report.kind == "dqn" and report.model["name"] == "SB3 DQN"
    assert np.isfinite(report.closed_loop.nominal.policy_cost)
    assert (folder / "report.json").exists() and (folder / "closed_loop.png").exists()
    proc = subprocess.run(
        [sys.executable, "-m", "mpcq", "evaluate", str(path), "--out", str(tmp_path / "cli")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    recorded = json.loads((tmp_path / "cli" / "report.json").read_text())
    assert recorded["closed_loop"]["rows"][0]["policy_cost"] == pytest.approx(
        report.closed_loop.nominal.policy_cost
    )


def test_plain_model_save_needs_a_scenario_and_the_algorithm_is_detected(maskable, tmp_path):
    plain = tmp_path / "plain.zip"
    maskable.model.save(plain)
    with pytest.raises(MpcqInputError, match="records no scenario"):
        load_sb3_policy(plain)
    policy = load_sb3_policy(plain, scenario="paper")
    assert policy.algorithm == "maskable-ppo" and isinstance(policy.model, MaskablePPO)
    x_qs, x_ref = np.array([0.4, -0.2]), np.array([0.45, -0.17])
    assert policy.act(x_qs, x_ref, [True, False, True, True]) == maskable.act(x_qs, x_ref, [1, 0, 1, 1])
    with pytest.raises(MpcqInputError, match="trained on another scenario"):
        load_sb3_policy(plain, scenario=LINE)
    with pytest.raises(MpcqInputError, match="cannot load"):
        load_sb3_policy(plain, scenario="paper", algorithm="dqn")
    proc = subprocess.run(
        [sys.executable, "-m", "mpcq", "evaluate", str(plain)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 2 and "records no scenario" in proc.stderr and "Traceback" not in proc.stderr


def test_adapter_refuses_what_does_not_fit():
    model = DQN("MlpPolicy", gym.make(ENV_ID), seed=0, device="cpu")
    assert sb3_policy(model).scenario.name == "paper"
    with pytest.raises(MpcqInputError, match="trained on another scenario"):
        sb3_policy(model, LINE)
    with pytest.raises(MpcqInputError, match="unknown algorithm"):
        train_sb3("sac", 10)
    with pytest.raises(MpcqInputError, match="x_ref is required"):
        sb3_policy(model).act([0.0, 0.0])
    assert isinstance(sb3_policy(model), mpcq.Policy)


@pytest.mark.parametrize("algorithm", ["ppo", "a2c"])
def test_actor_critic_models_decide_by_their_logits_and_are_detected(algorithm, tmp_path):
    from stable_baselines3 import A2C, PPO

    cls = {"ppo": PPO, "a2c": A2C}[algorithm]
    model = cls("MlpPolicy", gym.make(ENV_ID), seed=0, device="cpu")
    policy = sb3_policy(model)
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (16, 2))
    Xr = X + rng.normal(scale=0.05, size=(16, 2))
    obs = np.hstack([Xr - X, Xr])
    assert policy.act_batch(X, Xr).tolist() == model.predict(obs, deterministic=True)[0].tolist()
    model.save(tmp_path / "plain.zip")
    assert load_sb3_policy(tmp_path / "plain.zip", scenario="paper").algorithm == algorithm
