"""``sphere``: exact sphere decoding in u-space, for channel counts too large for an alphabet.

See :mod:`mpcq.solvers.kernels.sphere` for the method. ``exact`` uses it automatically when the alphabet
cannot be enumerated (or is very large).

The general class (docs/design.md §2, :meth:`SphereDecoding.solve_general`) keeps the squared switching
term in the quadratic form (``S`` is in :attr:`~mpcq.core.horizon.HorizonModel.general_hessian`), adds
``s1ᵀ|Δu|`` per level as each variable is fixed (known then, and nonnegative, so the bound stays
admissible) and applies the step limits as per-level constraints from the level chosen one step
earlier, over domains that :func:`level_domains` reduced to the completable levels. It needs that
Hessian positive definite (true whenever ``R`` is) and says so in one line otherwise.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

import mpcq.solvers.kernels.sphere as kernel
from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel, general_condensed, general_cost
from mpcq.solvers.base import Deadline, RawSolution, Solver, channel_bounds
from mpcq.solvers.status import INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = ["SphereDecoding", "level_domains"]

#: Nodes per slice when a time limit is set.
SLICE = 5000
#: The general Hessian counts as positive definite when its eigenvalues are above this fraction
#: of the largest.
DEFINITE = 1e-10


class SphereDecoding(Solver):
    """Depth-first sphere decoding over each variable's levels (``{-1,0,1}`` for the paper's
    problem), children cheapest first (Schnorr–Euchner)."""

    name = "sphere"
    general = True

    def __init__(self, model: HorizonModel) -> None:
        # the general class asks for a definite Hessian, not a definite R (S or C may supply it)
        self.needs_definite_hessian = model.scenario.standard
        super().__init__(model)
        self._k = kernel
        self._general: tuple | None = None
        if not model.scenario.standard:
            self._general_factor()
            return
        G = model.hessian
        size = G.shape[0]
        self._G = G
        self._chol = scipy.linalg.cho_factor(G)
        # G = RᵀR with R lower triangular: the Cholesky factor of G with its order reversed
        lower = np.linalg.cholesky(G[::-1, ::-1])
        self._R = np.ascontiguousarray(lower.T[::-1, ::-1])
        # the paper's problem as the kernel's special case: ternary levels, every variable measured
        # from the zero slot U[size] with no switching weight, and the channel bound |U_d| <= 1 or 0
        # (dropped) as the step limit from it. Row order 0, +1, -1: children of equal cost then come
        # in the order of rounding the conditional centre half to even, +1 before -1 at a centre of 0.
        self._ternary = (np.tile([0.0, 1.0, -1.0], (size, 1)), np.full(size, 3, dtype=np.int64))
        self._unswitched = (np.full(size, size, dtype=np.int64), np.zeros(size))
        self._ival = np.zeros(3, dtype=np.int64)
        self._fval = np.zeros(1)
        self._best = np.zeros(size)
        self._work = (np.zeros(size + 1), self._best, np.zeros(size + 1), np.zeros((size + 1, size)),
                      np.zeros((size, 3)), np.zeros((size, 3)), np.zeros(size, dtype=np.int64),
                      np.zeros(size, dtype=np.int64))  # fmt: skip

    def _residual(self, U: np.ndarray, ubar: np.ndarray) -> float:
        diff = U - ubar
        return float(diff @ self._G @ diff)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        upper = channel_bounds(model, masks).ravel()
        f, _ = model.linear_term(x_qs, x_ref)
        ubar = -scipy.linalg.cho_solve(self._chol, f)
        incumbent = np.clip(np.rint(ubar), -upper, upper)
        radius = self._residual(incumbent, ubar)
        if warm_start is not None:
            cand = np.asarray(warm_start, dtype=float).ravel() * upper
            if (value := self._residual(cand, ubar)) < radius:
                incumbent, radius = cand, value
        ival, fval, work = self._ival, self._fval, self._work
        self._best[:] = incumbent
        ival[:] = (-2, 0, 1)  # the incumbent is always feasible here
        fval[0] = radius
        problem = (self._R, ubar, *self._ternary, *self._unswitched, upper)
        timed_out = self._search(problem, deadline, ival, fval, work)
        u = np.rint(self._best).reshape(model.N, model.m).astype(np.int8)
        return RawSolution(u=u, status=TIME_LIMIT if timed_out else OPTIMAL, nodes=int(ival[self._k.NODES]))

    def _search(
        self, problem: tuple, deadline: Deadline, ival: np.ndarray, fval: np.ndarray, work: tuple
    ) -> bool:
        """Run :func:`~mpcq.solvers.kernels.sphere.sphere_search` to the end or the deadline, in
        slices of :data:`SLICE` nodes when a time limit is set; True when the deadline cut it short."""
        budget = 1 << 62 if deadline.unlimited else SLICE
        args = (*problem, budget, ival, fval, *work)
        while not self._k.sphere_search(*args):
            if deadline.expired():
                return True
        return False

    def _general_factor(self) -> tuple:
        """The general Hessian's Cholesky factors (built once): the one for ``Ū`` and the reversed
        lower-triangular ``R`` of the search."""
        if self._general is None:
            G = self.model.general_hessian
            eig = np.linalg.eigvalsh(G)
            try:
                # a factor of a numerically singular G exists but makes the search crawl: refuse it
                if not eig[0] > DEFINITE * eig[-1]:
                    raise np.linalg.LinAlgError
                chol = scipy.linalg.cho_factor(G)
                lower = np.linalg.cholesky(G[::-1, ::-1])
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
                raise MpcqInputError(
                    f"solver 'sphere' needs the MPC's Hessian positive definite and scenario "
                    f"'{self.model.scenario.name}' (horizon {self.model.N}) has a singular one (R is "
                    "singular): use exact, daqp, osqp-bnb, highs or scip"
                ) from None
            self._general = (G, chol, np.ascontiguousarray(lower.T[::-1, ::-1]))
        return self._general

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """Sphere decoding of the general class; see the module docstring."""
        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        L = N * m
        G, chol, R = self._general_factor()
        _, f, c = general_condensed(model, inst)
        ubar = -scipy.linalg.cho_solve(chol, f)
        allowed, low = model.scenario.level_table
        grid = (low + np.arange(allowed.shape[1])).astype(float)
        domain = level_domains(model, inst.u_prev, masks).reshape(L, -1)
        zero = np.zeros((N, m), dtype=np.int8)
        if not domain.any(axis=1).all():
            return RawSolution(u=zero, status=INFEASIBLE)
        nlevels = domain.sum(axis=1).astype(np.int64)
        levels = np.zeros(domain.shape)
        for d in range(L):  # each domain's levels, packed to the left
            levels[d, : nlevels[d]] = grid[domain[d]]
        # each variable is measured from its channel one step earlier; the first step from u_prev,
        # which the kernel reads from the tail of its point U
        prev_of = np.arange(-m, L - m, dtype=np.int64)
        prev_of[:m] += L + m
        U = np.zeros(L + m)
        U[L:] = inst.u_prev
        s1 = np.zeros(L) if sc.S1 is None else np.tile(np.asarray(sc.S1, float), N)
        max_step = np.full(L, np.inf) if sc.max_step is None else np.tile(sc.max_step, N).astype(float)
        ival = np.array([-2, 0, 0], dtype=np.int64)
        fval = np.array([np.inf])
        best = np.zeros(L)
        if warm_start is not None and np.isfinite(general_cost(model, inst, warm_start)):
            # its search value: J minus the constant the search leaves out
            best[:] = np.asarray(warm_start, float).ravel()
            fval[0] = float(general_cost(model, inst, warm_start)) - (c + f @ ubar)
            ival[self._k.FOUND] = 1
        width = domain.shape[1]
        work = (U, best, np.zeros(L + 1), np.zeros((L + 1, L)), np.zeros((L, width)),
                np.zeros((L, width)), np.zeros(L, dtype=np.int64), np.zeros(L, dtype=np.int64))  # fmt: skip
        timed_out = self._search(
            (R, ubar, levels, nlevels, prev_of, s1, max_step), deadline, ival, fval, work
        )
        u = np.rint(best).reshape(N, m).astype(np.int8)
        nodes = int(ival[self._k.NODES])
        if timed_out:
            return RawSolution(u=u if ival[self._k.FOUND] else zero, status=TIME_LIMIT, nodes=nodes)
        if not ival[self._k.FOUND]:
            return RawSolution(u=zero, status=INFEASIBLE, nodes=nodes)
        return RawSolution(u=u, status=OPTIMAL, nodes=nodes)


def level_domains(
    model: HorizonModel,
    u_prev: np.ndarray,
    masks: np.ndarray | None,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
) -> np.ndarray:
    """The levels each ``u_{j,i}`` can take in some sequence that meets every constraint (N, m, G).

    ``out[j, i, k]`` is True when level ``low + k`` (``low, G`` from
    :attr:`~mpcq.core.scenario.Scenario.level_table`) is in channel ``i``'s set, is 0 if the channel
    is masked at step ``j``, lies in ``[lo, hi]`` (flattened (N·m,) bounds, optional) and extends to
    a whole sequence from ``u_prev`` that keeps every step limit. The step limits couple each
    channel's steps in a chain only, so one forward and one backward pass make the domains exact:
    any level left can be completed, and a channel-step with no level left means no sequence exists.

    >>> from mpcq.core.scenario import Scenario
    >>> sc = Scenario.from_matrices(Ad=[[1.0]], Bd=[[0.1]], h=0.1, P=[[1.0]], Q=[[1.0]], R=[[0.01]],
    ...                             levels=[-2, -1, 0, 1, 2], max_step=1)
    >>> out = level_domains(HorizonModel(sc, 3), np.array([2]), np.array([[True], [True], [False]]))
    >>> [(np.flatnonzero(step[0]) - 2).tolist() for step in out]  # from 2 down to a dropout at j = 2
    [[1, 2], [0, 1], [0]]
    """
    sc = model.scenario
    N, m = model.N, model.m
    allowed, low = model.scenario.level_table
    grid = low + np.arange(allowed.shape[1])
    out = np.broadcast_to(allowed, (N, m, len(grid))).copy()
    if masks is not None:
        out[~masks] = grid == 0
    if lo is not None:
        out &= (grid >= lo.reshape(N, m, 1)) & (grid <= hi.reshape(N, m, 1))
    if sc.max_step is None:
        return out
    near = np.abs(grid[:, None] - grid[None, :])[None] <= np.asarray(sc.max_step)[:, None, None]
    prev = grid[None, :] == np.asarray(u_prev)[:, None]
    for j in range(N):  # reachable from u_prev
        out[j] &= (prev[:, :, None] & near).any(axis=1)
        prev = out[j]
    for j in range(N - 2, -1, -1):  # and able to go on to a level of the next step
        out[j] &= (out[j + 1][:, :, None] & near).any(axis=1)
    return out
