"""What every MPC solver implements, and the helpers they share."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mpcq.horizon import HorizonModel

#: Status words. Only ``OPTIMAL`` means the optimum was proven, and only for a finite cost.
OPTIMAL = "optimal"
TIME_LIMIT = "time_limit"
ERROR = "error"


def reported_status(status: str, cost: float) -> str:
    """The status to report for a solve that ended with ``status`` and cost ``J = cost``.

    A non-finite ``J`` (an overflowed or NaN cost) proves nothing, so a solve that claims
    ``OPTIMAL`` for one is reported as ``ERROR``; every other status is kept.
    """
    return ERROR if status == OPTIMAL and not math.isfinite(cost) else status


def reported_statuses(status: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """:func:`reported_status` for a batch: ``OPTIMAL`` rows with a non-finite cost become ``ERROR``."""
    status = np.asarray(status, dtype=object).copy()
    status[(status == OPTIMAL) & ~np.isfinite(cost)] = ERROR
    return status


@dataclass
class RawSolution:
    """What a solver hands back to :class:`mpcq.MPC`, which adds the cost, label and timing.

    ``MPC`` reports ``status`` through :func:`reported_status`: ``OPTIMAL`` with a non-finite cost
    becomes ``ERROR``, whatever the solver said.
    """

    u: np.ndarray
    status: str
    nodes: int = 0
    bound: float = float("nan")
    #: ``J(u)`` when the solver computed it exactly (alphabet searches); else MPC recomputes it.
    cost: float | None = None
    #: Full-alphabet label of ``u[0]`` when the solver knows it; else MPC looks it up.
    first: int | None = None


class Deadline:
    """A wall-clock budget; ``None`` never expires."""

    def __init__(self, seconds: float | None) -> None:
        self._end = None if seconds is None else time.perf_counter() + seconds

    def expired(self) -> bool:
        return self._end is not None and time.perf_counter() >= self._end

    def remaining(self) -> float | None:
        return None if self._end is None else max(0.0, self._end - time.perf_counter())


class Solver:
    """Base class. Subclasses are built once per (scenario, horizon) and re-solved many times.

    ``masks`` given to :meth:`solve` is ``None`` (all channels) or a bool array (N, m): channel
    ``i`` may be nonzero at step ``j`` only where ``masks[j, i]``. :class:`mpcq.MPC` calls
    :meth:`solve` for the paper's problem shape only; every solve of the general class (any
    non-standard scenario, or a given reference, ``u_prev`` or disturbance) goes to
    ``solve_general(instance, masks, deadline, warm_start)``, which ``general`` solvers provide.
    """

    name = "base"
    #: True when the solver enumerates directions, so it needs 3^m patterns to be enumerable.
    needs_alphabet = False

    #: True when the solver factors the Hessian, so it needs ``R`` positive definite.
    needs_definite_R = False
    #: True when the solver solves the whole general class (DESIGN.md §5) through ``solve_general``;
    #: the others are refused, in one line, a scenario outside the paper's problem shape.
    general = False

    def __init__(self, model: HorizonModel) -> None:
        if not (self.general or model.scenario.standard):
            from mpcq.solvers.general import refuse_general

            refuse_general(self)
        if self.needs_definite_R and model.scenario.allow_singular_R:
            from mpcq.errors import MpcqInputError

            raise MpcqInputError(
                f"solver '{self.name}' needs R positive definite; scenario "
                f"'{model.scenario.name}' has a singular R: use exact, enumerate, scip or highs"
            )
        self.model = model

    def solve(
        self,
        x_qs: np.ndarray,
        x_ref: np.ndarray,
        masks: np.ndarray | None,
        deadline: Deadline,
        warm_start: np.ndarray | None = None,
    ) -> RawSolution:
        raise NotImplementedError


def channel_bounds(model: HorizonModel, masks: np.ndarray | None) -> np.ndarray:
    """Upper bounds (N, m) on |u|: 1 where the channel is available, 0 where it dropped out."""
    if masks is None:
        return np.ones((model.N, model.m))
    return masks.astype(float)


def step_alphabets(model: HorizonModel, masks: np.ndarray | None) -> list:
    """The alphabet available at each step of the horizon."""
    sc = model.scenario
    if masks is None:
        return [sc.alphabet()] * model.N
    return [sc.alphabet(mask) for mask in masks]
