"""``osqp-bnb``: branch and bound over the box-constrained QP relaxation, relaxations on OSQP.

The condensed problem is ``min UᵀGU + 2fᵀU + c`` over ``U ∈ {-1,0,1}^{Nm}``. A node fixes bounds
``l ≤ U ≤ u``; OSQP is set up once (``A = I``) and each node only updates ``l, u`` and warm-starts
from its parent's primal/dual pair.

What is guaranteed. OSQP's iterates are inexact, so its objective value is never used to prune.
Instead every node is bounded by the Lagrangian dual function evaluated at OSQP's multipliers ``y``,

    d(y) = −¼ (2f + y)ᵀ G⁻¹ (2f + y) − y₊ᵀu + y₋ᵀl + c,

which is a lower bound on the node's relaxation (hence on every integer point in it) for *any*
``y``, however inaccurate (``G`` is positive definite because ``R`` is). A node is pruned only when
``d(y)`` exceeds the incumbent by a relative margin of 1e-12, so with status ``optimal`` the returned
cost is within that margin (plus floating-point rounding) of the true optimum. The incumbent is
always an integer point whose cost is evaluated exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from mpcq.horizon import HorizonModel
from mpcq.solvers.base import OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, channel_bounds

#: Relative margin by which a node's dual bound must exceed the incumbent to be pruned.
PRUNE_MARGIN = 1e-12
#: A relaxed value this close to an integer counts as integral for branching.
INTEGRALITY_TOL = 1e-6


class OsqpBranchAndBound(Solver):
    """Depth-first branch and bound with OSQP relaxations and rigorous dual bounds."""

    name = "osqp-bnb"
    needs_definite_R = True

    def __init__(self, model: HorizonModel, **osqp_settings: float) -> None:
        import osqp

        super().__init__(model)
        self._G = model.hessian
        self._chol = scipy.linalg.cho_factor(self._G)
        size = self._G.shape[0]
        settings = dict(
            eps_abs=1e-7,
            eps_rel=1e-7,
            max_iter=4000,
            polishing=False,
            verbose=False,
            warm_starting=True,
        )
        settings.update(osqp_settings)
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=sp.triu(sp.csc_matrix(2.0 * self._G), format="csc"),
            q=np.zeros(size),
            A=sp.identity(size, format="csc"),
            l=-np.ones(size),
            u=np.ones(size),
            **settings,
        )

    def _objective(self, U: np.ndarray, f: np.ndarray, c: float) -> float:
        return float(U @ self._G @ U + 2 * f @ U + c)

    def _dual_bound(self, y: np.ndarray, f: np.ndarray, c: float, lo, hi) -> float:
        if not np.all(np.isfinite(y)):
            return -np.inf
        g = 2 * f + y
        return float(
            -0.25 * g @ scipy.linalg.cho_solve(self._chol, g)
            - np.maximum(y, 0) @ hi
            + np.maximum(-y, 0) @ lo
            + c
        )

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        bounds = channel_bounds(model, masks).ravel()
        f, c = model.linear_term(x_qs, x_ref)
        self._osqp.update(q=2 * f)

        def clip_round(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
            return np.clip(np.rint(x), lo, hi)

        # incumbent: the rounded unconstrained optimum, or the warm start if it is better
        lo0, hi0 = -bounds, bounds
        best_u = clip_round(-scipy.linalg.cho_solve(self._chol, f), lo0, hi0)
        best = self._objective(best_u, f, c)
        if warm_start is not None:
            cand = np.clip(np.asarray(warm_start, float).ravel(), lo0, hi0)
            if (value := self._objective(cand, f, c)) < best:
                best, best_u = value, cand

        stack = [(lo0, hi0, None, None)]
        nodes = 0
        while stack:
            if deadline.expired():
                return RawSolution(u=self._as_pattern(best_u), status=TIME_LIMIT, nodes=nodes)
            lo, hi, x0, y0 = stack.pop()
            nodes += 1
            free = lo < hi
            if not free.any():  # a leaf: every variable fixed
                value = self._objective(lo, f, c)
                if value < best:
                    best, best_u = value, lo.copy()
                continue
            self._osqp.update(l=lo, u=hi)
            if x0 is not None:
                self._osqp.warm_start(x=x0, y=y0)
            res = self._osqp.solve(raise_error=False)
            x = np.clip(np.nan_to_num(res.x), lo, hi)
            y = res.y
            bound = self._dual_bound(y, f, c, lo, hi)
            if bound - PRUNE_MARGIN * (1.0 + abs(best)) >= best:
                continue
            rounded = clip_round(x, lo, hi)
            value = self._objective(rounded, f, c)
            if value < best:
                best, best_u = value, rounded
            frac = np.where(free, np.abs(x - np.rint(x)), -1.0)
            var = int(np.argmax(frac))
            if frac[var] <= INTEGRALITY_TOL:
                # relaxation is (nearly) integral; the rounded point was offered above. Branch on
                # the first free variable so the node's remaining gap is still closed exactly.
                var = int(np.flatnonzero(free)[0])
            stack.extend(self._children(lo, hi, var, x[var], x, y))
        return RawSolution(u=self._as_pattern(best_u), status=OPTIMAL, nodes=nodes, bound=best)

    @staticmethod
    def _children(lo, hi, var, value, x, y):
        """Child boxes for ``var``; the one holding the relaxed value last (it is popped first)."""
        low, high = int(lo[var]), int(hi[var])
        near = int(np.clip(np.rint(value), low, high))
        pieces = []
        if abs(value - near) > INTEGRALITY_TOL:
            split = int(np.floor(value))
            pieces = [(low, split), (split + 1, high)]
            if near <= split:
                pieces.reverse()
        else:
            pieces = [(a, b) for a, b in ((low, near - 1), (near + 1, high)) if a <= b]
            pieces.append((near, near))
        out = []
        for a, b in pieces:
            child_lo, child_hi = lo.copy(), hi.copy()
            child_lo[var], child_hi[var] = a, b
            out.append((child_lo, child_hi, x, y))
        return out

    def _as_pattern(self, U: np.ndarray) -> np.ndarray:
        return np.rint(U).reshape(self.model.N, self.model.m).astype(np.int8)
