import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpcq.common.errors import AlphabetTooLargeError, MpcqInputError
from mpcq.core.alphabet import Alphabet, all_patterns


def test_paper_alphabet_is_the_5x5_grid(paper):
    al = paper.alphabet()
    assert len(al) == 25 and al.zero_label == 12
    grid = np.array(list(itertools.product(range(-2, 3), repeat=2))) * 0.05
    np.testing.assert_allclose(al.directions, grid, atol=1e-15)  # lexicographic order
    np.testing.assert_allclose(al.directions[12], 0.0)
    # cost = 0.05 x number of active channels, the fewest that reach the direction
    active = np.abs(grid / 0.05).sum(axis=1)
    np.testing.assert_allclose(al.costs, 0.05 * active)
    np.testing.assert_allclose(al.patterns @ paper.Bd.T, al.directions, atol=1e-15)


def test_ties_go_to_the_lexicographically_smallest_pattern(paper):
    al = paper.alphabet()
    # (h, 0) is u1 = 1 or u3 = -1, both cost 0.05: (0,0,-1,0) < (1,0,0,0)
    assert al.patterns[17].tolist() == [0, 0, -1, 0]
    # (0, h) is u2 = 1 or u4 = 1: (0,0,0,1) < (0,1,0,0)
    assert al.patterns[13].tolist() == [0, 0, 0, 1]


def test_mask_uses_the_cheapest_available_pattern(paper):
    al = paper.alphabet([True, True, False, True])  # channel 3 (the -x channel) dropped
    assert len(al) == 15
    assert al.patterns[al.position(17)].tolist() == [1, 0, 0, 0]  # no longer (0,0,-1,0)
    assert not al.contains(22)  # (2h, 0) needs both x channels
    assert np.all(al.patterns[:, 2] == 0)
    np.testing.assert_allclose(al.patterns @ paper.Bd.T, al.directions, atol=1e-15)


def brute_alphabet(Bd, R, mask=None):
    """Reference: the definition, written out with plain Python loops."""
    m = Bd.shape[1]
    best = {}
    for pat in itertools.product((-1, 0, 1), repeat=m):
        u = np.array(pat)
        if mask is not None and np.any(u[~mask] != 0):
            continue
        key = tuple(np.round(Bd @ u, 7))
        cost = float(u @ R @ u)
        if key not in best or cost < best[key][0] - 1e-12:
            best[key] = (cost, pat)
    return sorted(best.items())


@settings(max_examples=40, deadline=None)
@given(
    B=st.lists(st.lists(st.integers(-2, 2), min_size=4, max_size=4), min_size=2, max_size=3),
    weights=st.lists(st.floats(0.1, 2.0), min_size=4, max_size=4),
    mask=st.lists(st.booleans(), min_size=4, max_size=4),
)
def test_alphabet_matches_its_definition(B, weights, mask):
    Bd = 0.1 * np.array(B, dtype=float)
    R = np.diag(weights)
    mask = np.array(mask)
    full = Alphabet.build(Bd, R)
    for al, msk in ((full, None), (full.restrict(mask), mask)):
        ref = brute_alphabet(Bd, R, msk)
        assert len(al) == len(ref)
        np.testing.assert_allclose(al.directions, [k for k, _ in ref], atol=1e-7)
        np.testing.assert_allclose(al.costs, [c for _, (c, _) in ref], rtol=1e-12)
        assert [tuple(p) for p in al.patterns] == [p for _, (_, p) in ref]


def test_label_of_pattern_is_consistent(paper):
    al = paper.alphabet()
    pats = all_patterns(4)
    labels = al.label_of_pattern(pats)
    np.testing.assert_allclose(al.directions[labels], pats @ paper.Bd.T, atol=1e-15)
    with pytest.raises(MpcqInputError):
        al.label_of_pattern([2, 0, 0, 0])


def test_near_duplicates_merge():
    eps = 1e-12
    Bd = np.array([[1.0, 1.0 + eps, 0.0], [0.0, 0.0, 1.0]])
    al = Alphabet.build(Bd, np.eye(3))
    # 3 x-moves from (u1 + u2) in {-2..2} minus the merged near-duplicates
    assert len(al) == 5 * 3


def test_nearest_uses_available_directions(paper):
    al = paper.alphabet()
    assert al.nearest([0.051, -0.001]) == 17
    assert al.nearest([0.0, 0.0], exclude_zero=True) != 12
    masked = paper.alphabet([True, False, False, True])
    assert masked.nearest([-0.1, 0.0]) in masked.labels


def test_mask_validation(paper):
    with pytest.raises(MpcqInputError, match="one entry per channel"):
        paper.alphabet([True, False])
    with pytest.raises(MpcqInputError, match="booleans"):
        paper.alphabet([0, 2, 1, 1])


def test_large_m_is_refused_clearly():
    with pytest.raises(AlphabetTooLargeError, match="u directly"):
        all_patterns(16)
