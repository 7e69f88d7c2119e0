"""``exact``: depth-first branch and bound over the direction alphabet.

Children of a node are the available directions at that step; each child is bounded below by the
cost so far plus the unconstrained LQ cost-to-go of its error (``HorizonModel.tail_bound``), which is
admissible because the ternary set lies inside R^m. Children are visited in order of that bound, and
a subtree is dropped once its bound exceeds the best cost found plus the tie tolerance, so every
sequence that ties with the optimum is seen and the lexicographically smallest one is returned: the
same canonical answer as ``enumerate``.
"""

from __future__ import annotations

import numpy as np

from mpcq.horizon import HorizonModel, tie_tolerance
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, step_alphabets

#: Relative slack on bounds so that rounding in the bound never prunes a tying sequence.
BOUND_SLACK = 1e-12


class AlphabetBranchAndBound(Solver):
    """Exact depth-first branch and bound over direction sequences."""

    name = "exact"
    needs_alphabet = True

    def __init__(self, model: HorizonModel) -> None:
        super().__init__(model)
        model.scenario.alphabet()  # fail now, clearly, when 3^m is too large
        model.riccati  # noqa: B018  (precompute the bound's matrices once)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        sc = model.scenario
        N = model.N
        alphabets = step_alphabets(model, masks)
        w = model.drift(x_ref)
        S, s, c = model.tail_bound(w)
        Q, P, Ad = sc.Q, sc.P, sc.Ad

        best = np.inf
        candidates: list[tuple[float, tuple[int, ...]]] = []
        nodes = 0
        timed_out = False

        def offer(total: float, seq: tuple[int, ...]) -> None:
            nonlocal best, candidates
            if total < best:
                best = total
                limit = best + tie_tolerance(best)
                candidates = [cand for cand in candidates if cand[0] <= limit]
            if total <= best + tie_tolerance(best):
                candidates.append((total, seq))

        if warm_start is not None:
            seq = tuple(int(sc.alphabet().label_of_pattern(u)) for u in warm_start)
            offer(float(model.cost(x_qs, x_ref, warm_start)), seq)

        def visit(j: int, err: np.ndarray, acc: float, prefix: tuple[int, ...]) -> None:
            nonlocal nodes, timed_out
            if timed_out or deadline.expired():
                timed_out = True
                return
            nodes += 1
            al = alphabets[j]
            nxt = (Ad @ err + w[j])[None, :] + al.directions
            here = acc + float(err @ Q @ err) + al.costs
            if j == N - 1:
                totals = here + np.einsum("bi,ij,bj->b", nxt, P, nxt)
                for k in np.flatnonzero(totals <= totals.min() + tie_tolerance(totals.min())):
                    offer(float(totals[k]), prefix + (int(al.labels[k]),))
                return
            bounds = here + np.einsum("bi,ij,bj->b", nxt, S[j + 1], nxt) + 2 * nxt @ s[j + 1]
            bounds += c[j + 1]
            for k in np.argsort(bounds, kind="stable"):
                slack = BOUND_SLACK * (1.0 + abs(bounds[k]))
                if bounds[k] - slack > best + tie_tolerance(best):
                    break
                visit(j + 1, nxt[k], float(here[k]), prefix + (int(al.labels[k]),))

        visit(0, np.asarray(x_qs - x_ref, dtype=float), 0.0, ())
        if not candidates:  # out of time before the first leaf: fall back to doing nothing
            zero = sc.alphabet().zero_label
            offer(float(model.cost(x_qs, x_ref, np.zeros((N, model.m)))), (zero,) * N)
        seq = min(candidates, key=lambda cand: cand[1])[1]
        u = np.array([al.patterns[al.position(label)] for al, label in zip(alphabets, seq, strict=False)])
        if timed_out:
            return RawSolution(u=u, status=TIME_LIMIT, nodes=nodes)
        return RawSolution(u=u, status=OPTIMAL, nodes=nodes, bound=float(best))
