"""``exact`` for the general problem class (docs/design.md §2): :class:`GeneralBranchAndBound`, the
compiled state-space branch and bound of :mod:`mpcq.solvers.kernels.general` over each step's label
set (directions, or patterns when switching terms make the decision depend on ``u_prev``), on an
:class:`~mpcq.core.horizon.Instance`.

It and :func:`~mpcq.solvers.enumerate.enumerate_general` return the lexicographically smallest
optimal label sequence, so they agree label for label. A problem whose step limits admit no
sequence (e.g. a dropped channel that ``u_prev`` cannot reach in one step) ends with status
``infeasible``.
"""

from __future__ import annotations

import numpy as np

import mpcq.solvers.kernels.general as kernel
from mpcq.common.errors import AlphabetTooLargeError
from mpcq.core.horizon import HorizonModel, Instance, general_cost, switching_effort
from mpcq.core.labels import breaks_step_limits
from mpcq.solvers.base import Deadline, RawSolution, Solver, step_alphabets
from mpcq.solvers.status import INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = [
    "MAX_LABELS",
    "SLICE",
    "GeneralBranchAndBound",
    "transition_costs",
]

#: The general branch and bound keeps a transition-cost table over the label set up to this size.
MAX_LABELS = 729
#: Nodes per slice when a time limit is set.
SLICE = 512


def transition_costs(model: HorizonModel, from_patterns: np.ndarray, to_patterns: np.ndarray) -> np.ndarray:
    """``ΔuᵀSΔu + s1ᵀ|Δu|`` for every pair (rows: from, columns: to), ``inf`` where a step limit
    forbids the transition."""
    sc = model.scenario
    delta = to_patterns[None, :, :].astype(float) - from_patterns[:, None, :].astype(float)
    cost = switching_effort(sc, delta)
    cost[breaks_step_limits(sc, delta)] = np.inf
    return cost


class _Pack:
    """Each step's label set as padded arrays for the kernel."""

    def __init__(self, model: HorizonModel, masks: np.ndarray | None, S: np.ndarray) -> None:
        alphabets = step_alphabets(model, masks)
        N, n = model.N, model.n
        kmax = max(len(al) for al in alphabets)
        self.D = np.zeros((N, kmax, n))
        self.dcost = np.zeros((N, kmax))
        self.lab = np.zeros((N, kmax), dtype=np.int64)
        self.cnt = np.zeros(N, dtype=np.int64)
        self.patterns = np.zeros((N, kmax, model.m), dtype=np.int8)
        for j, al in enumerate(alphabets):
            K = len(al)
            self.D[j, :K] = al.directions
            self.dcost[j, :K] = al.costs
            self.lab[j, :K] = al.labels
            self.patterns[j, :K] = al.patterns
            self.cnt[j] = K
        self.dSd = np.einsum("jka,jab,jkb->jk", self.D, S[1:], self.D)
        self.kmax = kmax


class GeneralBranchAndBound(Solver):
    """Exact branch and bound for the whole class (compiled); canonical answers."""

    name = "general-bnb"
    general = True
    needs_alphabet = True

    def __init__(self, model: HorizonModel) -> None:
        super().__init__(model)
        self._k = kernel
        sc = model.scenario
        full = sc.alphabet()  # fails clearly when the patterns cannot be enumerated
        if sc.switching and len(full) > MAX_LABELS:
            raise AlphabetTooLargeError(
                f"the general branch and bound takes up to {MAX_LABELS} patterns per step, scenario "
                f"'{sc.name}' has {len(full)}; use scip or gurobi"
            )
        self._S, self._T, self._K, self._L = model.output_riccati
        self._trans = (
            transition_costs(model, full.patterns, full.patterns) if sc.switching else np.zeros((1, 1))
        )
        self._full = full
        self._packs: dict[bytes | None, _Pack] = {}
        self._prev_costs: dict[bytes, np.ndarray] = {}
        self._work: dict[int, tuple] = {}
        self._consts = (sc.Ad.copy(), sc.Cmat.copy(), sc.Q.copy())

    def _pack(self, masks: np.ndarray | None) -> _Pack:
        key = None if masks is None else masks.tobytes()
        if key not in self._packs:
            self._packs[key] = _Pack(self.model, masks, self._S)
        return self._packs[key]

    def _workspace(self, kmax: int) -> tuple:
        """The search's arrays, allocated once per label-set width (the kernel resets what it reads)."""
        if kmax not in self._work:
            N, n = self.model.N, self.model.n
            shapes = [
                (N + 1, n),
                (N + 1,),
                (N + 1, n),
                (N + 1,),
                (N,),
                (N, kmax),
                (N, kmax),
                (N,),
                (N,),
                (N,),
            ]
            kinds = [float, float, float, float, np.int64, float, np.int64, np.int64, np.int64, float]
            arrays = [np.zeros(shape, dtype=kind) for shape, kind in zip(shapes, kinds, strict=True)]
            self._work[kmax] = (*arrays, np.zeros(5, np.int64), np.zeros(2), np.zeros(N, np.int64))
        return self._work[kmax]

    def _from_prev(self, u_prev: np.ndarray) -> np.ndarray:
        """Transition costs from ``u_prev`` to every pattern (cached: few distinct ``u_prev``)."""
        key = u_prev.astype(np.int64).tobytes()
        if key not in self._prev_costs:
            self._prev_costs[key] = transition_costs(self.model, u_prev[None, :], self._full.patterns)[0]
        return self._prev_costs[key]

    def solve_general(self, inst: Instance, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        k = self._k
        model = self.model
        sc = model.scenario
        N = model.N
        pk = self._pack(masks)
        Ad, C, Q = self._consts
        switching = sc.switching
        trans0 = self._from_prev(inst.u_prev) if switching else np.zeros(1)
        sv, scs, xs, acc, seq, vals, order, nxt, kept, base, ival, fval, best = self._workspace(pk.kmax)
        args = (Ad, C, Q, self._S, sv, scs, inst.reference, inst.affine, pk.D, pk.dcost, pk.dSd, pk.lab,
                pk.cnt, self._trans, trans0, switching)  # fmt: skip
        work = (xs, acc, seq, vals, order, nxt, kept, base, ival, fval)
        incumbent = np.inf
        if warm_start is not None:
            incumbent = float(general_cost(model, inst, warm_start))
        timed_out = False
        if deadline.remaining() is None:
            k.solve_once(inst.x, sc.P, self._T, self._K, self._L, *args, *work, best, incumbent)
        else:  # slices of nodes, the clock checked between them
            k.prepare(Ad, C, Q, sc.P, self._T, self._K, self._L, inst.reference, inst.affine, sv, scs)
            k.start(inst.x, *args, *work, incumbent)
            while not k.search(*args, SLICE, *work, best):
                if deadline.expired():
                    timed_out = True
                    break
        nodes = int(ival[k.NODES])
        if ival[k.FOUND]:  # the best sequence found (the canonical optimum once the search ended)
            u = pk.patterns[np.arange(N), best]
        elif warm_start is not None:
            u = np.asarray(warm_start, dtype=np.int8)
        else:
            u = np.zeros((N, model.m), dtype=np.int8)
        if timed_out:
            return RawSolution(u=u, status=TIME_LIMIT, nodes=nodes)
        if not ival[k.FOUND]:
            return RawSolution(u=u, status=INFEASIBLE, nodes=nodes)
        # the canonical leaf's cost (the terminal bound is the exact cost) and its label
        return RawSolution(
            u=u,
            status=OPTIMAL,
            nodes=nodes,
            bound=float(fval[k.BEST]),
            cost=float(vals[N - 1, best[N - 1]]),
            first=int(pk.lab[0, best[0]]),
        )
