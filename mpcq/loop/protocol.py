"""How closed loops are tested: seeded starts and steps (the paper's protocol and the one above 2-D)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.loop.rollout import Controller, Trajectory, simulate

__all__ = [
    "PAPER_TEST_PROTOCOL",
    "SPHERE_TEST_PROTOCOL",
    "ClosedLoopProtocol",
    "default_protocol",
    "start_points",
    "unit_circle_points",
]


@dataclass(frozen=True)
class ClosedLoopProtocol:
    """How closed loops are tested: ``starts`` points evenly on the unit circle (``n = 2``; seeded
    points uniform on the unit sphere for ``n > 2``, see :func:`start_points`), ``steps`` steps from
    each; start ``i`` draws its dropout masks from ``seed + i``, so every controller sees the same.

    :data:`PAPER_TEST_PROTOCOL` is the paper's: 12 starts × 70 steps (its 840 test samples);
    :data:`SPHERE_TEST_PROTOCOL` the one for ``n > 2`` scenarios (8 starts × 40 steps).

    Examples
    --------
    >>> import mpcq
    >>> runs = ClosedLoopProtocol(starts=2, steps=5).run(mpcq.MPC("paper", 2), "paper")
    >>> len(runs), runs[0].x_qs.shape
    (2, (6, 2))
    """

    starts: int = 12
    steps: int = 70
    seed: int = 0

    def __post_init__(self) -> None:
        if self.starts < 1 or self.steps < 1:
            raise MpcqInputError(f"a closed-loop test needs starts and steps >= 1, got {self}")

    @property
    def samples(self) -> int:
        """States visited: ``starts × steps``."""
        return self.starts * self.steps

    def run(
        self,
        controller: PatternPolicy | Controller,
        scenario: Scenario | str,
        dropout: Any = 0,
        timed: bool = False,
    ) -> list[Trajectory]:
        """Closed-loop runs of ``controller`` (a policy or an MPC) from the protocol's starts;
        ``timed``: each decision's wall-clock time in ``Trajectory.decision_times``."""
        sc = load_scenario(scenario)
        return [
            simulate(sc, controller, x0, self.steps, dropout=dropout, seed=self.seed + i, timed=timed)
            for i, x0 in enumerate(start_points(self.starts, sc.n, self.seed))
        ]


#: The paper's closed-loop test: 12 unit-circle starts × 70 steps, seed 0.
PAPER_TEST_PROTOCOL = ClosedLoopProtocol()

#: The closed-loop test of scenarios with ``n > 2`` states : 8 unit-sphere starts × 40 steps.
SPHERE_TEST_PROTOCOL = ClosedLoopProtocol(starts=8, steps=40)


def default_protocol(sc: Scenario) -> ClosedLoopProtocol:
    """The closed-loop test for ``sc``: the paper's on the plane, :data:`SPHERE_TEST_PROTOCOL` above it."""
    return PAPER_TEST_PROTOCOL if sc.n == 2 else SPHERE_TEST_PROTOCOL


def start_points(count: int, n: int = 2, seed: int = 0) -> np.ndarray:
    """``count`` closed-loop starts on the unit sphere of R^n: evenly spaced on the circle for
    ``n = 2`` (:func:`unit_circle_points`), seeded uniform draws (normalised Gaussians) above.

    >>> start_points(4, 2).round(3).tolist()
    [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [-0.0, -1.0]]
    >>> bool(np.allclose(np.linalg.norm(start_points(3, 4, seed=1), axis=1), 1.0))
    True
    """
    if n == 2:
        return unit_circle_points(count)
    if n < 2:
        return np.array([[1.0 if i % 2 == 0 else -1.0] for i in range(count)])
    d = np.random.default_rng(seed).normal(size=(count, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def unit_circle_points(count: int, phase: float = 0.0) -> np.ndarray:
    """``count`` points evenly spaced on the unit circle (the paper's test initial points)."""
    angles = phase + 2 * np.pi * np.arange(count) / count
    return np.column_stack([np.cos(angles), np.sin(angles)])
