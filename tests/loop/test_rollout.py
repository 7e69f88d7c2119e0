import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.evaluate.simulation import trajectory_frame
from mpcq.loop.dropout import ChannelDropout
from mpcq.loop.protocol import unit_circle_points


class GreedyPolicy:
    """A hand-written policy: the available direction closest to the reference's next move."""

    kind, horizon, has_labels, description = "surrogate", 1, True, "greedy"

    def __init__(self, sc):
        self.sc = self.scenario = sc

    def act(self, x_qs, x_ref=None, available=None, *, u_prev=None, reference=None):
        al = self.sc.alphabet(available)
        target = self.sc.Phi @ x_ref - self.sc.Ad @ x_qs
        return int(al.nearest(target))


def test_mpc_closed_loop_follows_the_reference(paper):
    traj = mpcq.simulate(paper, mpcq.MPC(paper, 3), x0=[1.0, 0.0], steps=100)
    assert traj.x_qs.shape == (101, 2) and traj.patterns.shape == (100, 4)
    assert np.max(np.linalg.norm(traj.errors, axis=1)) < 0.1  # within two grid steps
    assert all(s == "optimal" for s in traj.status)
    # the applied patterns reproduce the quantised trajectory
    np.testing.assert_allclose(np.diff(traj.x_qs, axis=0), traj.patterns @ paper.Bd.T, atol=1e-15)
    np.testing.assert_allclose(traj.x_ref[-1], np.linalg.matrix_power(paper.Phi, 100) @ [1, 0])


def test_dropout_is_seeded_and_respected(paper):
    mpc = mpcq.MPC(paper, 2)
    a = mpcq.simulate(paper, mpc, x0=[0.0, 1.0], steps=30, dropout=1, seed=4)
    b = mpcq.simulate(paper, mpc, x0=[0.0, 1.0], steps=30, dropout=1, seed=4)
    np.testing.assert_array_equal(a.masks, b.masks)
    np.testing.assert_array_equal(a.patterns, b.patterns)
    assert np.all((~a.masks).sum(axis=1) == 1)
    assert np.all(a.patterns[~a.masks] == 0)
    c = mpcq.simulate(paper, mpc, x0=[0.0, 1.0], steps=30, dropout=1, seed=5)
    assert not np.array_equal(a.masks, c.masks)


def test_any_policy_with_act(paper):
    traj = mpcq.simulate(paper, GreedyPolicy(paper), x0=[0.6, 0.8], steps=40, dropout=0.3, seed=1)
    assert traj.status == ["policy"] * 40
    assert np.all(traj.patterns[~traj.masks] == 0)
    frame = trajectory_frame([traj])
    assert len(frame) == 41 and {"x_qs_0", "label", "mask_3", "e_1"} <= set(frame.columns)


def test_dropout_validation():
    with pytest.raises(MpcqInputError):
        ChannelDropout(count=1, p=0.2)
    with pytest.raises(MpcqInputError):
        ChannelDropout(p=1.0)
    with pytest.raises(MpcqInputError, match="cannot drop 4 of 4"):
        ChannelDropout(count=4).sample(np.random.default_rng(0), 4)


def test_unit_circle_points():
    pts = unit_circle_points(8)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0)
