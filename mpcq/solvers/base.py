"""The contract every MPC solver implements (:class:`Solver`), what a solve hands back
(:class:`RawSolution`), its time budget (:class:`Deadline`), and the helpers solvers share.

Solvers are found by name in :mod:`mpcq.solvers.registry`; statuses are :mod:`mpcq.solvers.status`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel, Instance

__all__ = [
    "Deadline",
    "RawSolution",
    "Solver",
    "channel_bounds",
    "refuse_general",
    "refuse_moving",
    "step_alphabets",
]


@dataclass(slots=True)
class RawSolution:
    """What a solver hands back to :class:`mpcq.MPC`, which adds the cost, label and timing.

    ``MPC`` reports ``status`` through :func:`~mpcq.solvers.status.reported_status`: ``OPTIMAL``
    with a non-finite cost becomes ``ERROR``, whatever the solver said.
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
        self.unlimited = seconds is None  #: whether it never expires

    def expired(self) -> bool:
        return self._end is not None and time.perf_counter() >= self._end

    def remaining(self) -> float | None:
        return None if self._end is None else max(0.0, self._end - time.perf_counter())


class Solver:
    """The solver contract. A solver is built once per (scenario, horizon), from a
    :class:`~mpcq.core.horizon.HorizonModel`, and re-solved many times.

    Entry points (every solver has all three; the capability flags say which are its own):

    * :meth:`solve` ``(x_qs, x_ref, masks, deadline, warm_start)``: the paper's problem shape
      (:attr:`Scenario.standard <mpcq.core.scenario.Scenario.standard>`, the default reference);
    * :meth:`solve_general` ``(instance, masks, deadline, warm_start)``: any member of the general
      class (docs/design.md §2) on a validated :class:`~mpcq.core.horizon.Instance`; refused in one
      line by a solver without :attr:`general`;
    * :meth:`solve_many` ``(X, Xr, masks)``: a batch of the paper's shape sharing one mask, with no
      time limit, ``(U (B, N, m), cost (B,), nodes (B,))``; one compiled call where
      :attr:`batched`, else a loop over :meth:`solve`.

    ``masks`` is ``None`` (all channels) or a bool array (N, m): channel ``i`` may be nonzero at
    step ``j`` only where ``masks[j, i]``. :class:`mpcq.MPC` routes every solve of the general
    class (a non-standard scenario, or a given reference, ``u_prev`` or disturbance) to
    :meth:`solve_general`.
    """

    name = "base"
    #: the solver enumerates directions, so it needs the patterns to be enumerable
    needs_alphabet = False
    #: the solver factors the MPC's Hessian, so it needs it positive definite (always true when ``R``
    #: is; with a semidefinite ``R`` it depends on the dynamics: :attr:`HorizonModel.hessian_definite
    #: <mpcq.core.horizon.HorizonModel.hessian_definite>`)
    needs_definite_hessian = False
    #: :meth:`solve_general` takes a model passed to the solve (``Instance.Ad``, ``Bd``: docs/design.md
    #: §7); the others are refused it in one line
    moving_model = False
    #: :meth:`solve_general` solves the whole general class (docs/design.md §2); the others are refused,
    #: in one line, a scenario outside the paper's problem shape
    general = False
    #: :meth:`solve_many` is one compiled call (the fast path of ``MPC.solve_batch``)
    batched = False

    def __init__(self, model: HorizonModel) -> None:
        if not (self.general or model.scenario.standard):
            refuse_general(self)
        if self.needs_definite_hessian and model.scenario.singular_R and not model.hessian_definite:
            raise MpcqInputError(
                f"solver '{self.name}' factors the MPC's Hessian, which scenario '{model.scenario.name}' "
                "(R only semidefinite) leaves singular: use exact, enumerate, scip or highs"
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
        """One solve of the paper's problem shape from checked states."""
        raise NotImplementedError(f"solver '{self.name}' does not solve the paper's problem shape")

    def solve_general(
        self,
        inst: Instance,
        masks: np.ndarray | None,
        deadline: Deadline,
        warm_start: np.ndarray | None = None,
    ) -> RawSolution:
        """One solve of the general class; this base refuses it in one line."""
        refuse_general(self)

    def solve_many(
        self, X: np.ndarray, Xr: np.ndarray, masks: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A batch sharing ``masks`` (N, m) or None, with no time limit: ``(U, cost, nodes)``."""
        B, N, m = len(X), self.model.N, self.model.m
        U, cost, nodes = np.zeros((B, N, m), np.int8), np.zeros(B), np.zeros(B, np.int64)
        for b in range(B):
            raw = self.solve(X[b], Xr[b], masks, Deadline(None))
            U[b] = raw.u
            cost[b] = self.model.cost(X[b], Xr[b], raw.u) if raw.cost is None else raw.cost
            nodes[b] = raw.nodes
        return U, cost, nodes


def refuse_general(solver: Solver) -> None:
    """One clear line for a solver that solves only the paper's problem shape."""
    raise MpcqInputError(
        f"solver '{getattr(solver, 'name', solver)}' solves only the paper's problem shape (ternary "
        "channels, C = I, no w, no switching terms or step limits, the default reference); use exact, "
        "enumerate, scip or gurobi"
    )


def refuse_moving(solver: Solver) -> None:
    """One clear line for a solver that solves only the scenario's own model."""
    raise MpcqInputError(
        f"solver '{getattr(solver, 'name', solver)}' solves the scenario's own model; a model passed "
        "to the solve (`Ad`, `Bd`) needs exact, enumerate or scip"
    )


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
