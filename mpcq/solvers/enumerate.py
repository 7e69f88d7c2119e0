"""Brute force over all label sequences: the reference the other solvers are tested against.

:class:`Enumerate` evaluates every sequence of available directions (the paper's problem shape) or
of labels (:func:`enumerate_general`, the general class), vectorised step by step, and returns the
lexicographically smallest optimal one: the canonical answer ``exact`` gives too.
"""

from __future__ import annotations

import numpy as np

from mpcq.common.errors import AlphabetTooLargeError
from mpcq.core.horizon import HorizonModel, Instance
from mpcq.core.optimality import tie_tolerance
from mpcq.solvers.base import Deadline, RawSolution, Solver, step_alphabets
from mpcq.solvers.general import transition_costs
from mpcq.solvers.status import INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = [
    "MAX_SEQUENCES",
    "Enumerate",
    "enumerate_general",
]

#: Refuse beyond this many direction sequences (memory grows as count × n floats).
MAX_SEQUENCES = 4_000_000


class Enumerate(Solver):
    """Evaluate every sequence of available directions, vectorised step by step.

    Among sequences within the tie tolerance of the best it returns the lexicographically
    smallest label sequence, so the answer is canonical (the same one ``exact`` returns).
    """

    name = "enumerate"
    general = True
    moving_model = True
    needs_alphabet = True

    def __init__(self, model: HorizonModel, max_sequences: int = MAX_SEQUENCES) -> None:
        super().__init__(model)
        self.max_sequences = max_sequences
        model.scenario.alphabet()  # fail now, clearly, when 3^m is too large

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """Every label sequence of the general class (docs/design.md §2)."""
        return enumerate_general(self.model, inst, masks, deadline, self.max_sequences)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        sc = model.scenario
        alphabets = step_alphabets(model, masks)
        count = int(np.prod([float(len(a)) for a in alphabets]))
        if count > self.max_sequences:
            raise AlphabetTooLargeError(
                f"enumerate would evaluate {count:,} direction sequences (limit "
                f"{self.max_sequences:,}); use a shorter horizon or the 'exact' solver"
            )
        w = model.drift(x_ref)
        err = (x_qs - x_ref)[None, :]
        cost = np.zeros(1)
        for j, al in enumerate(alphabets):
            stage = np.einsum("bi,ij,bj->b", err, sc.Q, err)
            base = err @ sc.Ad.T + w[j]
            err = (base[:, None, :] + al.directions[None, :, :]).reshape(-1, model.n)
            cost = ((cost + stage)[:, None] + al.costs[None, :]).ravel()
        cost = cost + np.einsum("bi,ij,bj->b", err, sc.P, err)
        best = cost.min()
        # C-order flattening makes the smallest index the lexicographically smallest sequence
        winner = int(np.flatnonzero(cost <= best + tie_tolerance(best))[0])
        positions = np.unravel_index(winner, [len(a) for a in alphabets])
        u = np.array([al.patterns[p] for al, p in zip(alphabets, positions, strict=True)])
        # one vectorised pass cannot be stopped midway: a pass that ran past the limit says so
        status = TIME_LIMIT if deadline.expired() else OPTIMAL
        return RawSolution(u=u, status=status, nodes=count, bound=float(best))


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
        base = x @ inst.stage_Ad(j, sc).T + inst.affine[j]
        moves = al.directions if inst.Bd is None else al.patterns @ inst.Bd[j].T
        x = (base[:, None, :] + moves[None, :, :]).reshape(-1, model.n)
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
