"""``box-bnb``: branch and bound on the box relaxation of the least-squares form, for many channels.

``exact`` uses it beyond :data:`~mpcq.solvers.exact.BOX_CHANNELS` channels, where sphere decoding's
unconstrained bound collapses (``m ≫ n``). Each node's bound is the dual bound of its box relaxation,
valid at any iterate; incumbents come from rounding and the single-variable level search.
"""

from __future__ import annotations

import numpy as np

import mpcq.solvers.kernels.sphere as kernel
from mpcq.core.horizon import HorizonModel
from mpcq.solvers.base import Deadline, RawSolution, Solver, channel_bounds
from mpcq.solvers.kernels.local_search import residual
from mpcq.solvers.least_squares import least_squares_form
from mpcq.solvers.status import OPTIMAL, TIME_LIMIT

__all__ = ["BoxBranchAndBound"]


class BoxBranchAndBound(Solver):
    """Exact branch and bound in u-space with the box/L1 relaxation as its bound (``box-bnb``).

    For ternary ``u`` each ``d_i u_i²`` equals ``d_i |u_i|``, so with ``R = diag(d) + R'`` (``d``
    the diagonal of a diagonal ``R``, else just below ``λ_min(R)``; ``R' ⪰ 0``)

        J(U) = c₀ + ‖b + AU‖² + Σ_i d_i |U_i|,

    with ``A, b`` the weighted prediction of the errors ``e_1..e_N`` (and ``R'``'s sparse Cholesky
    root: its rows cost each column its band, so a coupled ``R`` costs about what a diagonal one does),
    ``c₀ = e_0ᵀQe_0``. Over the box ``[-1, 1]^{Nm}`` this is a convex (LASSO-like) relaxation, far
    tighter than the unconstrained quadratic of sphere decoding when ``m ≫ n``: its dual lives in the
    ``N n`` dimensions of the errors and *any* dual point gives a lower bound (see
    :func:`mpcq.solvers.kernels.sphere.box_search`), so the proof never depends on how well a relaxation
    was solved. Branching is dynamic (most fractional variable), incumbents come from rounding every
    relaxed point (polished by one-variable moves at the root) and from ``warm_start``. Returns an
    optimal sequence (within ``1e-11 (1 + J)`` of ``J*``, inside the tie tolerance); no tie rule.
    """

    name = "box-bnb"
    #: Coordinate-descent sweeps at the root and at every other node.
    ROOT_SWEEPS = 200
    SWEEPS = 24
    SLICE = 64

    def __init__(self, model: HorizonModel) -> None:
        super().__init__(model)
        self._k = kernel
        form = least_squares_form(model)
        self._Cw = form.Cw
        self._p_err = form.Cw.shape[0]
        self._At, self._norms, self._d = form.At, form.norms, form.d
        self._form = form
        self._root = (form.root_index, form.root_value)
        #: box_search's packed problem: the form's columns, their squared norms, the |u| weights
        self._problem = (form.At, *self._root, form.norms, form.d)
        self._L, self._p = form.At.shape[0], form.rows

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        N, m, n = model.N, model.m, model.n
        L, p = self._L, self._p
        z = model.free_error(x_qs, x_ref)
        b = np.zeros(p)
        b[: self._p_err] = self._Cw @ z[n:]
        upper = channel_bounds(model, masks).ravel()
        lo, hi = -upper.copy(), upper.copy()
        ival = np.zeros(4, dtype=np.int64)
        fval = np.array([np.inf])
        best = np.zeros(L)
        if warm_start is not None:
            cand = np.asarray(warm_start, dtype=float).ravel() * upper
            r2 = np.zeros(p)
            residual(self._At, *self._root, b, cand, r2)
            fval[0] = self._k._value(r2, self._d, cand)
            best[:] = cand
        x = np.zeros(L)
        work = (x, np.zeros(p), best, np.zeros(L), np.zeros(p))
        depth = 2 * L + 2
        stack = (np.zeros(3 * depth, np.int64), np.zeros(3 * depth), np.zeros(3 * depth),
                 np.zeros(3 * depth, np.int64))  # fmt: skip
        trail = (np.zeros(depth, np.int64), np.zeros(depth), np.zeros(depth))
        budget = 1 << 62 if deadline.unlimited else self.SLICE
        sweeps = (self.SWEEPS, self.ROOT_SWEEPS)
        args = (self._problem, b, lo, hi, budget, *sweeps, ival, fval, work, stack, trail)
        timed_out = False
        while not self._k.box_search(*args):
            if deadline.expired():
                timed_out = True
                break
        nodes = int(ival[self._k.BOX_NODES])
        if not np.isfinite(fval[0]):  # out of time before the root's rounding: do nothing
            return RawSolution(u=np.zeros((N, m), np.int8), status=TIME_LIMIT, nodes=nodes)
        u = np.rint(best).reshape(N, m).astype(np.int8)
        # J of the answer from a fresh residual (ternary: d u² = d |u|), so MPC need not roll it out
        r2 = np.zeros(p)
        residual(self._At, *self._root, b, best, r2)
        e0 = np.asarray(x_qs, float) - np.asarray(x_ref, float)
        cost = float(e0 @ model.scenario.Q @ e0 + self._k._value(r2, self._d, best))
        return RawSolution(u=u, status=TIME_LIMIT if timed_out else OPTIMAL, nodes=nodes, cost=cost)
