"""The plant step: the one place where the quantised system and the system to emulate advance.

``x⁺ = Ad x + Bd u + w`` (docs/design.md §1, §5) and, for an emulation scenario, ``ρ⁺ = Φ ρ``. Every
closed loop of mpcq — :func:`~mpcq.loop.rollout.simulate`, dataset generation, the drives, the
gymnasium environment — advances through :class:`Plant`, for one state (n,) or a batch (B, n).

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

import numpy as np

from mpcq.core.scenario import Scenario

__all__ = ["Plant"]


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

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``Ad x + Bd u + w`` for one state ``x`` (n,) and pattern ``u`` (m,), or a batch (B, n),
        (B, m)."""
        nxt = self.Ad @ x + self.Bd @ u if x.ndim == 1 else x @ self.Ad.T + u @ self.Bd.T
        return nxt if self.w is None else nxt + self.w

    def reference_step(self, x_ref: np.ndarray) -> np.ndarray:
        """``Φ x_ref`` for one reference state (n,) or a batch (B, n)."""
        return self.Phi @ x_ref if x_ref.ndim == 1 else x_ref @ self.Phi.T
