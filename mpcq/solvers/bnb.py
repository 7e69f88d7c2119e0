"""``exact``: depth-first branch and bound over the direction alphabet, compiled with numba.

Children of a node are the available directions at that step; each child is bounded below by the
cost so far plus the unconstrained LQ cost-to-go of its error (``HorizonModel.riccati``), which is
admissible because the ternary set lies inside R^m. Children are visited in order of that bound and
a subtree is cut once its bound exceeds the best cost found plus the tie tolerance, so every
sequence that ties with the optimum is seen and the lexicographically smallest label sequence is
returned: the same canonical answer as ``enumerate``. (If more than ``CANDIDATES`` sequences tie,
a second, label-ordered search finds the smallest one directly.)

The search state lives in a workspace of arrays, so a solve with a time limit runs in slices of
``SLICE`` nodes and stops between slices; without a limit it runs in one call.
"""

from __future__ import annotations

import numpy as np

from mpcq.horizon import HorizonModel
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, step_alphabets

#: Sequences within the tie tolerance that are kept before falling back to the ordered search.
CANDIDATES = 64
#: Nodes per slice when a time limit is set (a slice takes well under a millisecond here).
SLICE = 256


class _Packed:
    """Per-step alphabets as padded arrays for the kernels."""

    def __init__(self, alphabets: list, full, kmax: int, n: int, S: np.ndarray) -> None:
        N = len(alphabets)
        self.alphabets = alphabets
        self.D = np.zeros((N, kmax, n))
        self.dcost = np.zeros((N, kmax))
        self.cnt = np.zeros(N, dtype=np.int64)
        self._patterns = np.zeros((N, kmax, alphabets[0].patterns.shape[1]), dtype=np.int8)
        self._steps = np.arange(N)
        for j, al in enumerate(alphabets):
            K = len(al)
            self.D[j, :K] = al.directions
            self.dcost[j, :K] = al.costs
            self._patterns[j, :K] = al.patterns
            self.cnt[j] = K
        # dᵀ S_{j+1} d + cost(d): the part of a child's bound that depends on its direction only
        self.dS = self.dcost + np.einsum("jka,jab,jkb->jk", self.D, S[1:], self.D)
        self.first_labels = alphabets[0].labels
        # warm starts: pattern -> full label (base-3 code) -> position in each step's alphabet
        m = alphabets[0].patterns.shape[1]
        self._pattern_label = full._pattern_label
        self._pow3 = 3 ** np.arange(m - 1, -1, -1, dtype=np.int64)
        self._position = np.full((N, len(full)), -1, dtype=np.int64)
        for j, al in enumerate(alphabets):
            self._position[j, al.labels] = np.arange(len(al))

    def patterns(self, positions: np.ndarray) -> np.ndarray:
        """Patterns (N, m) of positions (N,), or (B, N, m) of positions (B, N)."""
        return self._patterns[self._steps, positions]

    def positions_of(self, U: np.ndarray) -> np.ndarray:
        """Positions in each step's alphabet of the directions of patterns ``U`` (N, m), which
        must respect the step masks (so their directions are available)."""
        labels = self._pattern_label[(U.astype(np.int64) + 1) @ self._pow3]
        return self._position[self._steps, labels]


#: ``exact`` switches to sphere decoding beyond this many directions per step.
MAX_ALPHABET = 81


def exact_solver(model: HorizonModel) -> Solver:
    """The default exact solver: the alphabet search when the alphabet is small, else sphere decoding.

    The alphabet search returns the canonical (lexicographically smallest) optimal sequence; sphere
    decoding returns an optimal sequence.
    """
    from mpcq.alphabet import MAX_ENUMERATED_CHANNELS

    sc = model.scenario
    if not sc.standard:
        from mpcq.solvers.general import GeneralBranchAndBound

        return GeneralBranchAndBound(model)
    if sc.m <= MAX_ENUMERATED_CHANNELS and (len(sc.alphabet()) <= MAX_ALPHABET or sc.allow_singular_R):
        return AlphabetBranchAndBound(model)
    from mpcq.solvers.sphere import SphereDecoding

    return SphereDecoding(model)


class AlphabetBranchAndBound(Solver):
    """Exact depth-first branch and bound over direction sequences (compiled)."""

    name = "alphabet-bnb"
    needs_alphabet = True

    def __init__(self, model: HorizonModel) -> None:
        from mpcq.solvers import _kernels

        super().__init__(model)
        self._k = _kernels
        sc = model.scenario
        N, n = model.N, model.n
        kmax = len(sc.alphabet())  # fails clearly when 3^m is too large
        S, T, Kc = model.riccati
        Lm = np.array(
            [
                sc.Bd @ np.linalg.pinv(sc.R + sc.Bd.T @ S[j + 1] @ sc.Bd, hermitian=True) @ sc.Bd.T
                for j in range(N)
            ]
        )
        self._consts = (model.drift_map.copy(), T, Kc, Lm, sc.Ad.copy())
        self._S, self._Q, self._P = S, sc.Q.copy(), sc.P.copy()
        self._packs: dict[bytes | None, _Packed] = {}
        # workspace
        self._ival = np.zeros(4, dtype=np.int64)
        self._fval = np.zeros(1)
        self._err = np.zeros((N + 1, n))
        self._acc = np.zeros(N + 1)
        self._pos = np.zeros(N, dtype=np.int64)
        self._seq = np.zeros(N, dtype=np.int64)
        self._base = np.zeros((N, n))
        self._vals = np.zeros((N, kmax))
        self._order = np.zeros((N, kmax), dtype=np.int64)
        self._cand_cost = np.zeros(CANDIDATES)
        self._cand_seq = np.zeros((CANDIDATES, N), dtype=np.int64)
        self._err0 = np.zeros(n)
        self._w = np.zeros((N, n))
        self._s = np.zeros((N + 1, n))
        self._c = np.zeros(N + 1)
        self._kmax = kmax
        self._no_warm = np.full(N, -1, dtype=np.int64)

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """A solve of the general class on this scenario (a given reference, ``u_prev`` or
        disturbance): the general branch and bound, built on first use."""
        if getattr(self, "_general", None) is None:
            from mpcq.solvers.general import GeneralBranchAndBound

            self._general = GeneralBranchAndBound(self.model)
        return self._general.solve_general(inst, masks, deadline, warm_start)

    def _pack(self, masks: np.ndarray | None) -> _Packed:
        key = None if masks is None else masks.tobytes()
        if key not in self._packs:
            full = self.model.scenario.alphabet()
            self._packs[key] = _Packed(
                step_alphabets(self.model, masks), full, self._kmax, self.model.n, self._S
            )
        return self._packs[key]

    def _workspace(self) -> tuple:
        return (
            self._ival,
            self._fval,
            self._err,
            self._acc,
            self._pos,
            self._seq,
            self._base,
            self._vals,
            self._order,
            self._cand_cost,
            self._cand_seq,
        )

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        k = self._k
        pk = self._pack(masks)
        N = self.model.N
        err0, w, s, c = self._err0, self._w, self._s, self._c
        ival, fval = self._ival, self._fval
        Ad, Q, P, S = self._consts[4], self._Q, self._P, self._S
        warm = self._no_warm if warm_start is None else pk.positions_of(warm_start)
        out = np.zeros(N, dtype=np.int64)
        budget = 1 << 62 if deadline.remaining() is None else SLICE
        total = k.run_one(
            x_qs,
            x_ref,
            *self._consts,
            Q,
            P,
            S,
            pk.D,
            pk.dcost,
            pk.dS,
            pk.cnt,
            warm,
            budget,
            err0,
            w,
            s,
            c,
            *self._workspace(),
            out,
        )
        timed_out = False
        if np.isnan(total):
            while not k.search(
                err0, Ad, Q, w, S, s, c, pk.D, pk.dcost, pk.dS, pk.cnt, budget, *self._workspace()
            ):
                if deadline.expired():
                    timed_out = True
                    break
            total = k.finish(
                err0,
                Ad,
                Q,
                P,
                w,
                S,
                s,
                c,
                pk.D,
                pk.dcost,
                pk.cnt,
                ival,
                fval,
                self._cand_cost,
                self._cand_seq,
                out,
            )
        if not np.isfinite(total):  # out of time before the first leaf: do nothing
            out = pk.positions_of(np.zeros((N, self.model.m), dtype=np.int8))
            total = k.sequence_cost(err0, Ad, Q, P, w, pk.D, pk.dcost, out)
        return RawSolution(
            u=pk.patterns(out),
            status=TIME_LIMIT if timed_out else OPTIMAL,
            nodes=int(ival[1]),
            cost=float(total),
            first=int(pk.first_labels[out[0]]),
        )

    def solve_many(self, X: np.ndarray, Xr: np.ndarray, masks: np.ndarray | None):
        """Solve a batch sharing one mask (or none) in one compiled call, with no time limit.

        Returns ``(U (B, N, m), cost (B,), nodes (B,))``.
        """
        pk = self._pack(masks)
        B, N = len(X), self.model.N
        out_pos = np.zeros((B, N), dtype=np.int64)
        out_cost = np.zeros(B)
        out_nodes = np.zeros(B, dtype=np.int64)
        drift_map, T, Kc, Lm, Ad = self._consts
        self._k.solve_many(
            np.ascontiguousarray(X, float),
            np.ascontiguousarray(Xr, float),
            drift_map,
            T,
            Kc,
            Lm,
            Ad,
            self._Q,
            self._P,
            self._S,
            pk.D,
            pk.dcost,
            pk.dS,
            pk.cnt,
            out_pos,
            out_cost,
            out_nodes,
            self._err0,
            self._w,
            self._s,
            self._c,
            *self._workspace(),
        )
        return pk.patterns(out_pos), out_cost, out_nodes
