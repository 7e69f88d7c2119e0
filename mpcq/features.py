"""Policy inputs: the features a learned policy computes from ``(x_qs, x_ref)``.

Examples
--------
>>> import numpy as np, mpcq
>>> from mpcq.features import compute_features, default_features
>>> sc = mpcq.load_scenario("paper")
>>> default_features(sc)
['e', 'v', 'qdir', 'qres']
>>> compute_features(["e", "v"], sc, np.array([[0.9, 0.0]]), np.array([[1.0, 0.0]])).shape
(1, 4)
"""

from __future__ import annotations

import numpy as np

from mpcq.errors import MpcqInputError
from mpcq.scenario import Scenario

__all__ = ["FEATURE_DEFINITIONS", "FeatureMap", "compute_features", "default_features"]

#: Features a policy can use, each a function of (scenario, x_qs, x_ref) over a batch.
FEATURE_DEFINITIONS = {
    "e": "x_ref - x_qs (the emulation error)",
    "v": "(Phi - I) x_ref / h (the direction of the system to emulate)",
    "x_qs": "the quantised state",
    "x_ref": "the state of the system to emulate",
    "qdir": "the alphabet direction nearest the step that would cancel the next error, "
    "(Phi x_ref - Ad x_qs), divided by h (the quantised direction)",
    "qres": "(Phi x_ref - Ad x_qs) / h - qdir (where that step lies within its direction's cell)",
}


def default_features(sc: Scenario) -> list[str]:
    """``[e, v, qdir, qres]``, plus ``x_qs`` unless ``Ad = I``.

    With ``Ad = I`` the error obeys ``e_{j+1} = e_j − h Φ^j v − d_j``: the MPC's decision is a
    function of ``(e, v)`` alone; otherwise the drift ``(Ad − Φ) Φ^j x_ref`` needs a state too. The
    quantised direction ``qdir`` and its residual ``qres`` are functions of those; they tell the
    network where the state lies relative to the direction grid (measured on ``paper``: test
    accuracy 99.2–99.5 % with them, 98.1–98.6 % with ``[e, v]`` alone).
    """
    base = ["e", "v"] if np.allclose(sc.Ad, np.eye(sc.n), atol=1e-12) else ["e", "v", "x_qs"]
    return [*base, "qdir", "qres"]


class FeatureMap:
    """The features ``names`` of a scenario as one function of batched states (B, n) -> (B, F).

    Built once per policy. Every feature but the quantised ones is linear in ``z = [x_qs, x_ref]``,
    so they come from one matrix product (with the step ``Φ x_ref − Ad x_qs`` that ``qdir`` and
    ``qres`` need); the nearest direction is a brute-force search over small alphabets.
    """

    def __init__(self, names: list[str], sc: Scenario) -> None:
        unknown = [name for name in names if name not in FEATURE_DEFINITIONS]
        if unknown:
            raise MpcqInputError(
                f"unknown feature '{unknown[0]}'; choose from {', '.join(FEATURE_DEFINITIONS)}"
            )
        n = sc.n
        eye, zero = np.eye(n), np.zeros((n, n))
        linear = {  # feature = [x_qs, x_ref] @ matrix.T
            "e": np.hstack([-eye, eye]),
            "v": np.hstack([zero, (sc.Phi - eye) / sc.h]),
            "x_qs": np.hstack([eye, zero]),
            "x_ref": np.hstack([zero, eye]),
        }
        self.names = list(names)
        self._sc = sc
        self._n = n
        self._grid = any(name in ("qdir", "qres") for name in names)
        rows = [linear[name] for name in names if name in linear]
        if self._grid:
            rows.append(np.hstack([-sc.Ad, sc.Phi]))  # the step Φ x_ref − Ad x_qs
            self._dirs = sc.alphabet().directions
        self._matrix = np.vstack(rows).T.copy()
        # column order of the output, as blocks of n: linear features in order, then qdir/qres
        self._order = [name for name in names if name in linear]

    def _nearest(self, step: np.ndarray) -> np.ndarray:
        if len(self._dirs) > 256 or len(step) > 4096:
            return self._dirs[self._sc.alphabet().nearest(step)]
        dist = ((step[:, None, :] - self._dirs[None, :, :]) ** 2).sum(axis=2)
        return self._dirs[np.argmin(dist, axis=1)]

    def __call__(self, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        lin = np.concatenate([x_qs, x_ref], axis=1) @ self._matrix
        if not self._grid:
            return lin
        n = self._n
        step = lin[:, -n:]
        nearest = self._nearest(step)
        blocks = {name: lin[:, i * n : (i + 1) * n] for i, name in enumerate(self._order)}
        blocks["qdir"] = nearest / self._sc.h
        blocks["qres"] = (step - nearest) / self._sc.h
        return np.concatenate([blocks[name] for name in self.names], axis=1)


def compute_features(names: list[str], sc: Scenario, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """The feature matrix (B, F) for states (B, n)."""
    return FeatureMap(names, sc)(x_qs, x_ref)
