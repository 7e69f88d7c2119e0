"""python-control systems in and out: Scenario.from_statespace, to_statespace, load_scenario(sys)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import mpcq
from mpcq import MPC, MpcqInputError, Scenario, load_scenario

control = pytest.importorskip("control")

PAPER_B = [[1.0, 0, -1, 0], [0, 1, 0, 1]]
PAPER_KEYS = dict(H=[[0, 1], [-1, -2]], P=5 * np.eye(2), Q=5 * np.eye(2), R=0.05 * np.eye(4))


def test_paper_from_control_ss_is_the_builtin():
    plant = control.ss(np.zeros((2, 2)), PAPER_B, np.eye(2), 0)
    sc = Scenario.from_statespace(plant, h=0.05, name="paper", **PAPER_KEYS)
    paper = load_scenario("paper")
    assert sc.to_dict() == paper.to_dict()
    assert sc.fingerprint == paper.fingerprint
    assert np.array_equal(sc.Ad, paper.Ad) and np.array_equal(sc.Bd, paper.Bd)
    # an unnamed system (python-control calls it sys[k]) gives "custom"; the fingerprint ignores names
    unnamed = Scenario.from_statespace(plant, h=0.05, **PAPER_KEYS)
    assert unnamed.name == "custom" and unnamed.fingerprint == paper.fingerprint
    named = control.ss(np.zeros((2, 2)), PAPER_B, np.eye(2), 0, name="arm")
    assert Scenario.from_statespace(named, h=0.05, **PAPER_KEYS).name == "arm"
    # the MPC on it decides exactly as on the built-in
    x_qs, x_ref = np.array([0.4, -0.2]), np.array([0.45, -0.17])
    assert MPC(sc, 3).solve(x_qs, x_ref).first == MPC(paper, 3).solve(x_qs, x_ref).first


def test_continuous_round_trip_with_an_output_matrix():
    A = np.array([[0.0, 1.0, 0.0], [-2.0, -0.5, 1.0], [0.0, 0.0, -1.0]])
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    K = np.array([[-1.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    plant = control.ss(A, B, C, np.zeros((2, 2)))
    sc = Scenario.from_statespace(plant, h=0.1, K=K, P=np.eye(2), Q=np.eye(2), R=0.1 * np.eye(2), name="c3")
    assert sc.p == 2 and np.array_equal(sc.C, C) and np.allclose(sc.H, A + B @ K)
    back = sc.to_statespace()
    assert back.dt == 0 and back.name == "c3"
    for got, want in ((back.A, A), (back.B, B), (back.C, C), (back.D, np.zeros((2, 2)))):
        assert np.array_equal(got, want)
    # the same through load_scenario, and the MPC solves with the p x p weights
    assert load_scenario(plant, h=0.1, K=K, P=np.eye(2), Q=np.eye(2), R=0.1 * np.eye(2)).fingerprint == (
        sc.fingerprint
    )
    sol = MPC(sc, 2).solve(np.array([0.3, 0.0, -0.2]), np.array([0.35, 0.05, -0.25]))
    assert sol.status == "optimal" and np.isfinite(sol.cost) and sol.u.shape == (2, 2)


def test_discrete_system_is_taken_as_ad_bd():
    paper = load_scenario("paper")
    plant = control.ss(paper.Ad, paper.Bd, np.eye(2), 0, dt=paper.h)
    sc = Scenario.from_statespace(plant, **PAPER_KEYS)
    assert sc.A is None and sc.h == paper.h
    assert np.array_equal(sc.Ad, paper.Ad) and np.array_equal(sc.Bd, paper.Bd)
    assert np.allclose(sc.Phi, paper.Phi)
    back = sc.to_statespace()
    assert back.dt == paper.h and np.array_equal(back.A, paper.Ad) and np.array_equal(back.B, paper.Bd)
    x_qs, x_ref = np.array([0.4, -0.2]), np.array([0.45, -0.17])
    assert MPC(sc, 3).solve(x_qs, x_ref).first == MPC(paper, 3).solve(x_qs, x_ref).first
    # the same h may be repeated; a different one is refused
    assert Scenario.from_statespace(plant, h=paper.h, **PAPER_KEYS).h == paper.h
    with pytest.raises(MpcqInputError, match="differs from the discrete system's dt"):
        Scenario.from_statespace(plant, h=0.1, **PAPER_KEYS)


def test_tracking_scenario_from_a_statespace_needs_a_reference():
    plant = control.ss([[0.0]], [[1.0, -1.0]], [[1.0]], [[0.0, 0.0]], dt=0.1)
    sc = Scenario.from_statespace(plant, P=[[1.0]], Q=[[1.0]], R=0.01 * np.eye(2), levels=[0, 1], S1=0.05)
    assert sc.tracking and sc.switching and sc.levels == ((0, 1), (0, 1))
    sol = MPC(sc, 3).solve([0.0], reference=np.full((4, 1), 1.0))
    assert sol.status == "optimal" and int(sol.u[0, 0]) == 1


@pytest.mark.parametrize(
    ("make", "keys", "match"),
    [
        (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], [[0.5]]), {"h": 0.1}, "nonzero feedthrough D"),
        (lambda: control.ss([[0.5]], [[1.0]], [[1.0]], 0, dt=True), {}, "no sample time"),
        (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), {}, "give the sample time h"),
        (lambda: control.tf([1], [1, 1]), {"h": 0.1}, r"convert it with control.ss\(sys\)"),
        (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), {"h": 0.1, "C": [[2.0]]}, "come from the"),
        (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), {"h": 0.1, "H": [[1.0]]}, "Hurwitz"),
    ],
)
def test_bad_systems_are_refused_in_one_line(make, keys, match):
    with pytest.raises(MpcqInputError, match=match) as err:
        Scenario.from_statespace(make(), P=[[1.0]], Q=[[1.0]], R=[[1.0]], **keys)
    assert "\n" not in str(err.value)


def test_load_scenario_keywords_need_a_statespace_and_w_cannot_go_out():
    with pytest.raises(MpcqInputError, match="only with a control.StateSpace"):
        load_scenario("paper", h=0.1)
    sc = Scenario.from_matrices(
        A=[[0.0]], B=[[1.0, -1.0]], h=0.1, H=[[-1.0]], P=[[1]], Q=[[1]], R=np.eye(2), w=0.01
    )
    with pytest.raises(MpcqInputError, match="affine term w"):
        sc.to_statespace()


def test_missing_python_control_is_one_clear_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # what an absent package looks like to import
    with pytest.raises(
        MpcqInputError, match=r"python-control is not installed; pip install 'mpcq\[control\]'"
    ):
        load_scenario("paper").to_statespace()
    # the type check of load_scenario needs no import: built-in names still load
    assert mpcq.load_scenario("paper").name == "paper"
