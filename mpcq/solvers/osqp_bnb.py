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

The general class (docs/design.md §2, :meth:`OsqpBranchAndBound.solve_general`) relaxes each channel's
level set to its interval, keeps ``s1ᵀ|Δu|`` exact with ``t ≥ ±Δu`` and the step limits as rows,
and branches on the levels themselves (sets with gaps such as ``{-2, 0, 2}`` included). Its
Hessian may be singular (``R``, ``S`` semidefinite, ``C ≠ I``), so the bound above is not
available; a node is instead bounded by weak duality over its box ``X`` with only the coupling
rows (``t ≥ ±Δu``, step limits) dualised at OSQP's multipliers ``y``, and the convex inner minimum
bounded below by its linearisation at OSQP's point ``x̂`` clipped into ``X``:

    min_X L(·, y) ≥ L(x̂, y) + Σ_i min(g_i (lo_i − x̂_i), g_i (hi_i − x̂_i)),    g = ∇ₓL(x̂, y),

valid for *any* ``y`` (signs fixed where a row is one-sided) and any ``x̂ ∈ X``, and tight at the
relaxation's optimum. Before each relaxation the node's box is reduced to the levels that still
extend to a whole sequence (:func:`mpcq.solvers.sphere.level_domains`, exact on the step limits'
chains), which also proves infeasibility combinatorially.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from mpcq.core.horizon import HorizonModel, difference_matrix, general_condensed
from mpcq.solvers.base import Deadline, RawSolution, Solver, channel_bounds
from mpcq.solvers.sphere import level_domains
from mpcq.solvers.status import INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = ["OsqpBranchAndBound"]

#: Relative margin by which a node's dual bound must exceed the incumbent to be pruned.
PRUNE_MARGIN = 1e-12
#: A relaxed value this close to an integer counts as integral for branching.
INTEGRALITY_TOL = 1e-6


class OsqpBranchAndBound(Solver):
    """Depth-first branch and bound with OSQP relaxations and rigorous dual bounds."""

    name = "osqp-bnb"
    general = True

    def __init__(self, model: HorizonModel, **osqp_settings: float) -> None:
        import osqp

        # the general search's bound needs no inverse of the Hessian; the paper's keeps its need
        self.needs_definite_hessian = model.scenario.standard
        super().__init__(model)
        settings = dict(
            eps_abs=1e-7,
            eps_rel=1e-7,
            max_iter=4000,
            polishing=False,
            verbose=False,
            warm_starting=True,
        )
        settings.update(osqp_settings)
        self._settings = settings
        self._general: _GeneralRelaxation | None = None
        if not model.scenario.standard:
            return
        self._G = model.hessian
        self._chol = scipy.linalg.cho_factor(self._G)
        size = self._G.shape[0]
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

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        """Depth-first branch and bound on the general class; see the module docstring."""
        model = self.model
        N, m = model.N, model.m
        if self._general is None:
            self._general = _GeneralRelaxation(model, self._settings)
        rel = self._general
        _, f, c = general_condensed(model, inst)
        rel.start(f, inst.u_prev)
        grid = rel.grid
        best, best_u = np.inf, np.zeros(N * m)
        if warm_start is not None:
            cand = np.asarray(warm_start, float).ravel()
            if (value := rel.objective(cand)) < best:
                best, best_u = value, cand
        nodes = 0
        stack = [(None, None, None, None)]
        while stack:
            if deadline.expired():
                status = TIME_LIMIT
                break
            lo, hi, x0, y0 = stack.pop()
            nodes += 1
            domain = level_domains(model, inst.u_prev, masks, lo, hi).reshape(N * m, -1)
            if not domain.any(axis=1).all():  # no sequence in this box meets the constraints
                continue
            lo = grid[np.argmax(domain, axis=1)].astype(float)
            hi = grid[len(grid) - 1 - np.argmax(domain[:, ::-1], axis=1)].astype(float)
            if np.array_equal(lo, hi):  # a leaf: one sequence
                if (value := rel.objective(lo)) < best:
                    best, best_u = value, lo
                continue
            x, y, bound = rel.relax(lo, hi, x0, y0)
            if bound - PRUNE_MARGIN * (1.0 + abs(best + c)) >= best:
                continue
            rounded = rel.round(x[: N * m], domain, inst.u_prev)
            if (value := rel.objective(rounded)) < best:
                best, best_u = value, rounded
            stack.extend(_level_children(lo, hi, domain, grid, x[: N * m], x, y))
        else:
            status = OPTIMAL if np.isfinite(best) else INFEASIBLE
        return RawSolution(u=self._as_pattern(best_u), status=status, nodes=nodes)


def _level_children(lo, hi, domain, grid, u, x, y) -> list:
    """Child boxes of a node, branching on the variable farthest from its nearest admissible
    level; the child holding the relaxed value comes last (it is popped first)."""
    gap = np.where(domain, np.abs(u[:, None] - grid[None, :]), np.inf)
    nearest = np.argmin(gap, axis=1)
    dist = np.where(lo < hi, gap[np.arange(len(u)), nearest], -1.0)
    var = int(np.argmax(dist))
    if dist[var] <= INTEGRALITY_TOL:  # relaxation (nearly) integral: split off its level exactly
        var = int(np.flatnonzero(lo < hi)[0])
        near = float(grid[nearest[var]])
        pieces = [(lo[var], near - 1), (near + 1, hi[var]), (near, near)]
    else:
        split = float(np.floor(u[var]))
        pieces = [(lo[var], split), (split + 1, hi[var])]
        if u[var] - split < 0.5:  # the relaxed value is nearer the lower part: visit it first
            pieces.reverse()
    out = []
    for a, b in pieces:
        if a > b:
            continue
        child_lo, child_hi = lo.copy(), hi.copy()
        child_lo[var], child_hi[var] = a, b
        out.append((child_lo, child_hi, x, y))
    return out


class _GeneralRelaxation:
    """The general class's continuous relaxation on OSQP, set up once per horizon model.

    Variables ``x = [U, t]`` (``t`` only with ``s1``), objective ``UᵀGU + 2fᵀU + s1ᵀt`` (``J``
    without its constant), rows: the box on ``U``, ``Δu − t ≤ 0``, ``Δu + t ≥ 0`` and ``0 ≤ t ≤
    t_max``, and ``|Δu| ≤ max_step``, where ``Δu = DU − (u_prev, 0, …)``.
    """

    def __init__(self, model: HorizonModel, settings: dict) -> None:
        import osqp

        sc = model.scenario
        N, m = model.N, model.m
        size = N * m
        self.model = model
        self.size = size
        allowed, low = model.scenario.level_table
        self.grid = low + np.arange(allowed.shape[1])
        self.G = model.general_hessian
        self.s1 = None if sc.S1 is None else np.tile(np.asarray(sc.S1, float), N)
        self.step = None if sc.max_step is None else np.tile(np.asarray(sc.max_step, float), N)
        nt = 0 if self.s1 is None else size
        self.nx = size + nt
        D = sp.csr_matrix(difference_matrix(N, m))
        self.D = D
        eye_u = sp.identity(size, format="csr")
        zero_ut = sp.csr_matrix((size, nt))
        blocks = [sp.hstack([eye_u, zero_ut])]  # the box on U (part of X, not dualised)
        coupling = []
        if self.s1 is not None:
            eye_t = sp.identity(nt, format="csr")
            coupling += [sp.hstack([D, -eye_t]), sp.hstack([D, eye_t])]
            blocks.append(sp.hstack([sp.csr_matrix((nt, size)), eye_t]))  # the box on t (in X)
            spans = [max(lv) - min(lv) for lv in sc.levels]
            self.t_max = np.tile(np.minimum(spans, sc.max_step) if self.step is not None else spans, N)
        if self.step is not None:
            coupling.append(sp.hstack([D, zero_ut]))
        self.n_box = size + nt
        self.A_dual = sp.vstack(coupling, format="csr") if coupling else sp.csr_matrix((0, self.nx))
        A = sp.vstack([*blocks, self.A_dual], format="csc")
        P = sp.block_diag([2.0 * self.G, sp.csr_matrix((nt, nt))], format="csc")
        self.P = P.tocsr()
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=sp.triu(P, format="csc"),
            q=np.zeros(self.nx),
            A=A,
            l=np.full(A.shape[0], -np.inf),
            u=np.full(A.shape[0], np.inf),
            **settings,
        )

    def start(self, f: np.ndarray, u_prev: np.ndarray) -> None:
        """Set one solve's data: the linear term and the rows' sides that carry ``u_prev``."""
        m, size = self.model.m, self.size
        self.f = f
        self.first = np.zeros(size)
        self.first[:m] = u_prev
        self.u_prev = u_prev.astype(float)
        lows, highs = [], []
        if self.s1 is not None:
            lows += [np.full(size, -np.inf), self.first]
            highs += [self.first, np.full(size, np.inf)]
        if self.step is not None:
            lows.append(self.first - self.step)
            highs.append(self.first + self.step)
        self.dual_lo = np.concatenate(lows) if lows else np.zeros(0)
        self.dual_hi = np.concatenate(highs) if highs else np.zeros(0)
        self.q = np.concatenate([2.0 * f, self.s1]) if self.s1 is not None else 2.0 * f
        self._osqp.update(q=self.q)

    def objective(self, U: np.ndarray) -> float:
        """``J(U)`` without its constant; ``inf`` where a step limit is broken."""
        delta = self.D @ U - self.first
        if self.step is not None and np.any(np.abs(delta) > self.step):
            return np.inf
        value = float(U @ self.G @ U + 2.0 * self.f @ U)
        if self.s1 is not None:
            value += float(self.s1 @ np.abs(delta))
        return value

    def relax(self, lo, hi, x0, y0) -> tuple[np.ndarray, np.ndarray, float]:
        """Solve the node's relaxation; its point, multipliers and certified lower bound."""
        box_lo, box_hi = lo, hi
        if self.s1 is not None:
            box_lo = np.concatenate([lo, np.zeros(self.size)])
            box_hi = np.concatenate([hi, self.t_max])
        self._osqp.update(l=np.concatenate([box_lo, self.dual_lo]), u=np.concatenate([box_hi, self.dual_hi]))
        if x0 is not None:
            self._osqp.warm_start(x=x0, y=y0)
        res = self._osqp.solve(raise_error=False)
        x = np.clip(np.nan_to_num(res.x), box_lo, box_hi)
        y = np.nan_to_num(np.asarray(res.y)[self.n_box :])
        y = np.where(np.isfinite(self.dual_hi), y, np.minimum(y, 0.0))  # a row with no upper side
        y = np.where(np.isfinite(self.dual_lo), y, np.maximum(y, 0.0))  # ... or no lower side
        grad = self.P @ x + self.q + self.A_dual.T @ y
        value = 0.5 * float(x @ (self.P @ x)) + float(self.q @ x) + float(y @ (self.A_dual @ x))
        value += float(np.sum(np.minimum(grad * (box_lo - x), grad * (box_hi - x))))
        plus, minus = np.maximum(y, 0.0), np.maximum(-y, 0.0)
        value -= float(plus[plus > 0] @ self.dual_hi[plus > 0] - minus[minus > 0] @ self.dual_lo[minus > 0])
        return x, np.asarray(res.y), value

    def round(self, u: np.ndarray, domain: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """A sequence near ``u`` in the domains: step by step, each channel's nearest level that the
        previous step can reach (the domains guarantee one exists)."""
        m, grid = self.model.m, self.grid
        out = np.zeros(self.size)
        prev = u_prev.astype(float)
        for j in range(self.model.N):
            rows = slice(j * m, (j + 1) * m)
            ok = domain[rows]
            if self.step is not None:
                ok = ok & (np.abs(grid[None, :] - prev[:, None]) <= self.step[rows, None])
            gap = np.where(ok, np.abs(u[rows, None] - grid[None, :]), np.inf)
            out[rows] = grid[np.argmin(gap, axis=1)]
            prev = out[rows]
        return out
