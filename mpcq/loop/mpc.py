"""The receding-horizon controller: one object, many solvers, one :class:`Solution`.

Examples
--------
>>> import numpy as np, mpcq
>>> sc = mpcq.load_scenario("paper")
>>> mpc = mpcq.MPC(sc, horizon=3)
>>> sol = mpc.solve(np.array([0.9, 0.0]), np.array([1.0, 0.0]))
>>> sol.status, sol.u.shape
('optimal', (3, 4))
>>> bool(np.isclose(sol.cost, mpc.cost(np.array([0.9, 0.0]), np.array([1.0, 0.0]), sol.u)))
True
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks, mask_groups, repeated, step_masks
from mpcq.common.errors import MpcqInputError, SolverError
from mpcq.core.horizon import HorizonModel, general_cost, instance, switching_effort
from mpcq.core.labels import blocked_labels
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.solvers.base import Deadline, refuse_moving
from mpcq.solvers.registry import solver_factory
from mpcq.solvers.status import OPTIMAL, reported_status, reported_statuses

__all__ = [
    "MPC",
    "BatchSolution",
    "Solution",
]


@dataclass(frozen=True)
class Solution:
    """The result of one MPC solve.

    Attributes
    ----------
    u : ndarray (N, m) int8
        The pattern sequence; apply ``u[0]``.
    cost : float
        ``J(u)`` of docs/design.md §1, recomputed from ``u`` (the ``j = 0`` state term included), so
        costs from different solvers compare directly.
    first : int
        Full-alphabet label of ``u[0]``'s direction (-1 when the alphabet cannot be enumerated).
    status : str
        ``"optimal"`` (proven, and ``cost`` is finite), ``"time_limit"`` (best found when the time
        ran out, not proven), ``"infeasible"`` (step limits and dropped channels admit no sequence;
        ``cost`` is ``inf``) or ``"error"`` (including a solver that claimed optimality for a
        non-finite cost).
    solve_time : float
        Wall-clock seconds spent in the solver.
    solver : str
        The solver's name.
    nodes : int
        Search nodes (or sequences, for ``enumerate``) the solver examined; 0 if it does not say.
    """

    u: np.ndarray
    cost: float
    first: int
    status: str
    solve_time: float
    solver: str
    nodes: int = 0

    @property
    def optimal(self) -> bool:
        """Whether optimality was proven."""
        return self.status == OPTIMAL


@dataclass(frozen=True)
class BatchSolution:
    """Results of :meth:`MPC.solve_batch`: the fields of :class:`Solution`, one row per instance.

    ``solve_time`` is the wall-clock time of the whole batch.
    """

    u: np.ndarray
    cost: np.ndarray
    first: np.ndarray
    status: np.ndarray
    nodes: np.ndarray
    solve_time: float
    solver: str


def _solution(
    u: np.ndarray, cost: float, first: int, status: str, solve_time: float, solver: str, nodes: int
) -> Solution:
    """``Solution(u, cost, first, status, solve_time, solver, nodes)``, the same frozen object, with
    its fields set at once rather than by the frozen ``__init__``'s ``object.__setattr__`` per field
    (a microsecond: a tenth of a decision at N = 3)."""
    sol = _NEW(Solution)
    _SET(sol, "__dict__", {
        "u": u, "cost": cost, "first": first, "status": status, "solve_time": solve_time,
        "solver": solver, "nodes": nodes,
    })  # fmt: skip
    return sol


_NEW, _SET = object.__new__, object.__setattr__
_clock = time.perf_counter
#: the deadline of every solve without a time limit (it holds no state)
_NO_LIMIT = Deadline(None)
_INT8 = np.dtype(np.int8)


def _group_rows(masks: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(mask, row indices)`` for each distinct row of ``masks`` (B, m), in sorted mask order."""
    return [(mask, np.flatnonzero(rows)) for mask, rows in mask_groups(masks)]


class MPC:
    """Model predictive control of a quantised system (eq. 6 of the paper).

    Parameters
    ----------
    scenario : Scenario or str
        The scenario, or a name/path for :func:`mpcq.load_scenario`.
    horizon : int
        Prediction horizon ``N >= 1``.
    solver : str
        ``"exact"`` (default: compiled branch and bound over the direction alphabet, a dynamic
        program over the lattice errors when ``Ad = I`` and the directions form a lattice (N >= 5),
        sphere decoding in u-space when the alphabet is too large, ``box-bnb`` beyond 16 channels,
        and the state-space branch and bound of the general class), ``"alphabet-bnb"``,
        ``"sphere"``, ``"box-bnb"``, ``"enumerate"`` (brute force), ``"scip"`` (MIQP), ``"highs"``
        (exact MILP), ``"osqp-bnb"`` (QP-relaxation branch and bound), ``"gurobi"``, ``"daqp"``.
    time_limit : float, optional
        Seconds per solve. A solve that runs out returns its best sequence with status
        ``"time_limit"``, never ``"optimal"``.
    **options
        Passed to the solver (e.g. SCIP parameters, HiGHS or OSQP options).

    Notes
    -----
    States so large that the cost ``J`` (quadratic in them) would overflow are refused with
    :class:`~mpcq.common.errors.MpcqInputError`: every entry of ``x_qs`` and ``x_ref`` must be below
    :attr:`HorizonModel.state_limit <mpcq.core.horizon.HorizonModel.state_limit>` (about 1e149 for the
    paper's scenario). A solve never reports a non-finite cost as ``"optimal"``.
    """

    #: :class:`~mpcq.core.policy.ModelAware`: a solve takes ``Ad``, ``Bd``, ``w`` (docs/design.md §7)
    takes_model = True

    def __init__(
        self,
        scenario: Scenario | str,
        horizon: int = 3,
        solver: str = "exact",
        time_limit: float | None = None,
        **options: Any,
    ) -> None:
        self.scenario = load_scenario(scenario)
        self.model = HorizonModel(self.scenario, horizon)
        if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
            raise MpcqInputError(f"time_limit must be a positive number of seconds, got {time_limit}")
        self.time_limit = time_limit
        self.solver_name = solver
        self._solver = solver_factory(solver)(self.model, **options)
        self._state_limit = self.model.state_limit
        self._standard = self.scenario.standard
        self._u_shape = (self.model.N, self.model.m)
        self._tail: MPC | None = None  # horizon N-1 controller for first_move_costs

    @property
    def horizon(self) -> int:
        return self.model.N

    @property
    def method(self) -> str:
        """The algorithm actually used (``exact`` picks ``alphabet-bnb`` or ``sphere``)."""
        return self._solver.name

    def __repr__(self) -> str:
        return f"MPC({self.scenario.name!r}, horizon={self.horizon}, solver={self.solver_name!r})"

    def solve(
        self,
        x_qs: Any,
        x_ref: Any = None,
        available: Any = None,
        warm_start: Any = None,
        *,
        reference: Any = None,
        u_prev: Any = None,
        disturbance: Any = None,
        Ad: Any = None,
        Bd: Any = None,
        w: Any = None,
    ) -> Solution:
        """Solve the MPC problem from quantised state ``x_qs`` and reference state ``x_ref``.

        Parameters
        ----------
        x_qs, x_ref : array (n,)
            ``x_ref`` may be omitted when a ``reference`` is given.
        available : bool array (m,) or (N, m), optional
            Channel mask: a mask of length m holds over the whole horizon.
        warm_start : int array (N, m), optional
            A feasible pattern sequence to start from (e.g. the shifted previous solution).
        reference : array (N+1, p), optional
            The output reference ``r_0..r_N`` (default ``C Φ^j x_ref``); required by a tracking
            scenario (docs/design.md §2).
        u_prev : int array (m,), optional
            The pattern applied before this step (default 0): what switching terms and step limits
            measure the first move from.
        disturbance : array (N, n), optional
            A preview ``d_j`` added to the dynamics (with the scenario's ``w``, or this solve's).
        Ad, Bd, w : arrays, optional
            This solve's model (docs/design.md §7), each held over the horizon (the scenario's shape,
            ``(n, n)``, ``(n, m)``, ``(n,)``) or one per stage (``(N, n, n)``, ``(N, n, m)``,
            ``(N, n)``); None: the scenario's. The answer is the one a scenario built with that model
            gives (the same statuses, proofs and canonical sequence); a moving ``Bd`` needs a
            scenario labelled by pattern (``time_varying``, or switching terms). Solved by
            ``exact``, ``enumerate`` and ``scip``.
        """
        model = self.model
        rho = None if x_ref is None else as_state(x_ref, model.n, "x_ref", self._state_limit)
        inst = None
        if (
            not self._standard
            or reference is not None
            or u_prev is not None
            or disturbance is not None
            or Ad is not None
            or Bd is not None
            or w is not None
        ):
            inst = instance(
                model, x_qs, rho, reference=reference, u_prev=u_prev, disturbance=disturbance,
                Ad=Ad, Bd=Bd, w=w,
            )  # fmt: skip
            xi = inst.x  # checked there, with the other arrays of the solve
        else:
            xi = as_state(x_qs, model.n, "x_qs", self._state_limit)
            if rho is None:
                raise MpcqInputError("give x_ref (the state of the system to emulate) or a reference")
        masks = None if available is None else step_masks(available, model.N, model.m)
        if warm_start is not None:
            warm_start = self._check_warm_start(warm_start, masks)
        return self._solve(xi, rho, masks, warm_start, inst)

    def _solve(self, xi, rho, masks, warm_start, inst=None) -> Solution:
        """:meth:`solve` on checked inputs (``masks`` from ``step_masks``); ``inst``, an
        :class:`~mpcq.core.horizon.Instance`, for the general class (built here for a non-standard
        scenario)."""
        model, solver = self.model, self._solver
        if inst is None and not self._standard:
            inst = instance(model, xi, rho)
        start = _clock()
        deadline = _NO_LIMIT if self.time_limit is None else Deadline(self.time_limit)
        if inst is None:
            raw = solver.solve(xi, rho, masks, deadline, warm_start)
        else:
            if not solver.moving_model and inst.moving:
                refuse_moving(solver)
            raw = solver.solve_general(inst, masks, deadline, warm_start)
        elapsed = _clock() - start
        u = raw.u
        if not (type(u) is np.ndarray and u.dtype is _INT8 and u.shape == self._u_shape):
            u = np.asarray(u, dtype=np.int8).reshape(self._u_shape)
        if masks is not None and np.any(u[~masks] != 0):
            raise SolverError(f"solver {self.solver_name} used a dropped channel")
        cost = raw.cost
        if cost is None:
            cost = float(general_cost(model, inst, u) if inst is not None else model.cost(xi, rho, u))
        return _solution(
            u,
            cost,
            self._label(u[0]) if raw.first is None else raw.first,
            reported_status(raw.status, cost),
            elapsed,
            self.solver_name,
            raw.nodes,
        )

    def solve_batch(
        self,
        Xqs: Any,
        Xref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
        Ad: Any = None,
        Bd: Any = None,
        w: Any = None,
    ) -> BatchSolution:
        """Solve many independent instances; the fast path for dataset generation.

        Parameters
        ----------
        Xqs, Xref : array (B, n)
            ``Xref`` may be None for a tracking scenario (then ``reference`` is needed).
        available : bool array (m,) shared by all, or (B, m) one mask per instance, optional
            Each mask holds over the whole horizon, as in :meth:`solve`.
        u_prev : int array (m,) shared or (B, m), optional
            The previous patterns (general class, docs/design.md §2).
        reference : array (N+1, p) shared or (B, N+1, p), optional
            Output references (general class).
        Ad, Bd, w : arrays, optional
            Each instance's model (docs/design.md §7): shared, as :meth:`solve` takes it (held or per
            stage), or one per instance, stacked per stage: ``(B, N, n, n)``, ``(B, N, n, m)``,
            ``(B, N, n)``.

        Notes
        -----
        The ``exact`` solver runs each group of instances of the paper's shape that share a mask in
        one compiled call (no time limit applies there unless one was set, in which case instances
        are solved one by one with it); other solvers, and the general class, loop over :meth:`solve`.
        """
        n, m = self.scenario.n, self.scenario.m
        X = as_states(Xqs, n, "Xqs", self._state_limit)
        Xr = None if Xref is None else as_states(Xref, n, "Xref", self._state_limit)
        if Xr is not None and len(X) != len(Xr):
            raise MpcqInputError(f"Xqs and Xref must have the same length, got {len(X)} and {len(Xr)}")
        context = self._batch_context(len(X), u_prev=u_prev, reference=reference, Ad=Ad, Bd=Bd, w=w)
        if Xr is None and context is None:
            raise MpcqInputError("give Xref (the states of the system to emulate) or a reference")
        return self._solve_batch(X, Xr, batch_masks(available, len(X), m), context)

    def _batch_context(self, count: int, **general: Any) -> list[dict] | None:
        """Per-instance general keywords for :meth:`solve` (None when the batch is of the paper's
        shape); a keyword shared by the batch is handed to every instance as it is."""
        sc, N = self.scenario, self.horizon
        n, m = sc.n, sc.m
        per_instance = {
            "u_prev": (m,),
            "reference": (N + 1, sc.p),
            "Ad": (N, n, n),
            "Bd": (N, n, m),
            "w": (N, n),
        }
        unknown = sorted(set(general) - set(per_instance))
        if unknown:
            raise MpcqInputError(
                f"solve_batch takes no keyword `{unknown[0]}`; its keywords are {', '.join(per_instance)}"
            )
        given = {key: value for key, value in general.items() if value is not None}
        if not given and sc.standard:
            return None
        columns: dict[str, Any] = {}
        for key, value in given.items():
            arr = np.asarray(value)
            shape = per_instance[key]
            if arr.ndim <= len(shape):
                columns[key] = [arr] * count  # shared: each solve checks its shape
            elif arr.shape == (count, *shape):
                columns[key] = arr  # one per instance
            else:
                raise MpcqInputError(
                    f"`{key}` must be shared by the batch or have shape {(count, *shape)} (one per "
                    f"instance), got {arr.shape}"
                )
        return [{key: col[b] for key, col in columns.items()} for b in range(count)]

    def _solve_batch(
        self,
        X: np.ndarray,
        Xr: np.ndarray | None,
        masks: np.ndarray | None,
        context: list[dict] | None = None,
    ) -> BatchSolution:
        """:meth:`solve_batch` on checked inputs (``masks`` from ``batch_masks``, ``context`` from
        :meth:`_batch_context`)."""
        m, N = self.scenario.m, self.horizon
        B = len(X)
        start = time.perf_counter()
        U = np.zeros((B, N, m), dtype=np.int8)
        cost = np.zeros(B)
        nodes = np.zeros(B, dtype=np.int64)
        status = np.full(B, OPTIMAL, dtype=object)
        fast = self._solver.batched and self.time_limit is None and context is None
        if context is not None:
            for i in range(B):
                step = None if masks is None else step_masks(masks[i], N, m)
                rho = None if Xr is None else Xr[i]
                inst = instance(self.model, X[i], rho, **context[i])
                sol = self._solve(X[i], rho, step, None, inst)
                U[i], cost[i], nodes[i], status[i] = sol.u, sol.cost, sol.nodes, sol.status
        elif fast:
            groups = [(None, np.arange(B))] if masks is None else _group_rows(masks)
            for mask, idx in groups:
                horizon_mask = None if mask is None else repeated(mask, N)
                U[idx], cost[idx], nodes[idx] = self._solver.solve_many(X[idx], Xr[idx], horizon_mask)
        else:
            for i in range(B):
                step = None if masks is None else step_masks(masks[i], N, m)
                sol = self._solve(X[i], Xr[i], step, None)
                U[i], cost[i], nodes[i], status[i] = sol.u, sol.cost, sol.nodes, sol.status
        status = reported_statuses(status, cost)
        elapsed = time.perf_counter() - start
        first = (
            np.asarray(self.scenario.alphabet().label_of_pattern(U[:, 0]))
            if self.scenario.enumerable
            else np.full(B, -1)
        )
        return BatchSolution(
            u=U,
            cost=cost,
            first=first.astype(np.int64),
            status=status.astype(str),
            nodes=nodes,
            solve_time=elapsed,
            solver=self.solver_name,
        )

    def first_move_costs(
        self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any
    ) -> np.ndarray:
        """The best cost ``J`` with each first move fixed, for a batch of instances.

        ``out[b, k]`` is the optimum of eq. 6 for instance ``b`` when ``u_0`` is the cheapest
        available pattern of direction ``k`` (``inf`` where direction ``k`` is unavailable); its
        minimum over ``k`` is ``J*``. A predicted first move ``k`` is *optimal* when
        ``out[b, k] <= J* + 1e-9 (1 + |J*|)`` and its regret is ``out[b, k] − J*``.

        The tail after the first move is the horizon-(N−1) problem from the next states, solved
        exactly by this controller's solver; ``available`` ((m,) or (B, m)) holds over the horizon.
        In the general class (docs/design.md §2) the labels are those of the scenario's label set
        (patterns, where switching terms apply), ``general`` takes :meth:`solve_batch`'s keywords
        (``u_prev``, ``reference`` and the model ``Ad``, ``Bd``, ``w``, docs/design.md §7, whose
        stages after the first are the tail's), and a move that breaks a step limit is ``inf``.
        """
        sc = self.scenario
        if any(value is not None for value in general.values()) or not self._error_form:
            return self._general_first_move_costs(Xqs, Xref, available, general)
        X, Xr = self._batch_states(Xqs, Xref)
        B = len(X)
        masks = batch_masks(available, B, sc.m)
        out = np.full((B, len(sc.alphabet())), np.inf)
        groups = [(None, np.arange(B))] if masks is None else _group_rows(masks)
        for mask, idx in groups:
            al = sc.alphabet(mask)
            K = len(al)
            rows = np.repeat(idx, K)  # every (instance, available direction) pair
            cost = self._after_first_move(
                X[rows],
                Xr[rows],
                np.tile(al.directions, (len(idx), 1)),
                np.tile(al.costs, len(idx)),
                None if masks is None else masks[rows],
            )
            out[np.ix_(idx, al.labels)] = cost.reshape(len(idx), K)
        return out

    def first_move_cost(
        self, Xqs: Any, Xref: Any, labels: Any, available: Any = None, **general: Any
    ) -> np.ndarray:
        """``first_move_costs(...)[b, labels[b]]`` without solving for the other first moves (in the
        paper's problem shape; the general class computes them all)."""
        sc = self.scenario
        if general or not self._error_form:
            costs = self.first_move_costs(Xqs, Xref, available, **general)
            return costs[np.arange(len(costs)), np.asarray(labels, dtype=np.int64).reshape(len(costs))]
        X, Xr = self._batch_states(Xqs, Xref)
        B = len(X)
        labels = np.asarray(labels, dtype=np.int64).reshape(B)
        masks = batch_masks(available, B, sc.m)
        dirs, costs = np.zeros((B, sc.n)), np.full(B, np.inf)
        for b in range(B):
            al = sc.alphabet(None if masks is None else masks[b])
            if al.contains(int(labels[b])):
                pos = al.position(int(labels[b]))
                dirs[b], costs[b] = al.directions[pos], al.costs[pos]
        out = np.full(B, np.inf)
        ok = np.isfinite(costs)
        out[ok] = self._after_first_move(
            X[ok], Xr[ok], dirs[ok], costs[ok], None if masks is None else masks[ok]
        )
        return out

    def first_pattern_cost(self, Xqs: Any, Xref: Any, patterns: Any, available: Any = None) -> np.ndarray:
        """``J`` with the first pattern fixed to ``patterns[b]`` (B, m): its stage cost plus the exact
        horizon-(N−1) optimum after it; ``inf`` where it uses a dropped channel or a level a channel
        does not have. Needs no alphabet (the paper's problem shape, any ``m``).

        >>> import mpcq
        >>> mpc = mpcq.MPC("paper", 3)
        >>> u0 = mpc.solve([0.5, 0.0], [0.6, 0.1]).u[0]
        >>> bool(np.isclose(mpc.first_pattern_cost([[0.5, 0.0]], [[0.6, 0.1]], [u0])[0],
        ...                 mpc.solve([0.5, 0.0], [0.6, 0.1]).cost))
        True
        """
        sc = self.scenario
        if not self._error_form:
            raise MpcqInputError(
                f"first_pattern_cost covers the paper's problem shape; scenario '{sc.name}' is in the "
                "general class: use first_move_costs with labels"
            )
        X, Xr = self._batch_states(Xqs, Xref)
        U = np.asarray(patterns)
        if U.shape != (len(X), sc.m):
            raise MpcqInputError(f"patterns must have shape ({len(X)}, {sc.m}), got {U.shape}")
        U = U.astype(float)
        masks = batch_masks(available, len(X), sc.m)
        ok = np.all([np.isin(U[:, j], sc.levels[j]) for j in range(sc.m)], axis=0)
        if masks is not None:
            ok &= ~np.any((U != 0) & ~masks, axis=1)
        out = np.full(len(X), np.inf)
        moves = np.einsum("bi,ij,bj->b", U[ok], sc.R, U[ok])
        out[ok] = self._after_first_move(
            X[ok], Xr[ok], U[ok] @ sc.Bd.T, moves, None if masks is None else masks[ok]
        )
        return out

    def _batch_states(self, Xqs: Any, Xref: Any) -> tuple[np.ndarray, np.ndarray]:
        """Checked ``(Xqs, Xref)`` for the first-move entry points, of one length."""
        n = self.scenario.n
        X = as_states(Xqs, n, "Xqs", self._state_limit)
        Xr = as_states(Xref, n, "Xref", self._state_limit)
        if len(X) != len(Xr):
            raise MpcqInputError(f"Xqs and Xref must have the same length, got {len(X)} and {len(Xr)}")
        return X, Xr

    def _after_first_move(self, X, Xr, directions, move_costs, masks) -> np.ndarray:
        """``J`` with the first move fixed, one candidate per row: its stage cost plus the exact
        horizon-(N−1) optimum from the next states (the masks held over the tail)."""
        sc = self.scenario
        err = X - Xr
        stage = np.einsum("bi,ij,bj->b", err, sc.Q, err) + move_costs
        nxt = X @ sc.Ad.T + directions
        ref = Xr @ sc.Phi.T
        if self.horizon == 1:
            final = nxt - ref
            return stage + np.einsum("bi,ij,bj->b", final, sc.P, final)
        if self._tail is None:
            self._tail = MPC(sc, self.horizon - 1, self.solver_name, self.time_limit)
        # the states were checked at the entry point; the tail's own (conservative) limit may be
        # smaller than Ad x + d, so its checks are not repeated
        res = self._tail._solve_batch(nxt, ref, batch_masks(masks, len(nxt), sc.m))
        if np.any(res.status != OPTIMAL):
            bad = sorted(set(res.status[res.status != OPTIMAL]))
            raise SolverError(
                f"a tail solve did not reach optimality (status {', '.join(bad)}); raise the time limit"
            )
        return stage + res.cost

    @property
    def _error_form(self) -> bool:
        """Whether first-move costs can use the emulation error form (``C = I``, no ``w``, no
        switching terms): the batched path of the paper's problem shape (any level sets)."""
        sc = self.scenario
        return not (sc.switching or sc.C is not None or sc.w is not None or sc.tracking)

    def _general_first_move_costs(self, Xqs, Xref, available, general: dict) -> np.ndarray:
        """:meth:`first_move_costs` of the general class: each instance's stage-0 cost of every
        admissible first pattern plus the exact horizon-(N−1) optimum from the state it leads to,
        with that pattern as the tail's ``u_prev`` and the reference (and a moving model's stages)
        shifted by one step."""
        sc, N = self.scenario, self.horizon
        n, m = sc.n, sc.m
        X = as_states(Xqs, n, "Xqs", self._state_limit)
        Xr = None if Xref is None else as_states(Xref, n, "Xref", self._state_limit)
        B = len(X)
        masks = batch_masks(available, B, m)
        context = self._batch_context(B, **general) or [{}] * B
        full = sc.alphabet()
        out = np.full((B, len(full)), np.inf)
        tails: list[tuple[int, int, np.ndarray, dict]] = []  # (row, label, next state, tail keywords)
        stage = np.zeros((B, len(full)))
        for b in range(B):
            inst = instance(self.model, X[b], None if Xr is None else Xr[b], **context[b])
            blocked = blocked_labels(sc, None if masks is None else masks[b], inst.u_prev)
            labels = np.flatnonzero(~blocked)
            patterns = full.patterns[labels].astype(float)
            err = sc.Cmat @ inst.x - inst.reference[0]
            stage[b, labels] = (
                err @ sc.Q @ err
                + np.einsum("ki,ij,kj->k", patterns, sc.R, patterns)
                + switching_effort(sc, patterns - inst.u_prev)
            )
            nxt = inst.x @ inst.stage_Ad(0, sc).T + patterns @ inst.stage_Bd(0, sc).T + inst.affine[0]
            tail_model = {"w": inst.affine[1:]}
            if inst.Ad is not None:
                tail_model["Ad"] = inst.Ad[1:]
            if inst.Bd is not None:
                tail_model["Bd"] = inst.Bd[1:]
            for label, x1, pattern in zip(labels, nxt, full.patterns[labels], strict=True):
                tails.append(
                    (b, int(label), x1, {"u_prev": pattern, "reference": inst.reference[1:], **tail_model})
                )
        if not tails:
            return out
        rows = np.array([t[0] for t in tails])
        cols = np.array([t[1] for t in tails])
        X1 = np.array([t[2] for t in tails])
        if N == 1:
            final = X1 @ sc.Cmat.T - np.array([kw["reference"][0] for *_, kw in tails])
            tail_cost = np.einsum("bi,ij,bj->b", final, sc.P, final)
        else:
            if self._tail is None:
                self._tail = MPC(sc, N - 1, self.solver_name, self.time_limit)
            res = self._tail._solve_batch(
                X1, None, None if masks is None else masks[rows], [kw for *_, kw in tails]
            )
            unsolved = (res.status != OPTIMAL) & (res.status != "infeasible")
            if np.any(unsolved):
                bad = sorted(set(res.status[unsolved]))
                raise SolverError(
                    f"a tail solve did not reach optimality (status {', '.join(bad)}); raise the time limit"
                )
            tail_cost = np.where(res.status == OPTIMAL, res.cost, np.inf)
        out[rows, cols] = stage[rows, cols] + tail_cost
        return out

    #: the :class:`~mpcq.core.policy.Policy` kind: the exact MPC itself
    kind = "mpc"

    @property
    def has_labels(self) -> bool:
        """Whether :meth:`act` gives labels: the scenario's patterns can be enumerated."""
        return self.scenario.enumerable

    @property
    def description(self) -> str:
        """How reports name it: ``"exact MPC (N=3)"`` (``"scip MPC (N=3)"`` for another solver)."""
        return f"{self.solver_name} MPC (N={self.horizon})"

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        """The policy interface: the label of the optimal first move (``general``: :meth:`solve`'s
        keywords)."""
        return self.solve(x_qs, x_ref, available, **general).first

    def act_batch(self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The policy interface for many states: labels (B,) of the optimal first moves
        (``general``: :meth:`solve_batch`'s keywords)."""
        return self.solve_batch(Xqs, Xref, available, **general).first

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The optimal first pattern ``u_0`` (m,) int8; ``general`` takes :meth:`solve`'s
        ``reference``, ``u_prev``, ``disturbance`` and the model ``Ad``, ``Bd``, ``w``."""
        return self.solve(x_qs, x_ref, available, **general).u[0].copy()

    def cost(
        self,
        x_qs: Any,
        x_ref: Any,
        u: Any,
        **general: Any,
    ) -> float:
        """``J`` of the pattern sequence ``u`` (N, m) from ``x_qs``, ``x_ref`` (or a ``reference``);
        ``inf`` where a step limit forbids a transition. ``general``: :meth:`solve`'s keywords
        (``reference``, ``u_prev``, ``disturbance``, ``Ad``, ``Bd``, ``w``)."""
        n = self.scenario.n
        xi = as_state(x_qs, n, "x_qs")
        rho = None if x_ref is None else as_state(x_ref, n, "x_ref")
        given = {key: value for key, value in general.items() if value is not None}
        if self.scenario.standard and not given:
            return float(self.model.cost(xi, rho, u))
        inst = instance(self.model, xi, rho, **given)
        return float(general_cost(self.model, inst, u))

    def _label(self, pattern: np.ndarray) -> int:
        if not self.scenario.enumerable:
            return -1
        return int(self.scenario.alphabet().label_of_pattern(pattern))

    def _check_warm_start(self, warm_start: Any, masks: np.ndarray | None) -> np.ndarray:
        N, m = self.horizon, self.scenario.m
        arr = np.asarray(warm_start)
        if not self.scenario.ternary:
            if arr.shape != (N, m):
                raise MpcqInputError(f"warm_start must be an ({N}, {m}) array of patterns")
            self.scenario.alphabet().pattern_index(arr)  # each entry in its channel's levels
        elif arr.dtype.kind in "iu":  # the common case, a previous Solution.u: cheap range check
            if not (arr.shape == (N, m) and arr.min() >= -1 and arr.max() <= 1):
                raise MpcqInputError(f"warm_start must be an ({N}, {m}) array of -1/0/1 patterns")
        elif not (arr.shape == (N, m) and np.array_equal(arr, np.clip(np.rint(arr), -1, 1))):
            raise MpcqInputError(f"warm_start must be an ({N}, {m}) array of -1/0/1 patterns")
        if masks is not None:
            arr = np.where(masks, arr, 0)
        return arr.astype(np.int8)
