"""The plant step: the one place where the quantised system and the system to emulate advance.

``x⁺ = Ad x + Bd u + w`` (docs/design.md §1, §5) and, for an emulation scenario, ``ρ⁺ = Φ ρ``. Every
closed loop of mpcq — :func:`~mpcq.loop.rollout.simulate`, dataset generation, the drives, the
gymnasium environment — advances through :class:`Plant`, for one state (n,) or a batch (B, n).
A model that moves (docs/design.md §7) is a :class:`ModelSchedule`: the plant's ``(Ad, Bd, w)`` at
each step, and the stages a controller predicts with.

Examples
--------
>>> import numpy as np, mpcq
>>> plant = Plant(mpcq.load_scenario("paper"))
>>> plant.step(np.zeros(2), np.array([1, 0, 0, 0], np.int8)).round(3).tolist()
[0.05, 0.0]
>>> plant.step(np.zeros((3, 2)), np.ones((3, 4), np.int8)).shape
(3, 2)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import stage_model
from mpcq.core.scenario import Scenario

__all__ = ["ModelSchedule", "Plant", "StepModel"]

#: A step's model ``(Ad, Bd, w)``; ``None`` for an entry that is the scenario's own.
StepModel = tuple[Any, Any, Any]


class Plant:
    """One step of a scenario's quantised system and of its system to emulate.

    Parameters
    ----------
    scenario : Scenario

    Attributes
    ----------
    Ad, Bd : ndarray
        The discrete model.
    w : ndarray (n,) or None
        The affine term (None when zero).
    Phi : ndarray (n, n) or None
        One step of the system to emulate (None for a tracking scenario).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.Ad, self.Bd, self.w = scenario.Ad, scenario.Bd, scenario.w
        self.Phi = None if scenario.tracking else scenario.Phi

    def step(self, x: np.ndarray, u: np.ndarray, model: StepModel | None = None) -> np.ndarray:
        """``Ad x + Bd u + w`` for one state ``x`` (n,) and pattern ``u`` (m,), or a batch (B, n),
        (B, m); ``model``: this step's ``(Ad, Bd, w)`` (validated, see :class:`ModelSchedule`) in
        place of the scenario's, for a batch ``Bd`` may be one per loop (B, n, m)."""
        Ad, Bd, w = (self.Ad, self.Bd, self.w) if model is None else model
        if x.ndim == 1:
            nxt = Ad @ x + Bd @ u
        elif Bd.ndim == 3:  # each loop its own input matrix (loops at other rotor angles)
            nxt = x @ Ad.T + np.einsum("bij,bj->bi", Bd, u)
        else:
            nxt = x @ Ad.T + u @ Bd.T
        return nxt if w is None else nxt + w

    def reference_step(self, x_ref: np.ndarray) -> np.ndarray:
        """``Φ x_ref`` for one reference state (n,) or a batch (B, n)."""
        return self.Phi @ x_ref if x_ref.ndim == 1 else x_ref @ self.Phi.T


_MODEL_KEYS = ("Ad", "Bd", "w")


class ModelSchedule:
    """A model that moves: ``model(k) -> (Ad, Bd, w)`` the plant's at step ``k`` (each entry an
    array of the scenario's shape, or ``None`` for the scenario's own), asked once per step.

    The controller at step ``k`` predicts with the stages ``k .. k+N-1`` (:meth:`stages`): the
    model is known ahead, as a rotor angle at a known speed is.

    Parameters
    ----------
    scenario : Scenario
    model : callable(k) -> (Ad, Bd, w)
        The entries it gives (not None) must be the same at every step.
    horizon : int
        The controller's ``N``.
    """

    def __init__(self, scenario: Scenario, model: Callable[[int], StepModel], horizon: int) -> None:
        if not callable(model):
            raise MpcqInputError("`model` must be a function k -> (Ad, Bd, w) (None for an entry that stays)")
        self.scenario = scenario
        self.horizon = horizon
        self._model = model
        self._given: tuple[bool, ...] | None = None  # which of Ad, Bd, w the function gives
        self._known: dict[int, tuple] = {}

    def _checked(self, k: int) -> tuple:
        sc = self.scenario
        value = self._model(k)
        if not (isinstance(value, tuple | list) and len(value) == 3):
            raise MpcqInputError(f"`model({k})` must return a tuple (Ad, Bd, w), got {type(value).__name__}")
        given = tuple(entry is not None for entry in value)
        if self._given is None:
            self._given = given
        elif given != self._given:
            raise MpcqInputError(
                f"`model({k})` gives {_named(given)}, `model` gave {_named(self._given)} before: give "
                "the same entries at every step"
            )
        shapes = ((sc.n, sc.n), (sc.n, sc.m), (sc.n,))
        return tuple(
            None if entry is None else stage_model(entry, shape, 1, f"model({k}) {key}")[0]
            for entry, shape, key in zip(value, shapes, _MODEL_KEYS, strict=True)
        )

    def _at(self, k: int) -> tuple:
        known = self._known.get(k)
        if known is None:
            known = self._known[k] = self._checked(k)
        return known

    def at(self, k: int) -> StepModel:
        """The plant's ``(Ad, Bd, w)`` at step ``k``, the scenario's where the function gives None
        (``w`` None when the scenario has none); the steps before ``k`` are forgotten."""
        Ad, Bd, w = self._at(k)
        for old in [j for j in self._known if j < k]:
            del self._known[old]
        sc = self.scenario
        return (sc.Ad if Ad is None else Ad, sc.Bd if Bd is None else Bd, sc.w if w is None else w)

    def given(self, k: int) -> tuple:
        """The ``(Ad, Bd, w)`` the function gives at step ``k``, None where it gives none: what a
        controller or observer built on its own scenario knows of the step (the plant's other
        entries, e.g. a disturbance ``w`` of the plant's scenario, stay the plant's)."""
        return self._at(k)

    def stages(self, k: int) -> dict[str, np.ndarray]:
        """The solve keywords of step ``k``: each entry the function gives, stacked over the stages
        ``k .. k+N-1`` ((N, n, n), (N, n, m), (N, n))."""
        rows = [self._at(k + j) for j in range(self.horizon)]
        out = {}
        for i, key in enumerate(_MODEL_KEYS):
            if rows[0][i] is not None:
                stages = out[key] = np.empty((self.horizon, *rows[0][i].shape))
                for j, row in enumerate(rows):
                    stages[j] = row[i]
        return out


def _named(given: tuple[bool, ...]) -> str:
    return ", ".join(key for key, g in zip(_MODEL_KEYS, given, strict=True) if g) or "none"
