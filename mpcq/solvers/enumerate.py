"""Brute force over all direction sequences: the reference the other solvers are tested against."""

from __future__ import annotations

import numpy as np

from mpcq.errors import AlphabetTooLargeError
from mpcq.horizon import HorizonModel, tie_tolerance
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, step_alphabets

#: Refuse beyond this many direction sequences (memory grows as count × n floats).
MAX_SEQUENCES = 4_000_000


class Enumerate(Solver):
    """Evaluate every sequence of available directions, vectorised step by step.

    Among sequences within the tie tolerance of the best it returns the lexicographically
    smallest label sequence, so the answer is canonical (the same one ``exact`` returns).
    """

    name = "enumerate"
    general = True
    needs_alphabet = True

    def __init__(self, model: HorizonModel, max_sequences: int = MAX_SEQUENCES) -> None:
        super().__init__(model)
        self.max_sequences = max_sequences
        model.scenario.alphabet()  # fail now, clearly, when 3^m is too large

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """Every label sequence of the general class (DESIGN.md §5)."""
        from mpcq.solvers.general import enumerate_general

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
