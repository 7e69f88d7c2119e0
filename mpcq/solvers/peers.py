"""Optional peers for benchmarks (extra ``bench``): Gurobi and DAQP, each through its own API with
the model built once and only the data changed per solve.

* ``gurobi``: the condensed MIQP ``min UᵀGU + 2fᵀU``, ``U`` integer in ``[-1, 1]``, gap limits 0,
  one thread. The pip package's restricted licence runs offline for models of this size.
* ``daqp``: DAQP's branch and bound with ternary ``U = p − q`` as two binaries and ``p + q ≤ 1``. It
  cannot be interrupted, so a solve that ran past the time limit is reported ``time_limit``. Its
  QP solver needs a positive definite Hessian, so ``λ(x² − x)`` (zero on binaries) is added to the
  objective, which leaves every integer point's cost unchanged.
"""

from __future__ import annotations

import numpy as np

from mpcq.errors import MpcqInputError
from mpcq.horizon import HorizonModel
from mpcq.solvers.base import ERROR, OPTIMAL, TIME_LIMIT, Deadline, RawSolution, Solver, channel_bounds


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MpcqInputError(
            f"solver needs the optional package '{module}': pip install -e '.[bench]'"
        ) from None


class GurobiMIQP(Solver):
    """Gurobi on the condensed MIQP, model reused across solves (the general class too)."""

    name = "gurobi"
    general = True

    def __init__(self, model: HorizonModel, **params: float) -> None:
        gp = _require("gurobipy")
        super().__init__(model)
        self._env = gp.Env(empty=True)
        self._env.setParam("OutputFlag", 0)
        self._env.start()
        self._m = gp.Model(env=self._env)
        for key, value in {"Threads": 1, "MIPGap": 0.0, "MIPGapAbs": 0.0, **params}.items():
            self._m.setParam(key, value)
        self._grb = gp.GRB
        if model.scenario.standard:
            size = model.hessian.shape[0]
            self._u = self._m.addMVar(size, lb=-1.0, ub=1.0, vtype=gp.GRB.INTEGER)
            self._m.setObjective(self._u @ model.hessian @ self._u)
        else:
            self._build_general()
        self._m.update()

    def _build_general(self) -> None:
        """``min UᵀGU + 2fᵀU + s1ᵀt``: each channel's nonzero levels as binaries (at most one on,
        ``u`` their weighted sum), ``t ≥ ±Δu`` and the step limits as rows whose right-hand sides
        carry ``u_prev``; only the data change per solve."""
        import scipy.sparse as sp

        from mpcq.horizon import difference_matrix
        from mpcq.solvers.general import one_hot

        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        size = N * m
        values, exists = one_hot(sc.levels)
        width = values.shape[1]
        low = np.tile([min(lv) for lv in sc.levels], N).astype(float)
        high = np.tile([max(lv) for lv in sc.levels], N).astype(float)
        self._u = self._m.addMVar(size, lb=low, ub=high)
        self._b = self._m.addMVar(size * width, vtype=self._grb.BINARY)
        link = sp.csr_matrix(
            (np.tile(values, (N, 1)).ravel(), (np.repeat(np.arange(size), width), np.arange(size * width))),
            shape=(size, size * width),
        )
        pick = sp.csr_matrix(
            (np.ones(size * width), (np.repeat(np.arange(size), width), np.arange(size * width))),
            shape=(size, size * width),
        )
        self._m.addConstr(self._u - link @ self._b == 0)
        self._m.addConstr(pick @ self._b <= 1)
        D = sp.csr_matrix(difference_matrix(N, m))
        self._rows = {}
        objective = self._u @ model.general_hessian @ self._u
        if sc.S1 is not None:
            t = self._m.addMVar(size, lb=0.0)
            self._rows["t_plus"] = self._m.addConstr(t - D @ self._u >= np.zeros(size))
            self._rows["t_minus"] = self._m.addConstr(t + D @ self._u >= np.zeros(size))
            objective = objective + np.tile(sc.S1, N) @ t
        if sc.max_step is not None:
            self._rows["step_up"] = self._m.addConstr(D @ self._u <= np.zeros(size))
            self._rows["step_down"] = self._m.addConstr(-(D @ self._u) <= np.zeros(size))
        self._m.setObjective(objective)
        self._exists = np.tile(exists, (N, 1)).ravel()
        self._bounds = (low, high)

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        from mpcq.horizon import general_condensed
        from mpcq.solvers.general import INFEASIBLE

        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        _, f, _ = general_condensed(model, inst)
        self._u.Obj = 2.0 * f
        available = (np.ones((N, m), bool) if masks is None else masks).ravel()
        low, high = self._bounds
        self._u.LB = np.where(available, low, 0.0)
        self._u.UB = np.where(available, high, 0.0)
        width = len(self._exists) // (N * m)
        self._b.UB = (self._exists & np.repeat(available, width)).astype(float)
        first = np.zeros(N * m)
        first[:m] = inst.u_prev
        if "t_plus" in self._rows:  # t - D u >= -E u_prev, t + D u >= E u_prev
            self._rows["t_plus"].RHS = -first
            self._rows["t_minus"].RHS = first
        if "step_up" in self._rows:  # -ms <= D u - E u_prev <= ms
            step = np.tile(sc.max_step, N).astype(float)
            self._rows["step_up"].RHS = step + first
            self._rows["step_down"].RHS = step - first
        remaining = deadline.remaining()
        self._m.Params.TimeLimit = 1e100 if remaining is None else max(remaining, 1e-3)
        self._m.optimize()
        grb = self._grb
        if self._m.Status in (grb.INFEASIBLE, grb.INF_OR_UNBD):
            return RawSolution(u=np.zeros((N, m), dtype=np.int8), status=INFEASIBLE)
        status = {grb.OPTIMAL: OPTIMAL, grb.TIME_LIMIT: TIME_LIMIT}.get(self._m.Status, ERROR)
        if self._m.SolCount == 0:
            return RawSolution(u=np.zeros((N, m), dtype=np.int8), status=status)
        u = np.rint(self._u.X).reshape(N, m).astype(np.int8)
        return RawSolution(u=u, status=status, nodes=int(self._m.NodeCount))

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        bounds = channel_bounds(model, masks).ravel()
        f, _ = model.linear_term(x_qs, x_ref)
        self._u.Obj = 2.0 * f
        self._u.LB = -bounds
        self._u.UB = bounds
        remaining = deadline.remaining()
        self._m.Params.TimeLimit = 1e100 if remaining is None else max(remaining, 1e-3)
        self._m.optimize()
        status = {self._grb.OPTIMAL: OPTIMAL, self._grb.TIME_LIMIT: TIME_LIMIT}.get(self._m.Status, ERROR)
        if self._m.SolCount == 0:
            return RawSolution(u=np.zeros((model.N, model.m), dtype=np.int8), status=status)
        u = np.rint(self._u.X).reshape(model.N, model.m).astype(np.int8)
        return RawSolution(u=u, status=status, nodes=int(self._m.NodeCount))


class DaqpBranchAndBound(Solver):
    """DAQP's mixed-integer QP (branch and bound over binary constraints)."""

    name = "daqp"
    needs_definite_R = True
    #: weight of the exact-on-binaries regulariser λ(x² − x)
    REGULARISER = 1e-2

    def __init__(self, model: HorizonModel, **settings: float) -> None:
        self._daqp = _require("daqp")
        super().__init__(model)
        G = model.hessian
        size = G.shape[0]
        lam = self.REGULARISER * float(np.max(np.diag(G)))
        self._lam = lam
        eye = np.eye(size)
        self._H = 2.0 * np.block([[G + lam * eye, -G], [-G, G + lam * eye]])
        self._A = np.hstack([eye, eye])  # p + q <= 1
        self._size = size
        self._sense = np.concatenate([np.full(2 * size, 16), np.zeros(size)]).astype(np.int32)
        self._settings = settings

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        size = self._size
        bounds = channel_bounds(model, masks).ravel()
        f, _ = model.linear_term(x_qs, x_ref)
        lin = np.concatenate([2.0 * f, -2.0 * f]) - self._lam
        upper = np.concatenate([bounds, bounds, np.ones(size)])
        lower = np.concatenate([np.zeros(2 * size), np.full(size, -1e30)])
        x, _, flag, _ = self._daqp.solve(self._H, lin, self._A, upper, lower, self._sense, **self._settings)
        status = OPTIMAL if flag == 1 else ERROR
        if status == OPTIMAL and deadline.expired():  # DAQP cannot be stopped: say it ran over
            status = TIME_LIMIT
        u = np.rint(x[:size] - x[size:]).reshape(model.N, model.m).astype(np.int8)
        return RawSolution(u=u, status=status)
