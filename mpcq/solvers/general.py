"""Exact solvers of the general problem class (DESIGN.md §5) on an :class:`~mpcq.horizon.Instance`.

* :class:`GeneralBranchAndBound`: ``exact`` for the general class, the compiled state-space branch
  and bound of :mod:`mpcq.solvers._general` over each step's label set (directions, or patterns
  when switching terms make the decision depend on ``u_prev``).
* :func:`enumerate_general`: every label sequence, vectorised (``enumerate``'s general case).
* :func:`one_hot`: the level sets as binaries, shared by the MIQP solvers (``scip``, ``gurobi``).

Both searches return the lexicographically smallest optimal label sequence, so they agree label
for label. A problem whose step limits admit no sequence (e.g. a dropped channel that ``u_prev``
cannot reach in one step) ends with status ``infeasible``.
"""

from __future__ import annotations

import numpy as np

from mpcq.errors import AlphabetTooLargeError, MpcqInputError
from mpcq.horizon import (
    HorizonModel,
    Instance,
    breaks_step_limits,
    general_cost,
    switching_effort,
    tie_tolerance,
)
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, step_alphabets

INFEASIBLE = "infeasible"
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
        from mpcq.solvers import _general

        super().__init__(model)
        self._k = _general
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


def enumerate_general(
    model: HorizonModel, inst: Instance, masks: np.ndarray | None, deadline: Deadline, max_sequences: int
) -> RawSolution:
    """Every label sequence, vectorised; the lexicographically smallest optimal one."""
    sc = model.scenario
    alphabets = step_alphabets(model, masks)
    count = int(np.prod([float(len(a)) for a in alphabets]))
    if count > max_sequences:
        raise AlphabetTooLargeError(
            f"enumerate would evaluate {count:,} label sequences (limit {max_sequences:,}); use a "
            "shorter horizon or the 'exact' solver"
        )
    C = sc.Cmat
    x = inst.x[None, :]
    cost = np.zeros(1)
    prev = inst.u_prev[None, :]
    for j, al in enumerate(alphabets):
        err = x @ C.T - inst.reference[j]
        stage = np.einsum("bi,ij,bj->b", err, sc.Q, err)
        base = x @ sc.Ad.T + inst.affine[j]
        x = (base[:, None, :] + al.directions[None, :, :]).reshape(-1, model.n)
        step = (cost + stage)[:, None] + al.costs[None, :]
        if sc.switching:
            step = step + transition_costs(model, prev, al.patterns)
            prev = np.broadcast_to(al.patterns[None], (len(prev), *al.patterns.shape)).reshape(-1, model.m)
        cost = step.ravel()
    err = x @ C.T - inst.reference[model.N]
    cost = cost + np.einsum("bi,ij,bj->b", err, sc.P, err)
    best = cost.min()
    status = TIME_LIMIT if deadline.expired() else OPTIMAL
    if not np.isfinite(best):
        return RawSolution(u=np.zeros((model.N, model.m), dtype=np.int8), status=INFEASIBLE, nodes=count)
    winner = int(np.flatnonzero(cost <= best + tie_tolerance(best))[0])
    positions = np.unravel_index(winner, [len(a) for a in alphabets])
    u = np.array([al.patterns[p] for al, p in zip(alphabets, positions, strict=True)])
    return RawSolution(u=u, status=status, nodes=count, bound=float(best))


def one_hot(levels: tuple[tuple[int, ...], ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(values, exists)`` (m, Lmax): channel ``i``'s nonzero levels padded with 0, and where a
    level exists; ``u_i = Σ_l values[i, l] b_{i,l}`` with binaries ``Σ_l b_{i,l} ≤ 1``."""
    nonzero = [[v for v in lv if v != 0] for lv in levels]
    width = max(len(v) for v in nonzero)
    values = np.zeros((len(levels), width))
    exists = np.zeros((len(levels), width), bool)
    for i, vals in enumerate(nonzero):
        values[i, : len(vals)] = vals
        exists[i, : len(vals)] = True
    return values, exists


def refuse_general(solver: Solver) -> None:
    """One clear line for a solver that solves only the paper's problem shape."""
    raise MpcqInputError(
        f"solver '{getattr(solver, 'name', solver)}' solves only the paper's problem shape (ternary "
        "channels, C = I, no w, no switching terms or step limits, the default reference); use exact, "
        "enumerate, scip or gurobi"
    )
