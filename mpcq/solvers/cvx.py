"""The MPC as a mixed-integer program in cvxpy, built once and re-solved with new parameter values.

* ``scip``: the MIQP of eq. 6, ternary integer ``u``, on SCIP.
* ``highs``: an exact MILP of the same problem on HiGHS (which solves MILPs and continuous QPs
  but not MIQPs): ``u = p − q`` with binaries ``p, q`` and ``p + q ≤ 1``, and every product of two
  binaries in ``UᵀGU`` replaced by a variable ``z`` tied to it by the one-sided McCormick
  inequalities its objective sign needs (``z ≥ x + y − 1`` when its coefficient is positive,
  ``z ≤ x, z ≤ y`` when negative), which are exact for binaries. The general class (docs/design.md §2)
  the same way over one binary per nonzero level (at most one on per channel and step), with
  ``s1ᵀ|Δu|`` through ``t ≥ ±Δu`` (exact at the optimum since ``s1 ≥ 0``) and the step limits as
  rows on ``Δu``.

Both models take ``x_qs``, ``x_ref`` and the channel bounds as cvxpy ``Parameter`` s (DPP), so only
the first solve pays for canonicalisation. The constant part of ``J`` is left out of the models;
:class:`mpcq.MPC` recomputes ``J`` from the returned ``u`` so every solver's cost compares directly.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from mpcq.common.io import native_output_silenced
from mpcq.core.horizon import HorizonModel, difference_matrix, general_condensed
from mpcq.solvers.base import Deadline, RawSolution, Solver, channel_bounds
from mpcq.solvers.encoding import one_hot
from mpcq.solvers.status import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = [
    "NO_LIMIT",
    "HighsMILP",
    "ScipMIQP",
]

#: Time limit handed to the solver when the caller gives none (seconds).
NO_LIMIT = 1e7


def _psd_sqrt(mat: np.ndarray) -> np.ndarray:
    """``L`` with ``LᵀL = mat`` for a symmetric semidefinite ``mat``."""
    vals, vecs = np.linalg.eigh(mat)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))).T


def _rounded(values: np.ndarray | None, shape: tuple[int, int], bounds: np.ndarray) -> np.ndarray:
    if values is None:
        return np.zeros(shape, dtype=np.int8)
    u = np.rint(np.asarray(values, dtype=float).reshape(shape))
    return np.clip(u, -bounds, bounds).astype(np.int8)


def _binary_quadratic(quadratic: np.ndarray, group: np.ndarray, b) -> tuple:
    """``bᵀ quadratic b`` over binaries ``b`` as a linear objective and its constraints.

    ``b_a² = b_a`` puts the diagonal in the linear part; binaries of the same ``group`` are never
    both on, so their products are dropped; every other product with a nonzero coefficient becomes
    a variable ``z ≥ 0`` with the one-sided McCormick inequality its coefficient's sign needs
    (``z ≥ x + y − 1`` for a positive one, ``z ≤ x, z ≤ y`` for a negative one), exact at the
    optimum for binaries.
    """
    import cvxpy as cp

    size = quadratic.shape[0]
    scale = float(np.max(np.abs(quadratic))) if size else 0.0
    first, second = np.triu_indices(size, k=1)
    coef = 2.0 * quadratic[first, second]
    keep = (np.abs(coef) > 2e-14 * scale) & (group[first] != group[second])
    first, second, coef = first[keep], second[keep], coef[keep]
    objective = np.diag(quadratic) @ b
    constraints = []
    for positive in (True, False):
        pick = coef > 0 if positive else coef < 0
        count = int(pick.sum())
        if count == 0:
            continue
        rows = np.arange(count)
        sel_x = sp.csr_matrix((np.ones(count), (rows, first[pick])), shape=(count, size))
        sel_y = sp.csr_matrix((np.ones(count), (rows, second[pick])), shape=(count, size))
        z = cp.Variable(count, nonneg=True)
        objective = objective + coef[pick] @ z
        if positive:
            constraints.append(z >= sel_x @ b + sel_y @ b - 1)
        else:
            constraints += [z <= sel_x @ b, z <= sel_y @ b]
    return objective, constraints


class ScipMIQP(Solver):
    """The MIQP of eq. 6 in cvxpy on SCIP (and of the general class, docs/design.md §2, with a model
    passed to the solve, §7: then the states are variables tied by each stage's dynamics, whose
    ``Ad``, ``Bd`` are parameters)."""

    name = "scip"
    general = True
    moving_model = True

    def __init__(self, model: HorizonModel, **scip_params: float) -> None:
        super().__init__(model)
        self._params = {"limits/gap": 0.0, "limits/absgap": 0.0, **scip_params}
        self._general: dict[bool, tuple] = {}
        if model.scenario.standard:
            self._build_standard()

    def _build_standard(self) -> None:
        import cvxpy as cp

        model = self.model
        sc = model.scenario
        N, n, m = model.N, model.n, model.m
        self._u = cp.Variable((N, m), integer=True)
        self._xi0 = cp.Parameter(n)
        self._rho0 = cp.Parameter(n)
        self._ub = cp.Parameter((N, m), nonneg=True)
        sqrt_q, sqrt_p, sqrt_r = _psd_sqrt(sc.Q), _psd_sqrt(sc.P), _psd_sqrt(sc.R)
        terms = []
        xi = self._xi0
        for j in range(N):
            if j > 0:  # j = 0's state term is a constant, added back by MPC.solve
                terms.append(cp.sum_squares(sqrt_q @ (xi - model.phi_powers[j] @ self._rho0)))
            terms.append(cp.sum_squares(sqrt_r @ self._u[j]))
            xi = sc.Ad @ xi + sc.Bd @ self._u[j]
        terms.append(cp.sum_squares(sqrt_p @ (xi - model.phi_powers[N] @ self._rho0)))
        self._problem = cp.Problem(cp.Minimize(cp.sum(terms)), [self._u <= self._ub, self._u >= -self._ub])

    def _build_general(self, moving: bool) -> tuple:
        """The general MIQP: each channel's nonzero levels as binaries (at most one on), the
        1-norm switching term through ``t ≥ ±Δu``, the step limits as linear constraints; with
        ``moving``, state variables and each stage's ``Ad``, ``Bd`` as parameters (a product of two
        parameters would leave DPP)."""
        import cvxpy as cp

        model = self.model
        sc = model.scenario
        N, n, m, p = model.N, model.n, model.m, sc.p
        values, exists = one_hot(sc.levels)
        width = values.shape[1]
        b = cp.Variable((N * m, width), boolean=True)
        params = {
            "x": cp.Parameter(n),
            "affine": cp.Parameter((N, n)),
            "reference": cp.Parameter((N + 1, p)),
            "u_prev": cp.Parameter(m),
            "ub": cp.Parameter((N * m, width), nonneg=True),
        }
        if moving:
            params |= {f"Ad{j}": cp.Parameter((n, n)) for j in range(N)}
            params |= {f"Bd{j}": cp.Parameter((n, m)) for j in range(N)}
            states = cp.Variable((N + 1, n))
        values, exists = np.tile(values, (N, 1)), np.tile(exists, (N, 1))  # one row per (step, channel)
        flat = cp.sum(cp.multiply(values, b), axis=1)
        U = [flat[j * m : (j + 1) * m] for j in range(N)]
        sqrt_q, sqrt_p, sqrt_r = _psd_sqrt(sc.Q), _psd_sqrt(sc.P), _psd_sqrt(sc.R)
        sqrt_s = None if sc.S is None else _psd_sqrt(sc.S)
        C = sc.Cmat
        terms, constraints = [], [b <= params["ub"], cp.sum(b, axis=1) <= 1]
        x = params["x"]
        if moving:
            constraints.append(states[0] == x)
            x = states[0]
        for j in range(N):
            if j > 0:  # j = 0's state term is a constant, added back by MPC.solve
                terms.append(cp.sum_squares(sqrt_q @ (C @ x - params["reference"][j])))
            terms.append(cp.sum_squares(sqrt_r @ U[j]))
            delta = U[j] - (params["u_prev"] if j == 0 else U[j - 1])
            if sc.S is not None:
                terms.append(cp.sum_squares(sqrt_s @ delta))
            if sc.S1 is not None:
                t = cp.Variable(m, nonneg=True)
                constraints += [t >= delta, t >= -delta]
                terms.append(sc.S1 @ t)
            if sc.max_step is not None:
                constraints += [delta <= sc.max_step, -delta <= sc.max_step]
            if moving:
                step = params[f"Ad{j}"] @ x + params[f"Bd{j}"] @ U[j] + params["affine"][j]
                constraints.append(states[j + 1] == step)
                x = states[j + 1]
            else:
                x = sc.Ad @ x + sc.Bd @ U[j] + params["affine"][j]
        terms.append(cp.sum_squares(sqrt_p @ (C @ x - params["reference"][N])))
        problem = cp.Problem(cp.Minimize(cp.sum(terms)), constraints)
        return problem, b, params, values, exists

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        import cvxpy as cp

        model = self.model
        N, m = model.N, model.m
        if inst.moving not in self._general:
            self._general[inst.moving] = self._build_general(inst.moving)
        problem, b, params, values, exists = self._general[inst.moving]
        available = np.ones((N, m), bool) if masks is None else masks
        if inst.moving:
            for j in range(N):
                params[f"Ad{j}"].value = inst.stage_Ad(j, model.scenario)
                params[f"Bd{j}"].value = inst.stage_Bd(j, model.scenario)
        params["x"].value = inst.x
        params["affine"].value = inst.affine
        params["reference"].value = inst.reference
        params["u_prev"].value = inst.u_prev.astype(float)
        params["ub"].value = (available.reshape(-1, 1) & exists).astype(float)
        remaining = deadline.remaining()
        options = {**self._params, "limits/time": NO_LIMIT if remaining is None else remaining}
        zero = np.zeros((N, m), dtype=np.int8)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=cp.SCIP, warm_start=False, scip_params=options)
        except cp.SolverError:
            return RawSolution(u=zero, status=TIME_LIMIT if deadline.expired() else ERROR)
        raw = problem.solver_stats.extra_stats.get("scip_status", "") if problem.solver_stats else ""
        if problem.status in ("infeasible", "infeasible_inaccurate") or raw == "infeasible":
            return RawSolution(u=zero, status=INFEASIBLE)
        status = {"optimal": OPTIMAL, "timelimit": TIME_LIMIT}.get(raw, ERROR)
        if b.value is None:
            return RawSolution(u=zero, status=status if status != OPTIMAL else ERROR)
        u = np.rint((np.rint(b.value) * values).sum(axis=1)).reshape(N, m)
        return RawSolution(u=u.astype(np.int8), status=status)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        import cvxpy as cp

        bounds = channel_bounds(self.model, masks)
        self._xi0.value, self._rho0.value, self._ub.value = x_qs, x_ref, bounds
        remaining = deadline.remaining()
        params = {**self._params, "limits/time": NO_LIMIT if remaining is None else remaining}
        try:
            with warnings.catch_warnings():  # the status below says what cvxpy's warning would
                warnings.simplefilter("ignore", UserWarning)
                self._problem.solve(solver=cp.SCIP, warm_start=False, scip_params=params)
        except cp.SolverError:  # cvxpy raises when the solver stopped with no solution at all
            status = TIME_LIMIT if deadline.expired() else ERROR
            return RawSolution(u=np.zeros(bounds.shape, dtype=np.int8), status=status)
        raw = self._problem.solver_stats.extra_stats.get("scip_status", "")
        status = {"optimal": OPTIMAL, "timelimit": TIME_LIMIT}.get(raw, ERROR)
        return RawSolution(u=_rounded(self._u.value, bounds.shape, bounds), status=status)


class HighsMILP(Solver):
    """The same problem as an exact MILP in cvxpy on HiGHS (and the general class, docs/design.md §2)."""

    name = "highs"
    general = True

    def __init__(self, model: HorizonModel, **highs_options: float) -> None:
        import cvxpy as cp

        super().__init__(model)
        self._options = {"mip_rel_gap": 0.0, "mip_abs_gap": 0.0, "output_flag": False, **highs_options}
        self._general = None
        if not model.scenario.standard:
            return
        G = model.hessian
        size = G.shape[0]
        # binaries b = [p; q], u = p - q; u_a^2 = p_a + q_a because p_a q_a = 0
        self._b = cp.Variable(2 * size, boolean=True)
        self._f = cp.Parameter(size)
        self._ub = cp.Parameter(size, nonneg=True)
        quadratic = np.block([[G, -G], [-G, G]])
        group = np.tile(np.arange(size), 2)  # p_a and q_a are never both on
        p, q = self._b[:size], self._b[size:]
        objective, constraints = _binary_quadratic(quadratic, group, self._b)
        objective = objective + 2 * self._f @ (p - q)
        constraints += [p + q <= 1, p <= self._ub, q <= self._ub]
        self._problem = cp.Problem(cp.Minimize(objective), constraints)

    def _build_general(self) -> None:
        """The general MILP: ``u = V b`` over one binary per nonzero level, ``bᵀVᵀGVb`` linearised
        as in the paper's model (levels of one channel and step are never both on), ``t ≥ ±Δu``
        for the 1-norm term and the step limits as rows; ``f``, ``u_prev`` and the mask bounds are
        parameters."""
        import cvxpy as cp

        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        size = N * m
        values, exists = one_hot(sc.levels)
        values, exists = np.tile(values, (N, 1)), np.tile(exists, (N, 1))  # one row per (step, channel)
        keep = exists.ravel()  # padding levels get no binary
        owner = np.repeat(np.arange(size), values.shape[1])[keep]
        link = sp.csr_matrix((values.ravel()[keep], (owner, np.arange(keep.sum()))), shape=(size, keep.sum()))
        b = cp.Variable(int(keep.sum()), boolean=True)
        params = {
            "f": cp.Parameter(size),
            "first": cp.Parameter(size),  # u_prev in the first block, 0 after it
            "ub": cp.Parameter(int(keep.sum()), nonneg=True),
        }
        dense = link.toarray()
        objective, constraints = _binary_quadratic(dense.T @ model.general_hessian @ dense, owner, b)
        U = link @ b
        objective = objective + 2 * params["f"] @ U
        pick = sp.csr_matrix((np.ones(len(owner)), (owner, np.arange(len(owner)))), shape=(size, len(owner)))
        constraints += [pick @ b <= 1, b <= params["ub"]]
        delta = sp.csr_matrix(difference_matrix(N, m)) @ U - params["first"]
        if sc.S1 is not None:
            t = cp.Variable(size, nonneg=True)
            constraints += [t >= delta, t >= -delta]
            objective = objective + np.tile(sc.S1, N) @ t
        if sc.max_step is not None:
            step = np.tile(sc.max_step, N).astype(float)
            constraints += [delta <= step, -delta <= step]
        self._general = (cp.Problem(cp.Minimize(objective), constraints), b, params, dense, owner)

    def _run(self, problem, deadline: Deadline) -> str | None:
        """Solve ``problem`` cold on HiGHS; the status, or ``None`` when it stopped with no solution."""
        import cvxpy as cp

        remaining = deadline.remaining()
        options = {**self._options, "time_limit": NO_LIMIT if remaining is None else remaining}
        try:
            with native_output_silenced(), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                # with cvxpy's default warm start (the previous solution handed to HiGHS), HiGHS
                # returned a non-optimal point as optimal after a mask change: start cold.
                problem.solve(solver=cp.HIGHS, warm_start=False, **options)
        except cp.SolverError:  # cvxpy raises when the solver stopped with no solution at all
            return None
        return problem.status

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        N, m = model.N, model.m
        if self._general is None:
            self._build_general()
        problem, b, params, dense, owner = self._general
        _, f, _ = general_condensed(model, inst)
        available = np.ones(N * m, bool) if masks is None else masks.ravel()
        first = np.zeros(N * m)
        first[:m] = inst.u_prev
        params["f"].value, params["first"].value = f, first
        params["ub"].value = available[owner].astype(float)
        zero = np.zeros((N, m), dtype=np.int8)
        raw = self._run(problem, deadline)
        if raw is None:
            return RawSolution(u=zero, status=TIME_LIMIT if deadline.expired() else ERROR)
        if raw in ("infeasible", "infeasible_inaccurate"):
            return RawSolution(u=zero, status=INFEASIBLE)
        status = {"optimal": OPTIMAL, "user_limit": TIME_LIMIT}.get(raw, ERROR)
        if b.value is None:
            return RawSolution(u=zero, status=status if status != OPTIMAL else ERROR)
        u = np.rint(dense @ np.rint(b.value)).reshape(N, m)
        return RawSolution(u=u.astype(np.int8), status=status)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        bounds = channel_bounds(model, masks)
        f, _ = model.linear_term(x_qs, x_ref)
        self._f.value, self._ub.value = f, bounds.ravel()
        raw = self._run(self._problem, deadline)
        if raw is None:
            status = TIME_LIMIT if deadline.expired() else ERROR
            return RawSolution(u=np.zeros(bounds.shape, dtype=np.int8), status=status)
        status = {"optimal": OPTIMAL, "user_limit": TIME_LIMIT}.get(raw, ERROR)
        values = self._b.value
        u = None if values is None else values[: f.size] - values[f.size :]
        return RawSolution(u=_rounded(u, bounds.shape, bounds), status=status)
