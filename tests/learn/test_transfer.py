"""Mapping-based transfer (Section IV): equivariance, the nearest-direction mappers, refusals, Theorem 1."""

import warnings

import numpy as np
import pytest
import torch

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.network import build_network
from mpcq.learn.rl.dqn import q_policy
from mpcq.learn.transfer import (
    NearestDirection,
    absorb,
    check_transfer,
    hebb_oja_nearest,
    map_policy,
    output_permutation,
    transfer_target,
)
from mpcq.loop.mpc import MPC
from mpcq.loop.rollout import simulate

ROTATE = np.array([[0.0, 1.0], [-1.0, 0.0]])
SKEW = np.array([[1.0, 0.5], [-0.5, 1.0]])


@pytest.fixture(scope="module")
def rotated():
    return mpcq.load_scenario("paper-rotated")


@pytest.fixture(scope="module")
def random_dqn(paper):
    """An untrained Q network (seeded): the transfer identities hold for any weights."""
    torch.manual_seed(3)
    net = build_network(4, [200], len(paper.alphabet()))
    return q_policy(net, paper, 200)


def test_the_exact_mpc_is_equivariant_under_the_invariant_rotation(paper, rotated):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (60, 2))
    Xr = X + rng.normal(scale=0.06, size=(60, 2))
    perm, exact = output_permutation(paper, ROTATE, rotated)
    assert exact
    for N in (1, 3):
        src = MPC(paper, N).first_move_costs(X, Xr)
        tgt = MPC(rotated, N).first_move_costs(X @ ROTATE.T, Xr @ ROTATE.T)
        # the cost of every first move O d on the target equals the cost of d on the source
        np.testing.assert_allclose(tgt, src[:, perm], rtol=1e-9, atol=1e-12)
    for i in range(20):
        s = MPC(paper, 3).solve(X[i], Xr[i])
        t = MPC(rotated, 3).solve(ROTATE @ X[i], ROTATE @ Xr[i])
        assert t.cost == pytest.approx(s.cost, rel=1e-9)
        costs = src[i]
        if np.sum(costs <= costs.min() + 1e-9 * (1 + abs(costs.min()))) == 1:  # no tie: the same move
            np.testing.assert_allclose(
                rotated.alphabet().directions[t.first], ROTATE @ paper.alphabet().directions[s.first]
            )


def test_kdtree_and_hebb_oja_pick_the_same_direction_under_every_mask(paper):
    rng = np.random.default_rng(1)
    V = rng.normal(scale=0.07, size=(300, 2))
    masks = [None] + [np.array([(k >> i) & 1 for i in range(4)], bool) for k in range(1, 15)]
    kd, hebb = NearestDirection(paper, "kdtree"), NearestDirection(paper, "hebb-oja")
    for mask in masks:
        np.testing.assert_array_equal(kd(V, mask), hebb(V, mask))
        assert np.all(np.isin(kd(V, mask), paper.alphabet(mask).labels))
    # and both are the brute-force nearest direction
    dirs = paper.alphabet().directions
    brute = np.argmin(((V[:, None, :] - dirs[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(hebb_oja_nearest(dirs, V), brute)


def test_the_nonsimilar_case_is_refused_clearly_unless_allowed(paper):
    skewed = mpcq.load_scenario("paper-skewed")
    with pytest.raises(
        MpcqInputError, match=r"eigenvalues of H_o -2\.5, -0\.5 vs H -1, -1.*--allow-nonsimilar"
    ):
        check_transfer(paper, SKEW, skewed)
    with pytest.warns(UserWarning, match="not O H O⁻¹"):
        check = check_transfer(paper, SKEW, skewed, allow_nonsimilar=True)
    assert check.channels == "mapped" and check.exact_snap and not check.alphabet_invariant
    with pytest.raises(MpcqInputError, match="O must be 2x2"):
        check_transfer(paper, np.eye(3), skewed)
    with pytest.raises(MpcqInputError, match="singular"):
        check_transfer(paper, [[1, 2], [2, 4]], skewed)
    other = transfer_target(paper, ROTATE, [[-2, 1], [-1, 0]])
    bad_b = mpcq.Scenario.from_dict({**other.to_dict(), "B": [[1, 0, 0, 0], [0, 1, 0, 1]]})
    with pytest.raises(MpcqInputError, match="B must be"):
        check_transfer(paper, ROTATE, bad_b)


def test_zero_shot_transfer_conjugates_the_closed_loop(paper, rotated, random_dqn):
    mapped = map_policy(random_dqn, ROTATE, rotated)
    assert mapped.check.similar and mapped.check.alphabet_invariant and mapped.check.exact_snap
    for x0 in ([1.0, 0.0], [0.3, -0.8]):
        src = simulate(paper, random_dqn, x0, 40)
        tgt = simulate(rotated, mapped, ROTATE @ np.array(x0), 40)
        np.testing.assert_allclose(tgt.x_qs, src.x_qs @ ROTATE.T, atol=1e-12)
        assert tgt.tracking_cost == pytest.approx(src.tracking_cost, rel=1e-9)


@pytest.mark.parametrize("target,O", [("paper-rotated", ROTATE), ("paper-skewed", SKEW)])
@pytest.mark.parametrize("mapper", ["kdtree", "hebb-oja"])
def test_mapped_policies_only_pick_available_directions(random_dqn, target, O, mapper):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mapped = map_policy(random_dqn, O, target, mapper, allow_nonsimilar=True)
    sc = mapped.scenario
    rng = np.random.default_rng(2)
    Z = rng.uniform(-1, 1, (150, 2))
    Zr = Z + rng.normal(scale=0.05, size=(150, 2))
    masks = rng.random((150, 4)) > 0.4
    labels = mapped.act_batch(Z, Zr, available=masks)
    assert all(sc.alphabet(masks[i]).contains(labels[i]) for i in range(150))
    assert all(mapped.act(Z[i], Zr[i], available=masks[i]) == labels[i] for i in range(0, 150, 15))


@pytest.mark.parametrize("target,O", [("paper-rotated", ROTATE), ("paper-skewed", SKEW)])
def test_the_absorbed_first_layer_gives_the_q_values_of_the_transformed_input(random_dqn, target, O):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        net = absorb(random_dqn, O, target, allow_nonsimilar=True)
    perm = np.array(net.meta["transfer"]["output_permutation"])
    assert net.meta["transfer"]["exact_permutation"] and sorted(perm) == list(range(25))
    rng = np.random.default_rng(4)
    Z = rng.uniform(-1, 1, (100, 2))
    Zr = Z + rng.normal(scale=0.05, size=(100, 2))
    O_inv = np.linalg.inv(O)
    q_target = net.logits(Z, Zr)
    q_source = random_dqn.logits(Z @ O_inv.T, Zr @ O_inv.T)
    np.testing.assert_allclose(q_target, q_source[:, perm], rtol=1e-10, atol=1e-10)
    # so its greedy policy is the zero-shot mapped one
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mapped = map_policy(random_dqn, O, target, allow_nonsimilar=True)
    np.testing.assert_array_equal(net.act_batch(Z, Zr), mapped.act_batch(Z, Zr))


def test_absorb_refuses_a_surrogate(paper):
    dqn = q_policy(build_network(4, [8], 25), paper, 8)
    fake = MLPPolicy(
        paper, dqn.layers, dqn.mean, dqn.scale, dqn.features, {**dqn.meta, "kind": "mpcq-surrogate"}
    )
    assert fake.kind == "surrogate"
    with pytest.raises(MpcqInputError, match="needs a DQN"):
        absorb(fake, ROTATE, "paper-rotated")
