"""The DQN agent: the C-DQN loss, learning on a small run, masks, checkpoints."""

import numpy as np
import pytest
import torch

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.learn.rl.dqn import DQNConfig, cdqn_loss, train_dqn


def test_cdqn_loss_is_the_elementwise_max_on_a_hand_computed_batch():
    q_taken = torch.tensor([1.0, 2.0, -1.0], requires_grad=True)
    q_next_target = torch.tensor([0.5, 3.0, 0.0])
    q_next_online = torch.tensor([2.0, 1.0, 4.0], requires_grad=True)
    rewards = torch.tensor([0.0, -1.0, 1.0])
    dones = torch.tensor([0.0, 0.0, 1.0])
    gamma = 0.5
    # l_DQN = (r + γ(1-d) Q'_target - Q)^2 = (0.25-1)^2, (-1+1.5-2)^2, (1-(-1))^2 = 0.5625, 2.25, 4
    # l_MSBE = (r + γ(1-d) Q'_online - Q)^2 = (1-1)^2, (-1+0.5-2)^2, 4 = 0, 6.25, 4
    loss = cdqn_loss(q_taken, q_next_target, q_next_online, rewards, dones, gamma)
    assert loss.item() == pytest.approx((0.5625 + 6.25 + 4.0) / 3)
    assert cdqn_loss(
        q_taken, q_next_target, q_next_online, rewards, dones, gamma, "dqn"
    ).item() == pytest.approx((0.5625 + 2.25 + 4.0) / 3)
    loss.backward()
    assert q_next_online.grad[1] != 0  # the MSBE's residual gradient reaches the next-state value
    assert q_next_online.grad[0] == 0  # where l_DQN is larger, only it counts


@pytest.fixture(scope="module")
def short_run():
    config = DQNConfig(episodes=60, steps=50, learning_starts=500, eps_fraction=0.5, seed=1)
    return train_dqn(config)


def test_short_training_improves_the_return(short_run):
    _, history = short_run
    first, last = np.mean(history.returns[:10]), np.mean(history.returns[-10:])
    assert last > first + 0.5 * abs(first), (first, last)  # measured: -1750 -> -136


def test_masked_dqn_decisions_are_available_and_checkpoints_round_trip(short_run, tmp_path, paper):
    policy, _ = short_run
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (200, 2))
    Xr = X + rng.normal(scale=0.05, size=(200, 2))
    masks = rng.random((200, 4)) > 0.4
    labels = policy.act_batch(X, Xr, available=masks)
    assert all(paper.alphabet(masks[i]).contains(labels[i]) for i in range(200))
    policy.save(tmp_path / "dqn")
    loaded = mpcq.load_policy(tmp_path / "dqn")
    assert loaded.meta["kind"] == "mpcq-dqn" and loaded.kind == "dqn"
    np.testing.assert_array_equal(loaded.act_batch(X, Xr, available=masks), labels)
    with pytest.raises(MpcqInputError, match="not an mpcq surrogate"):
        mpcq.load_surrogate(tmp_path / "dqn")


def test_config_validation():
    with pytest.raises(MpcqInputError, match="loss must be"):
        DQNConfig(loss="ppo")
    with pytest.raises(MpcqInputError, match="dropout"):
        DQNConfig(dropout=1.5)
