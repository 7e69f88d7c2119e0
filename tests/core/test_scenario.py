import numpy as np
import pytest
import scipy.linalg

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario

from ..helpers import random_scenario


def test_paper_matches_section_v(paper):
    assert paper.n == 2 and paper.m == 4 and paper.h == 0.05
    np.testing.assert_array_equal(paper.H, [[0, 1], [-1, -2]])
    np.testing.assert_allclose(paper.Ad, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(paper.Bd, 0.05 * paper.B, atol=1e-15)  # A = 0: Bd = hB
    np.testing.assert_allclose(paper.Phi, scipy.linalg.expm(0.05 * paper.H), rtol=1e-14)
    np.testing.assert_array_equal(paper.R, 0.05 * np.eye(4))


def test_zero_order_hold_against_quadrature():
    sc = random_scenario(3)
    s = np.linspace(0.0, sc.h, 2001)
    integrand = np.array([scipy.linalg.expm(sc.A * t) for t in s])
    integral = np.trapezoid(integrand, s, axis=0)
    np.testing.assert_allclose(sc.Ad, scipy.linalg.expm(sc.A * sc.h), rtol=1e-13)
    np.testing.assert_allclose(sc.Bd, integral @ sc.B, rtol=1e-6, atol=1e-9)


def test_toml_round_trip(tmp_path, paper):
    path = tmp_path / "paper.toml"
    path.write_text(paper.to_toml())
    back = load_scenario(path)
    for key in ("A", "B", "H", "P", "Q", "R"):
        np.testing.assert_array_equal(getattr(back, key), getattr(paper, key))
    assert back.h == paper.h and back.name == "paper"


def test_gain_instead_of_h(tmp_path):
    path = tmp_path / "gain.toml"
    path.write_text(
        'name = "gain"\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\nK = [[-1.0, -2.0]]\n'
        "h = 0.1\nP = [[1.0, 0.0], [0.0, 1.0]]\nQ = [[1.0, 0.0], [0.0, 1.0]]\nR = [[0.1]]\n"
    )
    sc = load_scenario(path)
    np.testing.assert_allclose(sc.H, [[0, 1], [-1, -2]])
    assert sc.K is not None


GOOD = dict(
    A=np.zeros((2, 2)),
    B=[[1, 0, -1, 0], [0, 1, 0, 1]],
    h=0.05,
    H=[[0, 1], [-1, -2]],
    P=5 * np.eye(2),
    Q=5 * np.eye(2),
    R=0.05 * np.eye(4),
)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"A": np.zeros((2, 3))}, "A must be 2x2"),
        ({"B": np.zeros((3, 4))}, "B must have n=2 rows"),
        ({"H": [[0, 1, 0], [1, 0, 0]]}, "H must be 2x2"),
        ({"H": [[0, 1], [-1, 2]]}, "Hurwitz"),
        ({"H": [[0, 1], [-1, 0]]}, "Hurwitz"),
        ({"A": [[np.nan, 0], [0, 0]]}, "NaN"),
        ({"R": np.diag([0.05, 0.05, 0.05, -0.01])}, "R must be positive semidefinite"),
        ({"P": -np.eye(2)}, "P must be positive definite"),
        ({"Q": np.diag([1.0, -1.0])}, "Q must be positive semidefinite"),
        ({"Q": [[1.0, 0.5], [0.0, 1.0]]}, "Q must be symmetric"),
        ({"R": np.eye(3)}, "R must be 4x4"),
        ({"h": 0.0}, "h must be > 0"),
        ({"h": float("nan")}, "h must be > 0"),
        ({"h": "fast"}, "h must be a number"),
        ({"P": "abc"}, "P must be a matrix"),
    ],
)
def test_each_fault_has_its_message(change, words):
    with pytest.raises(MpcqInputError, match=words):
        Scenario.from_matrices(**{**GOOD, **change})


def test_semidefinite_q_is_accepted():
    Scenario.from_matrices(**{**GOOD, "Q": np.zeros((2, 2))})


def test_a_semidefinite_r_is_accepted_where_the_mpc_hessian_stays_definite():
    """R = 0 on one channel: that channel still moves the state, so every MPC's Hessian is definite
    and no key is needed; R = 0 on all four lets channels 1 and 3 cancel (the same direction with
    opposite signs, no cost): singular, refused by the MPC in one line naming the key, accepted with
    it."""
    one = Scenario.from_matrices(**{**GOOD, "R": np.diag([0.05, 0.05, 0.05, 0.0])})
    assert one.singular_R and not one.allow_singular_R
    for N in (1, 3):
        assert HorizonModel(one, N).hessian_definite
        assert mpcq.MPC(one, N, solver="sphere").solve([0.3, 0.0], [0.4, 0.1]).status == "optimal"
    none = Scenario.from_matrices(**{**GOOD, "R": np.zeros((4, 4))})
    with pytest.raises(MpcqInputError, match="allow_singular_R"):
        mpcq.MPC(none, 2)
    accepted = Scenario.from_matrices(**{**GOOD, "R": np.zeros((4, 4)), "allow_singular_R": True})
    assert mpcq.MPC(accepted, 2).solve([0.3, 0.0], [0.4, 0.1]).status == "optimal"
    with pytest.raises(MpcqInputError, match="factors the MPC's Hessian"):
        mpcq.MPC(accepted, 2, solver="sphere")


def test_h_and_k_are_exclusive():
    with pytest.raises(MpcqInputError, match="exactly one of H"):
        Scenario.from_matrices(**{**GOOD, "K": np.zeros((4, 2))})


def test_bad_files(tmp_path):
    with pytest.raises(MpcqInputError, match="no built-in scenario or file"):
        load_scenario(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("A = [[0, 0]\n")
    with pytest.raises(MpcqInputError, match="not valid TOML"):
        load_scenario(broken)
    partial = tmp_path / "partial.toml"
    partial.write_text("A = [[0.0]]\nh = 0.1\n")
    with pytest.raises(MpcqInputError, match="missing key"):
        load_scenario(partial)


def test_alphabet_is_cached(paper):
    assert paper.alphabet() is paper.alphabet()
    assert paper.alphabet([1, 1, 0, 1]) is paper.alphabet(np.array([True, True, False, True]))
    assert mpcq.load_scenario("paper-rotated").alphabet().directions.shape == (25, 2)


def test_shipped_scenario_file_is_the_builtin(paper):
    from pathlib import Path

    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "paper.toml")
    for key in ("A", "B", "H", "P", "Q", "R", "Ad", "Bd", "Phi"):
        np.testing.assert_array_equal(getattr(sc, key), getattr(paper, key))


def test_overcomplete_family_is_seeded_and_documented():
    a, b = mpcq.load_scenario("overcomplete-m64"), mpcq.load_scenario("overcomplete-m64")
    np.testing.assert_array_equal(a.B, b.B)
    assert (a.n, a.m) == (4, 64) and np.any(a.A != 0)
    np.testing.assert_allclose(a.R, 0.02 * np.eye(64))
    assert np.max(np.linalg.eigvals(a.H).real) < 0
    assert mpcq.MPC(a, 3).method == "box-bnb"
