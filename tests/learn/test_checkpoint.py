"""mpcq.learn.policy: one protocol for every controller, an explicit kind, one checkpoint format."""

import json

import numpy as np
import pytest
import torch

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.policy import Policy
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.network import build_network
from mpcq.learn.rl.dqn import q_policy
from mpcq.learn.transfer import map_policy


@pytest.fixture(scope="module")
def dqn(paper):
    torch.manual_seed(0)
    return q_policy(build_network(4, [16], len(paper.alphabet())), paper, 16)


@pytest.fixture(scope="module")
def surrogate(dqn, paper):
    meta = {**dqn.meta, "kind": "mpcq-surrogate", "horizon": 3}
    return MLPPolicy(paper, dqn.layers, dqn.mean, dqn.scale, dqn.features, meta)


def test_every_controller_satisfies_the_protocol_with_its_kind(paper, dqn, surrogate):
    mpc = mpcq.MPC(paper, 3)
    mapped = map_policy(surrogate, [[0, 1], [-1, 0]], "paper-rotated")
    for policy, kind in ((mpc, "mpc"), (surrogate, "surrogate"), (dqn, "dqn"), (mapped, "surrogate")):
        assert isinstance(policy, Policy) and policy.kind == kind
    assert (
        mpc.description == "exact MPC (N=3)"
        and dqn.description == "DQN"
        and surrogate.description == "surrogate (N=3)"
    )


def test_act_and_act_batch_agree_for_every_kind(paper, dqn, surrogate):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (20, 2))
    Xr = X + rng.normal(scale=0.05, size=(20, 2))
    masks = rng.random((20, 4)) > 0.3
    for policy in (mpcq.MPC(paper, 2), dqn, surrogate):
        batch = policy.act_batch(X, Xr, available=masks)
        assert [policy.act(X[i], Xr[i], masks[i]) for i in range(20)] == batch.tolist()
        assert all(paper.alphabet(masks[i]).contains(batch[i]) for i in range(20))


def test_act_pattern_applies_the_chosen_direction_for_every_kind(paper, dqn, surrogate):
    rng = np.random.default_rng(1)
    mpc = mpcq.MPC(paper, 2)
    mapped = map_policy(surrogate, [[0, 1], [-1, 0]], "paper-rotated")
    for policy in (mpc, dqn, surrogate, mapped):
        for _ in range(10):
            x = rng.uniform(-1, 1, 2)
            xr = x + rng.normal(scale=0.05, size=2)
            mask = rng.random(4) > 0.3
            u = policy.act_pattern(x, xr, mask)
            assert u.dtype == np.int8 and u.shape == (4,) and np.all(u[~mask] == 0)
            label = policy.act(x, xr, mask)
            assert policy.scenario.alphabet().label_of_pattern(u) == label


def test_checkpoints_carry_a_schema_and_load_by_kind(tmp_path, dqn, surrogate):
    dqn.save(tmp_path / "dqn")
    surrogate.save(tmp_path / "sur")
    assert json.loads((tmp_path / "dqn" / "model.json").read_text())["schema"] == "mpcq-dqn/1"
    assert json.loads((tmp_path / "sur" / "model.json").read_text())["schema"] == "mpcq-surrogate/1"
    assert (
        load_policy(tmp_path / "dqn").kind == "dqn" and mpcq.load_policy(tmp_path / "sur").kind == "surrogate"
    )
    with pytest.raises(MpcqInputError, match="not an mpcq surrogate checkpoint"):
        mpcq.load_surrogate(tmp_path / "dqn")
    with pytest.raises(MpcqInputError, match="unknown policy kind"):
        MLPPolicy(dqn.scenario, dqn.layers, dqn.mean, dqn.scale, dqn.features, {"kind": "mpcq-other"})
