"""Behaviour is unchanged by reorganisation: every recorded answer is reproduced exactly.

``tests/integration/behaviour.npz`` was written by :mod:`tests.integration.behaviour` on the code as it
stood before the package was split into layers; the same functions run on today's code must give
the same labels, patterns, costs, statuses and node counts (costs to the last bit, where the same
arithmetic runs; within 1e-12 relative where a merge reordered it). One deliberate change since: the
general branch and bound bounds problems with switching terms by the cost-to-go of ``(x, u_prev)``
(:func:`mpcq.solvers.general.lq_bound`), so on those its node counts (``FEWER_NODES``) may only fall,
every answer staying the same. A second: its search skips the canonical second pass where nothing
the first cut is within the tolerance of the optimum (docs/design.md §1), so its node counts on
every scenario of the general class may only fall too, with the same answers.

One allowance that is not a change: where two sequences tie exactly (as the paper's mirrored
channels do: -1 on one, +1 on its mirror), sphere decoding picks one by the rounding of its
factorisation, which follows the machine's LAPACK. The record was written on an AMD EPYC; on an
Intel Xeon seven of the ``u`` arrays of sphere decoding (``sphere``, and ``exact`` on ``ternary16``,
which is sphere decoding there) take the other sequence of such ties, with every cost, status and
node count the same. There an exact solver's different ``u`` is accepted only where it is a tie: it
respects the instance's mask and its cost under the model equals the recorded sequence's to 1e-12.
"""

from pathlib import Path

import numpy as np
import pytest

import mpcq
from mpcq.core.horizon import HorizonModel

from . import behaviour

RECORD = Path(__file__).parent / "behaviour.npz"
#: node counts of the general branch and bound on scenarios with switching terms (see the module),
#: and of the general branch and bound on any scenario of the general class (the skipped second pass)
FEWER_NODES = {
    "batch/binary-neuromimetic/N2/nodes",
    "dataset/binary-neuromimetic/nodes",
    "dataset/npc-drive/nodes",
    "solve/binary-neuromimetic/N2/exact/nodes",
    "solve/npc-drive/N1/exact/nodes",
    "solve/npc-drive/N2/exact/nodes",
    "solve/npc-drive/N3/exact/nodes",
    "solve/tracking-example/N3/exact/nodes",
}


@pytest.fixture(scope="module")
def now() -> dict:
    return behaviour.record()


@pytest.fixture(scope="module")
def recorded() -> dict:
    with np.load(RECORD) as data:
        return {key: data[key] for key in data.files}


def test_the_record_covers_the_same_cases(now, recorded):
    assert sorted(now) == sorted(recorded)


@pytest.mark.parametrize("section", [s.__name__ for s in behaviour.SECTIONS])
def test_answers_equal_the_record(now, recorded, section):
    prefixes = {
        "exact_solvers": ("solve/", "batch/", "first_move_costs/"),
        "general_solvers": ("solve/npc-drive", "solve/tracking-example", "first_move_costs/tracking"),
        "closed_loops": ("simulate/",),
        "datasets": ("dataset/",),
        "drive": ("drive/",),
        "environment": ("env/",),
        "pattern_loop": ("pattern_loop/",),
    }[section]
    keys = [k for k in recorded if k.startswith(prefixes)]
    assert keys
    for key in keys:
        want, got = recorded[key], np.asarray(now[key])
        assert got.shape == want.shape, key
        if key in FEWER_NODES:
            assert np.all(got <= want) and got.sum() < want.sum(), key
        elif want.dtype.kind == "f":
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=key)
        elif key.endswith("/u") and key.startswith(("solve/", "batch/")) and not np.array_equal(got, want):
            assert_ties(key, want, got)
        else:
            np.testing.assert_array_equal(got, want, err_msg=key)


def assert_ties(key: str, want: np.ndarray, got: np.ndarray) -> None:
    """Each instance where an exact solver's ``u`` differs from the record is a tie (see the module):
    the new sequence respects the instance's mask and costs what the recorded one does."""
    section, name, horizon = key.split("/")[:3]
    sc, N = mpcq.load_scenario(name), int(horizon[1:])
    X, Xr, masks = behaviour._states(sc, 24, seed=N)
    model = HorizonModel(sc, N)
    for i in np.flatnonzero(np.any(got != want, axis=(1, 2))):
        mask = masks[i] if section == "solve" else None
        if mask is not None:
            assert not np.any(got[i][:, ~mask]), (key, i, "a dropped channel used")
        recorded, now = model.cost(X[i], Xr[i], want[i]), model.cost(X[i], Xr[i], got[i])
        assert now == pytest.approx(recorded, rel=1e-12, abs=1e-15), (key, i, recorded, now)
