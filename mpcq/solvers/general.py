"""``exact`` for the general problem class (docs/design.md §2): :class:`GeneralBranchAndBound`, the
compiled state-space branch and bound of :mod:`mpcq.solvers.kernels.general` over each step's label
set (directions, or patterns when switching terms make the decision depend on ``u_prev``), on an
:class:`~mpcq.core.horizon.Instance`.

It and :func:`~mpcq.solvers.enumerate.enumerate_general` return the lexicographically smallest
optimal label sequence, so they agree label for label. Both take a model passed to the solve (held
or per stage, docs/design.md §7): the branch and bound then computes its bound's quadratic part and
each label's move in the same compiled call as the search, so the solve costs about what a solve of
the scenario's own model costs. A problem whose step limits admit no
sequence (e.g. a dropped channel that ``u_prev`` cannot reach in one step) ends with status
``infeasible``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import mpcq.solvers.kernels.general as kernel
from mpcq.common.checks import repeated
from mpcq.common.errors import AlphabetTooLargeError
from mpcq.core.horizon import HorizonModel, Instance, general_cost, switching_effort
from mpcq.core.labels import breaks_step_limits
from mpcq.core.scenario import Scenario
from mpcq.solvers.base import Deadline, RawSolution, Solver, step_alphabets
from mpcq.solvers.kernels.lq import lq_cost_to_go
from mpcq.solvers.status import INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = [
    "MAX_LABELS",
    "SLICE",
    "GeneralBranchAndBound",
    "lq_bound",
    "output_cost_to_go",
    "switching_weight",
    "transition_costs",
]

#: The general branch and bound keeps a transition-cost table over the label set up to this size.
MAX_LABELS = 729
#: Nodes per slice when a time limit is set.
SLICE = 512
#: The node budget of a solve without a time limit: unbounded.
UNLIMITED = 1 << 62

_INT8, _INF = np.dtype(np.int8), float("inf")


def transition_costs(model: HorizonModel, from_patterns: np.ndarray, to_patterns: np.ndarray) -> np.ndarray:
    """``ΔuᵀSΔu + s1ᵀ|Δu|`` for every pair (rows: from, columns: to), ``inf`` where a step limit
    forbids the transition."""
    sc = model.scenario
    delta = to_patterns[None, :, :].astype(float) - from_patterns[:, None, :].astype(float)
    cost = switching_effort(sc, delta)
    cost[breaks_step_limits(sc, delta)] = np.inf
    return cost


def switching_weight(sc: Scenario) -> np.ndarray:
    """The quadratic weight ``W = S + diag(s1 / span)`` that bounds the switching effort from below:
    ``ΔuᵀWΔu <= ΔuᵀSΔu + s1ᵀ|Δu|`` for every move between levels, since ``|Δu_i| <= span_i`` (the
    channel's level range, or its step limit) gives ``|Δu_i| >= Δu_i² / span_i``; equal for moves of
    one span (two-level legs)."""
    span = np.array([max(lv) - min(lv) for lv in sc.levels], dtype=float)
    if sc.max_step is not None:
        span = np.minimum(span, np.asarray(sc.max_step, dtype=float))
    W = np.zeros((sc.m, sc.m)) if sc.S is None else np.array(sc.S, dtype=float)
    if sc.S1 is not None:
        W[np.diag_indices(sc.m)] += np.divide(sc.S1, span, out=np.zeros(sc.m), where=span > 0)
    return W


class _Bound(NamedTuple):
    """The LQ bound's model for the kernel: its constants ``(M, CQP)`` (:func:`~mpcq.solvers.kernels.
    general.model_constants`), the state weights ``W`` (2, nz, nz) and input weight ``R`` a moving
    model's recursion takes, and ``S`` (N+1, nz, nz)."""

    M: np.ndarray
    CQP: np.ndarray
    W: np.ndarray
    R: np.ndarray
    S: np.ndarray


def lq_bound(model: HorizonModel) -> _Bound:
    """The lower bound of the branch and bound on the scenario's own model (docs/design.md §5).

    Without switching terms: the unconstrained LQ cost-to-go over ``u ∈ R^m`` in ``x``
    (:func:`output_cost_to_go`). With them, the cost-to-go of the state ``z = (x, u_prev)`` over real
    increments ``v = u − u_prev`` weighted by :func:`switching_weight`, the input cost ``uᵀRu``
    carried by the next state (``z``'s lower right block, taken out of ``S_1..S_N`` again, since the
    search adds each label's input cost itself): at least the bound without switching terms, and
    far tighter where switching is what the finite set costs (a bridge with ``R = 0``, whose bound
    without it sees no cost beyond the next state)."""
    sc, N = model.scenario, model.N
    n, m, C = sc.n, sc.m, sc.Cmat
    nz = n + m if sc.switching else n
    W = np.zeros((2, nz, nz))
    W[0, :n, :n], W[1, :n, :n] = C.T @ sc.Q @ C, C.T @ sc.P @ C
    if sc.switching:
        W[:, n:, n:] = sc.R
        R = switching_weight(sc)
    else:
        R = np.array(sc.R, dtype=float)
    S = np.zeros((N + 1, nz, nz))
    T, K, L, Am, Fm = (np.zeros((N, nz, nz)) for _ in range(5))
    kernel.bound_model(repeated(sc.Ad, N), repeated(sc.Bd, N), W, R, S, T, K, L, Am, Fm, np.zeros((N, nz, m)))
    Cz = np.concatenate([C, np.zeros((sc.p, nz - n))], axis=1)
    M, CQP = kernel.model_constants(S, T, K, L, Am, Cz, sc.Q, sc.P, Fm)
    return _Bound(M, CQP, W, R, S)


def output_cost_to_go(model: HorizonModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~mpcq.solvers.kernels.lq.lq_cost_to_go` of the general class in state space, on the
    scenario's model: output weights ``CᵀQC`` and ``CᵀPC`` (switching terms left out, so it stays a
    lower bound)."""
    sc = model.scenario
    C = sc.Cmat
    return lq_cost_to_go(sc.Ad, sc.Bd, C.T @ sc.Q @ C, C.T @ sc.P @ C, sc.R, model.N)


class _Pack:
    """Each step's label set as padded arrays for the kernel (``DT``, ``PI``: as
    :func:`mpcq.solvers.kernels.general.label_tables` packs them; ``patterns`` (N, kmax, m))."""

    def __init__(self, model: HorizonModel, masks: np.ndarray | None, S: np.ndarray) -> None:
        alphabets = step_alphabets(model, masks)
        N, n = model.N, model.n
        kmax = max(len(al) for al in alphabets)
        # a move in the bound's state: (Bd u) in x, (Bd u, u) in the augmented z (lq_bound)
        self.D = np.zeros((N, kmax, S.shape[1]))
        dcost = np.zeros((N, kmax))
        lab = np.zeros((N, kmax), dtype=np.int64)
        cnt = np.zeros(N, dtype=np.int64)
        self.patterns = np.zeros((N, kmax, model.m), dtype=np.int8)
        for j, al in enumerate(alphabets):
            K = len(al)
            self.D[j, :K, :n] = al.directions
            if self.D.shape[2] > n:
                self.D[j, :K, n:] = al.patterns
            dcost[j, :K] = al.costs
            lab[j, :K] = al.labels
            self.patterns[j, :K] = al.patterns
            cnt[j] = K
        dSd = np.einsum("jka,jab,jkb->jk", self.D, S[1:], self.D)
        self.DT, self.PI = kernel.label_tables(dcost, dSd, lab, cnt, model.scenario.switching, n)
        self.kmax = kmax
        #: the kernel's arguments after the solve's own (set by the solver that made the pack)
        self.args: tuple = ()
        #: the same for a solve with its own model (copies of what it overwrites; on first use)
        self.moving_args: tuple = ()


class GeneralBranchAndBound(Solver):
    """Exact branch and bound for the whole class (compiled); canonical answers."""

    name = "general-bnb"
    general = True
    needs_alphabet = True
    moving_model = True

    def __init__(self, model: HorizonModel) -> None:
        super().__init__(model)
        self._k = kernel
        sc = model.scenario
        full = sc.alphabet()  # fails clearly when the patterns cannot be enumerated
        if sc.pattern_labels and len(full) > MAX_LABELS:
            raise AlphabetTooLargeError(
                f"the general branch and bound takes up to {MAX_LABELS} patterns per step, scenario "
                f"'{sc.name}' has {len(full)}; use scip or gurobi"
            )
        bound = lq_bound(model)
        self._S, self._M, self._CQP, self._W, self._R = bound.S, bound.M, bound.CQP, bound.W, bound.R
        self._nz = bound.S.shape[1]  # the search's state: x, or (x, u_prev) with switching terms
        self._moving_M: np.ndarray | None = None  # the constants a solve with its own model writes
        # the scenario's Ad and Bd per stage: the stages of a solve that passes only the other one
        self._held_Ad = repeated(sc.Ad, model.N)
        self._held_Bd = repeated(sc.Bd, model.N)
        self._trans = np.ascontiguousarray(
            transition_costs(model, full.patterns, full.patterns) if sc.switching else np.zeros((1, 1))
        )
        self._no_trans = np.zeros(1)
        self._full = full
        self._packs: dict[bytes | None, _Pack] = {}
        self._all_channels: _Pack | None = None  # the pack of most solves, kept at hand
        self._prev_costs: dict[bytes, np.ndarray] = {}
        self._work: dict[int, tuple] = {}  # the search's arrays, one set per label-set width
        self._switching = sc.switching
        self._u_shape = (model.N, model.m)
        self._solve_one = kernel.solve_one()  # compiled (or loaded from the cache) now
        self._solve_moving = None  # compiled on the first solve with its own model

    def _pack(self, masks: np.ndarray | None) -> _Pack:
        """The label tables of a channel mask, with the kernel's arguments that follow from them."""
        key = None if masks is None else masks.tobytes()
        pk = self._packs.get(key)
        if pk is None:
            pk = self._packs[key] = _Pack(self.model, masks, self._S)
            work = self._work.get(pk.kmax)
            if work is None:
                model = self.model
                work = self._work[pk.kmax] = kernel.workspace(model.N, self._nz, model.scenario.p, pk.kmax)
            # the kernel's arguments after the solve's own: constants, tables, workspace
            pk.args = (self._M, self._CQP, self._trans, pk.D, pk.DT, pk.PI, pk.patterns, *work)
        if key is None:
            self._all_channels = pk
        return pk

    def _moving_args(self, pk: _Pack) -> tuple:
        """:attr:`_Pack.args` of a solve with its own model, after its ``Ad`` and ``Bd``: the
        weights, then copies of the constants and moves the kernel overwrites with that model."""
        if self._solve_moving is None:
            self._solve_moving = kernel.solve_moving()
            self._moving_M = self._M.copy()
        M, CQP, trans, D, DT, *rest = pk.args
        pk.moving_args = (self._W, self._R, self._moving_M, CQP, trans, D.copy(), DT.copy(), *rest)
        return pk.moving_args

    def _from_prev(self, u_prev: np.ndarray) -> np.ndarray:
        """Transition costs from ``u_prev`` to every pattern, then ``u_prev`` itself (the start of
        the augmented state, :func:`~mpcq.solvers.kernels.general.start`); cached: few distinct
        ``u_prev`` occur."""
        key = u_prev.tobytes()  # int64 levels (core.horizon.instance validates them)
        costs = self._prev_costs.get(key)
        if costs is None:
            costs = transition_costs(self.model, u_prev[None, :], self._full.patterns)[0]
            costs = np.concatenate([costs, u_prev.astype(float)])
            costs = self._prev_costs[key] = np.ascontiguousarray(costs)
        return costs

    def solve_general(self, inst: Instance, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        k = self._k
        pk = self._all_channels if masks is None and self._all_channels is not None else self._pack(masks)
        trans0 = self._from_prev(inst.u_prev) if self._switching else self._no_trans
        x, ref, g = inst.x, inst.reference, inst.affine  # C-contiguous float64: instance() made them
        incumbent = _INF if warm_start is None else float(general_cost(self.model, inst, warm_start))
        budget = UNLIMITED if deadline.unlimited else SLICE
        u = np.empty(self._u_shape, _INT8)
        # one call: (the solve's own model,) bound, search, write u; a time limit's first slice may
        # stop short (STOPPED)
        if inst.moving:
            args = pk.moving_args or self._moving_args(pk)
            Ad = self._held_Ad if inst.Ad is None else inst.Ad
            Bd = self._held_Bd if inst.Bd is None else inst.Bd
            outcome, cost, bound, nodes, first = self._solve_moving(
                x, ref, g, trans0, Ad, Bd, *args, incumbent, budget, u
            )
            args = args[2:]  # the search's constants, tables and workspace, now of that model
        else:
            args = pk.args
            outcome, cost, bound, nodes, first = self._solve_one(
                x, ref, g, trans0, *args, incumbent, budget, u
            )
        if outcome == k.STOPPED:  # slices of nodes, the clock checked between them
            M, CQP, trans, D, DT, PI, patterns, E, F, vals, IW, order = args
            while not deadline.expired():
                if k.search(ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, SLICE):
                    break
            outcome, cost, bound, nodes, first = k.conclude(PI, patterns, E, F, vals, IW, u)
        if first < 0:  # no leaf reached: the warm start, else every step's zero pattern
            u = np.zeros(self._u_shape, _INT8) if warm_start is None else np.asarray(warm_start, _INT8)
        if outcome == k.STOPPED:
            return RawSolution(u=u, status=TIME_LIMIT, nodes=nodes)
        if outcome == k.INFEASIBLE:
            return RawSolution(u=u, status=INFEASIBLE, nodes=nodes)
        # the canonical leaf's cost (the terminal bound is the exact cost) and its label
        return RawSolution(u, OPTIMAL, nodes, bound, cost, first)  # positional: faster than keywords
