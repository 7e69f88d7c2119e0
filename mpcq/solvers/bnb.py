"""``exact``: depth-first branch and bound over the direction alphabet, compiled with numba.

When ``Ad = I`` and the directions lie on a lattice (``paper`` and its variants) the reachable
errors of a horizon are finitely many lattice points and :func:`lattice_basis` lets the solver
replace the search by an exact dynamic program over them (``kernels.lattice_dp``): its work is
fixed by ``N`` (about 0.2 ms at N = 10 and a few ms at N = 20 for ``paper``), with no tail, and it
returns the same canonical sequence. The search below is used otherwise.

Children of a node are the available directions at that step; each child is bounded below by the
cost so far plus the unconstrained LQ cost-to-go of its error (``lq_cost_to_go``, and per solve its
affine part ``kernels.lq.affine_cost_to_go``), which is admissible because the ternary set lies
inside R^m. Children are visited in order of that bound and a subtree is cut once its bound exceeds
the best cost found plus the tie tolerance, so every sequence that ties with the optimum is seen and
the lexicographically smallest label sequence is returned: the same canonical answer as
``enumerate``. (If more than ``CANDIDATES`` sequences tie,
a second, label-ordered search finds the smallest one directly.)

The search state lives in a workspace of arrays, so a solve with a time limit runs in slices of
``SLICE`` nodes and stops between slices; without a limit it runs in one call.
"""

from __future__ import annotations

import numpy as np

import mpcq.solvers.kernels.alphabet as kernels
from mpcq.common.checks import state_vector, unit_vector
from mpcq.core.horizon import HorizonModel
from mpcq.solvers.base import Deadline, RawSolution, Solver, step_alphabets
from mpcq.solvers.general import GeneralBranchAndBound
from mpcq.solvers.kernels.lq import lq_cost_to_go
from mpcq.solvers.status import OPTIMAL, TIME_LIMIT

__all__ = ["AlphabetBranchAndBound", "lattice_basis"]

#: Sequences within the tie tolerance that are kept before falling back to the ordered search.
CANDIDATES = 64
#: Nodes per slice when a time limit is set (a slice takes well under a millisecond here).
SLICE = 256
#: The node budget of a solve without a time limit: unbounded.
UNLIMITED = 1 << 62

_INT8, _NAN = np.dtype(np.int8), float("nan")


class _Packed:
    """Per-step alphabets as padded arrays for the kernels (``DC``, ``PI`` and ``pat``: as
    :func:`mpcq.solvers.kernels.step_tables` packs them for the compiled entry points)."""

    def __init__(self, alphabets: list, full, kmax: int, n: int, S: np.ndarray, kernels) -> None:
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
        self.pat = self._patterns
        idle = self.positions_of(np.zeros((N, m), dtype=np.int8))  # "do nothing" at every step
        self.DC, self.PI = kernels.step_tables(self.dcost, self.dS, self.cnt, idle, self.first_labels)

    def patterns(self, positions: np.ndarray) -> np.ndarray:
        """Patterns (N, m) of positions (N,), or (B, N, m) of positions (B, N)."""
        return self._patterns[self._steps, positions]

    def positions_of(self, U: np.ndarray) -> np.ndarray:
        """Positions in each step's alphabet of the directions of patterns ``U`` (N, m), which
        must respect the step masks (so their directions are available)."""
        labels = self._pattern_label[(U.astype(np.int64) + 1) @ self._pow3]
        return self._position[self._steps, labels]


#: The lattice dynamic program is used while it evaluates at most this many (state, direction)
#: pairs per solve (about 20 ms here); beyond it the branch and bound runs.
LATTICE_WORK = 4_000_000


def lattice_basis(Ad: np.ndarray, Bd: np.ndarray, tol: float = 1e-9) -> tuple | None:
    """``(Bas, Zcols)`` with ``Bd = Bas @ Zcols``, ``Zcols`` integer, when ``Ad = I`` exactly and the
    columns of ``Bd`` generate a full-rank lattice (``Bas`` is ``n`` of them); else ``None``.

    Then every direction ``Bd u`` is the lattice vector ``Bas @ (Zcols @ u)`` and the errors reachable
    in ``j`` steps form a finite set of lattice points: the dynamic program of
    :func:`mpcq.solvers.kernels.lattice_dp` solves the horizon exactly.

    >>> Bas, Z = lattice_basis(np.eye(2), 0.05 * np.array([[1.0, 0, -1, 0], [0, 1, 0, 1]]))
    >>> Z.tolist()
    [[1, 0, -1, 0], [0, 1, 0, 1]]
    """
    n, m = Bd.shape
    if not np.array_equal(Ad, np.eye(n)):
        return None
    cols: list[int] = []
    for i in range(m):  # the first n independent columns
        trial = Bd[:, cols + [i]]
        if np.linalg.matrix_rank(trial, tol=tol * max(1.0, np.abs(Bd).max())) == len(cols) + 1:
            cols.append(i)
        if len(cols) == n:
            break
    if len(cols) < n:
        return None
    Bas = Bd[:, cols]
    Z = np.linalg.solve(Bas, Bd)
    Zint = np.rint(Z)
    if not np.all(np.abs(Z - Zint) <= tol) or not np.allclose(Bas @ Zint, Bd, rtol=0, atol=1e-13):
        return None
    return np.ascontiguousarray(Bas), Zint.astype(np.int64)


#: The lattice dynamic program replaces the search from this horizon on (benchmarks/results/scale.md,
#: paper: N = 3 median 18.3 µs either way; N = 5 p95 69 µs against the search's 107 µs, max 4 ms
#: against 50 ms; N = 10 p95 0.27 ms against 38 ms).
LATTICE_MIN_HORIZON = 5


class AlphabetBranchAndBound(Solver):
    """Exact depth-first branch and bound over direction sequences (compiled); the lattice
    dynamic program instead where it applies (``lattice=True``, see :func:`lattice_basis`)."""

    name = "alphabet-bnb"
    needs_alphabet = True
    batched = True
    moving_model = True  # through the general branch and bound

    def __init__(self, model: HorizonModel, *, lattice: bool = True) -> None:
        super().__init__(model)
        self._k = kernels
        sc = model.scenario
        N, n = model.N, model.n
        kmax = len(sc.alphabet())  # fails clearly when 3^m is too large
        S, T, Kc, Lm = lq_cost_to_go(sc.Ad, sc.Bd, sc.Q, sc.P, sc.R, N)
        self._consts = (model.drift_map.copy(), T, Kc, Lm, sc.Ad.copy())
        self._S, self._Q, self._P = S, sc.Q.copy(), sc.P.copy()
        self._M = kernels.model_constants(*self._consts[:4], S, sc.Ad, sc.Q, sc.P)
        self._packs: dict[bytes | None, _Packed] = {}
        self._general: GeneralBranchAndBound | None = None  # a general-class solve's, on first use
        self._work = kernels.workspace(N, n, kmax, CANDIDATES)
        E, F, _, IW, _, _ = self._work
        # the parts the lattice program uses, views of the workspace
        self._err0, self._w, self._s, *_, self._c = kernels.split_workspace(E, F, IW, N)[:7]
        self._kmax = kmax
        self._no_warm = np.full(N, -1, dtype=np.int64)
        self._solve_one = kernels.solve_one()  # compiled (or loaded from the cache) now
        self._vector, self._u_shape = (n,), (N, model.m)
        # the dynamic program's work grows with N but has no tail; below LATTICE_MIN_HORIZON the
        # search is as fast at the median and cheaper to call
        use_lattice = lattice and N >= LATTICE_MIN_HORIZON
        self._lattice = lattice_basis(sc.Ad, sc.Bd) if use_lattice else None
        if self._lattice is not None:
            Zfull = sc.alphabet().patterns.astype(np.int64) @ self._lattice[1].T
            self._reach = np.abs(Zfull).max(axis=0).astype(np.int64)
            sizes = np.array([np.prod(2 * self._reach * j + 1, dtype=float) for j in range(N + 1)])
            if sizes[:N].sum() * kmax + sizes[N] > LATTICE_WORK:
                self._lattice = None
            else:
                self._V = np.zeros((N + 1, int(sizes.max())))

    def _lattice_steps(self, pk: _Packed) -> np.ndarray:
        """Integer lattice coordinates (N, kmax, n) of each step's directions."""
        if getattr(pk, "Z", None) is None:
            pk.Z = np.ascontiguousarray(pk._patterns.astype(np.int64) @ self._lattice[1].T)
        return pk.Z

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """A solve of the general class on this scenario (a given reference, ``u_prev`` or
        disturbance): the general branch and bound, built on first use."""
        if self._general is None:
            self._general = GeneralBranchAndBound(self.model)
        return self._general.solve_general(inst, masks, deadline, warm_start)

    def _pack(self, masks: np.ndarray | None) -> _Packed:
        key = None if masks is None else masks.tobytes()
        if key not in self._packs:
            full = self.model.scenario.alphabet()
            self._packs[key] = _Packed(
                step_alphabets(self.model, masks), full, self._kmax, self.model.n, self._S, self._k
            )
        return self._packs[key]

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        pk = self._packs.get(None if masks is None else masks.tobytes()) or self._pack(masks)
        if self._lattice is not None:
            return self._solve_lattice(x_qs, x_ref, pk)
        # the compiled entry point takes exactly C-contiguous float64 vectors (as MPC.solve's are)
        if not (unit_vector(x_qs, self._vector) and unit_vector(x_ref, self._vector)):
            n = self.model.n
            x_qs, x_ref = state_vector(x_qs, n, "x_qs"), state_vector(x_ref, n, "x_ref")
        warm = self._no_warm if warm_start is None else pk.positions_of(warm_start)
        limited = not deadline.unlimited
        u = np.empty(self._u_shape, _INT8)
        M, work = self._M, self._work
        # one call: set up, search, pick, write u; NaN when a time limit's first slice ran out
        total, nodes, first = self._solve_one(
            x_qs, x_ref, M, pk.D, pk.DC, pk.PI, pk.pat, *work, warm, SLICE if limited else UNLIMITED, u
        )
        status = OPTIMAL
        if total != total:
            while not self._k.resume(M, pk.D, pk.DC, pk.PI, *work, SLICE):
                if deadline.expired():
                    status = TIME_LIMIT
                    break
            # out of time before the first leaf: every step's zero pattern (do nothing)
            total, nodes, first = self._k.conclude(M, pk.D, pk.DC, pk.PI, pk.pat, *work, np.nan, u)
        return RawSolution(u, status, nodes, _NAN, total, first)  # positional: half the time of keywords

    def _solve_lattice(self, x_qs, x_ref, pk: _Packed) -> RawSolution:
        """:meth:`solve` by the lattice dynamic program: exact and canonical without search (a warm
        start has nothing to add)."""
        k = self._k
        err0, w, s, c = self._err0, self._w, self._s, self._c
        out = np.zeros(self.model.N, dtype=np.int64)
        k.prepare(x_qs, x_ref, *self._consts, err0, w, s, c)
        _, states = k.lattice_dp(
            err0, w, self._Q, self._P, self._lattice[0], self._lattice_steps(pk), pk.dcost, pk.cnt,
            self._reach, self._V, out,
        )  # fmt: skip
        return RawSolution(
            u=pk.patterns(out),
            status=OPTIMAL,
            nodes=int(states),
            cost=float(k.sequence_cost(err0, self._consts[4], self._Q, self._P, w, pk.D, pk.dcost, out)),
            first=int(pk.first_labels[out[0]]),
        )

    def solve_many(self, X: np.ndarray, Xr: np.ndarray, masks: np.ndarray | None):
        """Solve a batch sharing one mask (or none) in one compiled call, with no time limit.

        Returns ``(U (B, N, m), cost (B,), nodes (B,))``.
        """
        pk = self._pack(masks)
        B, N = len(X), self.model.N
        out_cost = np.zeros(B)
        out_nodes = np.zeros(B, dtype=np.int64)
        drift_map, T, Kc, Lm, Ad = self._consts
        if self._lattice is not None:
            out_pos = np.zeros((B, N), dtype=np.int64)
            self._k.lattice_many(
                np.ascontiguousarray(X, float), np.ascontiguousarray(Xr, float), drift_map, T, Kc, Lm, Ad,
                self._Q, self._P, self._S, self._lattice[0], self._lattice_steps(pk), pk.dcost, pk.cnt,
                self._reach, self._V, out_pos, out_cost, out_nodes, self._err0, self._w, self._s, self._c,
                pk.D,
            )  # fmt: skip
            return pk.patterns(out_pos), out_cost, out_nodes
        U = np.zeros((B, N, self.model.m), dtype=np.int8)
        self._k.solve_many(
            np.ascontiguousarray(X, float), np.ascontiguousarray(Xr, float), self._M, pk.D, pk.DC, pk.PI,
            pk.pat, *self._work, U, out_cost, out_nodes,
        )  # fmt: skip
        return U, out_cost, out_nodes
