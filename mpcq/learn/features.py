"""Policy inputs: the features a learned policy computes from ``(x_qs, x_ref)``.

Examples
--------
>>> import numpy as np, mpcq
>>> from mpcq.learn.features import compute_features, default_features
>>> sc = mpcq.load_scenario("paper")
>>> default_features(sc)
['e', 'v', 'qdir', 'qres']
>>> compute_features(["e", "v"], sc, np.array([[0.9, 0.0]]), np.array([[1.0, 0.0]])).shape
(1, 4)
"""

from __future__ import annotations

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario

__all__ = [
    "EMULATION_FEATURES",
    "FEATURE_DEFINITIONS",
    "MODEL_FEATURES",
    "FeatureMap",
    "compute_features",
    "default_features",
]

#: Features a policy can use, each a function of (scenario, x_qs, x_ref) over a batch.
FEATURE_DEFINITIONS = {
    "e": "x_ref - x_qs (the emulation error)",
    "v": "(Phi - I) x_ref / h (the direction of the system to emulate)",
    "x_qs": "the quantised state",
    "x_ref": "the state of the system to emulate",
    "qdir": "the alphabet direction nearest the step that would cancel the next error, "
    "(Phi x_ref - Ad x_qs), divided by h (the quantised direction)",
    "qres": "(Phi x_ref - Ad x_qs) / h - qdir (where that step lies within its direction's cell)",
    "u_prev": "the pattern applied at the previous step (scenarios with switching terms or step limits)",
    "Bd": "the step's input matrix Bd, flattened (n·m values; a model that moves, docs/design.md §7): "
    "what pmsm-drive's rotor angle turns",
}
#: Features of the step's own model (a scenario whose model moves): given at decision time as the
#: solve keyword ``Bd`` (its first stage), from the dataset's ``Bd`` column when training.
MODEL_FEATURES = ("Bd",)
#: Features that need the system to emulate (``H``): not defined for a tracking scenario.
EMULATION_FEATURES = ("e", "v", "x_ref", "qdir", "qres")


def default_features(sc: Scenario) -> list[str]:
    """``[e, v, qdir, qres]``, plus ``x_qs`` unless ``Ad = I``; ``[x_qs]`` for a tracking scenario
    (``[x_qs, Bd]`` where its model moves, ``time_varying``); plus ``u_prev`` when switching terms
    or step limits make the decision depend on it.

    With ``Ad = I`` the error obeys ``e_{j+1} = e_j − h Φ^j v − d_j``: the MPC's decision is a
    function of ``(e, v)`` alone; otherwise the drift ``(Ad − Φ) Φ^j x_ref`` needs a state too. The
    quantised direction ``qdir`` and its residual ``qres`` are functions of those; they tell the
    network where the state lies relative to the direction grid (measured on ``paper``: test
    accuracy 99.2–99.5 % with them, 98.1–98.6 % with ``[e, v]`` alone). Without an enumerable
    alphabet (:attr:`Scenario.enumerable <mpcq.core.scenario.Scenario.enumerable>`) there is no
    direction grid: ``[e, v, x_qs]``.
    """
    previous = ["u_prev"] if sc.switching else []
    if sc.tracking and sc.time_varying:
        return ["x_qs", *previous, "Bd"]  # the moving input matrix decides the move too
    if sc.tracking:
        # the reference a dataset of a tracking scenario holds is constant (its oscillator lives in
        # the state, as npc-drive's does), so the state and the previous pattern decide the move
        return ["x_qs", *previous]
    base = ["e", "v"] if np.allclose(sc.Ad, np.eye(sc.n), atol=1e-12) else ["e", "v", "x_qs"]
    grid = ["qdir", "qres"] if sc.enumerable else []
    return [*base, *grid, *previous]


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
        if sc.tracking and any(name in EMULATION_FEATURES for name in names):
            bad = next(name for name in names if name in EMULATION_FEATURES)
            raise MpcqInputError(
                f"feature '{bad}' needs the system to emulate (H); tracking scenario '{sc.name}' "
                "has none: use x_qs and u_prev"
            )
        if any(name in ("qdir", "qres") for name in names) and not sc.enumerable:
            raise MpcqInputError(
                f"features qdir/qres need the direction alphabet, and scenario '{sc.name}' has too many "
                "patterns to enumerate: use e, v, x_qs"
            )
        if "Bd" in names and not sc.time_varying:
            raise MpcqInputError(
                f"feature 'Bd' is for scenarios whose model moves (time_varying); '{sc.name}' has one model"
            )
        if "u_prev" in names and not sc.switching:
            raise MpcqInputError(
                f"feature 'u_prev' is for scenarios with switching terms or step limits; '{sc.name}' has none"
            )
        n = sc.n
        eye, zero = np.eye(n), np.zeros((n, n))
        linear = {  # feature = [x_qs, x_ref] @ matrix.T
            "e": np.hstack([-eye, eye]),
            "x_qs": np.hstack([eye, zero]),
            "x_ref": np.hstack([zero, eye]),
        }
        if not sc.tracking:
            linear["v"] = np.hstack([zero, (sc.Phi - eye) / sc.h])
        self.names = list(names)
        self._sc = sc
        self._n = n
        self.uses_u_prev = "u_prev" in names
        #: whether the map needs the step's ``Bd`` (a model feature)
        self.uses_model = "Bd" in names
        self.uses_x_ref = any(name in EMULATION_FEATURES for name in names)
        self._grid = any(name in ("qdir", "qres") for name in names)
        rows = [linear[name] for name in names if name in linear]
        if self._grid:
            rows.append(np.hstack([-sc.Ad, sc.Phi]))  # the step Φ x_ref − Ad x_qs
            self._dirs = sc.alphabet().directions
        self._matrix = np.vstack(rows).T.copy() if rows else np.zeros((2 * n, 0))
        # column order of the output, as blocks of n: linear features in order, then qdir/qres
        self._order = [name for name in names if name in linear]

    def linear_part(self) -> tuple[np.ndarray, np.ndarray]:
        """``(matrix, columns)``: the features linear in ``z = [x_qs, x_ref]`` are
        ``(z @ matrix)`` (2n, L), and sit at ``columns`` (L,) of this map's output."""
        n, widths = self._n, self.widths()
        starts = np.concatenate([[0], np.cumsum(widths)[:-1]])
        columns = [
            np.arange(starts[self.names.index(name)], starts[self.names.index(name)] + n)
            for name in self._order
        ]
        matrix = self._matrix[:, : n * len(self._order)]
        return matrix, (np.concatenate(columns) if columns else np.zeros(0, np.int64))

    def widths(self) -> list[int]:
        """Columns of each feature, in order (``u_prev``: m, ``Bd``: n·m, the others n)."""
        n, m = self._n, self._sc.m
        return [m if name == "u_prev" else n * m if name == "Bd" else n for name in self.names]

    def _nearest(self, step: np.ndarray) -> np.ndarray:
        if len(self._dirs) > 256 or len(step) > 4096:
            return self._dirs[self._sc.alphabet().nearest(step)]
        dist = ((step[:, None, :] - self._dirs[None, :, :]) ** 2).sum(axis=2)
        return self._dirs[np.argmin(dist, axis=1)]

    def __call__(
        self,
        x_qs: np.ndarray,
        x_ref: np.ndarray | None,
        u_prev: np.ndarray | None = None,
        Bd: np.ndarray | None = None,
    ) -> np.ndarray:
        """Features (B, F) of states (B, n); ``x_ref`` may be None when no feature uses it,
        ``u_prev`` (B, m) (default: zero patterns) feeds the ``u_prev`` feature and ``Bd``
        (B, n, m), each row's input matrix, the ``Bd`` feature."""
        if x_ref is None:
            if self.uses_x_ref:
                raise MpcqInputError("these features need x_ref (the state of the system to emulate)")
            x_ref = np.zeros_like(x_qs)
        lin = np.concatenate([x_qs, x_ref], axis=1) @ self._matrix
        if not (self._grid or self.uses_u_prev or self.uses_model):
            return lin
        n = self._n
        blocks = {name: lin[:, i * n : (i + 1) * n] for i, name in enumerate(self._order)}
        if self._grid:
            step = lin[:, -n:]
            nearest = self._nearest(step)
            blocks["qdir"] = nearest / self._sc.h
            blocks["qres"] = (step - nearest) / self._sc.h
        if self.uses_u_prev:
            blocks["u_prev"] = (
                np.zeros((len(x_qs), self._sc.m)) if u_prev is None else np.asarray(u_prev, float)
            )
        if self.uses_model:
            if Bd is None:
                raise MpcqInputError(
                    "this policy's features include the step's Bd (a model that moves): pass `Bd`, "
                    "as MPC.solve takes it"
                )
            blocks["Bd"] = np.asarray(Bd, float).reshape(len(x_qs), n * self._sc.m)
        return np.concatenate([blocks[name] for name in self.names], axis=1)


def compute_features(
    names: list[str],
    sc: Scenario,
    x_qs: np.ndarray,
    x_ref: np.ndarray | None,
    u_prev: np.ndarray | None = None,
    Bd: np.ndarray | None = None,
) -> np.ndarray:
    """The feature matrix (B, F) for states (B, n) (and previous patterns (B, m), input matrices
    (B, n, m))."""
    return FeatureMap(names, sc)(x_qs, x_ref, u_prev, Bd)
