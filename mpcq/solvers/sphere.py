"""``sphere``: exact sphere decoding in u-space, for channel counts too large for an alphabet.

See :mod:`mpcq.solvers._sphere` for the method. ``exact`` uses it automatically when the alphabet
cannot be enumerated (or is very large).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from mpcq.horizon import HorizonModel
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, channel_bounds

#: Nodes per slice when a time limit is set.
SLICE = 5000


class SphereDecoding(Solver):
    """Depth-first sphere decoding over ``U ∈ {-1,0,1}^{Nm}`` with Schnorr–Euchner ordering."""

    name = "sphere"
    needs_definite_R = True

    def __init__(self, model: HorizonModel) -> None:
        from mpcq.solvers import _sphere

        super().__init__(model)
        self._k = _sphere
        G = model.hessian
        size = G.shape[0]
        self._G = G
        self._chol = scipy.linalg.cho_factor(G)
        # G = RᵀR with R lower triangular: the Cholesky factor of G with its order reversed
        lower = np.linalg.cholesky(G[::-1, ::-1])
        self._R = np.ascontiguousarray(lower.T[::-1, ::-1])
        self._ival = np.zeros(2, dtype=np.int64)
        self._fval = np.zeros(1)
        self._U = np.zeros(size)
        self._best = np.zeros(size)
        self._partial = np.zeros(size + 1)
        self._rowacc = np.zeros((size + 1, size))
        self._choices = np.zeros((size, 3), dtype=np.int64)
        self._nchoice = np.zeros(size, dtype=np.int64)
        self._which = np.zeros(size, dtype=np.int64)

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
        self._best[:] = incumbent
        self._ival[:] = (-2, 0)
        self._fval[0] = radius
        budget = 1 << 62 if deadline.remaining() is None else SLICE
        timed_out = False
        args = (
            self._R,
            ubar,
            upper.astype(np.int64),
            budget,
            self._ival,
            self._fval,
            self._U,
            self._best,
            self._partial,
            self._rowacc,
            self._choices,
            self._nchoice,
            self._which,
        )
        while not self._k.sphere_search(*args):
            if deadline.expired():
                timed_out = True
                break
        u = np.rint(self._best).reshape(model.N, model.m).astype(np.int8)
        return RawSolution(u=u, status=TIME_LIMIT if timed_out else OPTIMAL, nodes=int(self._ival[1]))
