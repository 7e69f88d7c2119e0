"""Optional peers for benchmarks (extra ``bench``): Gurobi and DAQP, each through its own API with
the model built once and only the data changed per solve.

* ``gurobi``: the condensed MIQP ``min UᵀGU + 2fᵀU``, ``U`` integer in ``[-1, 1]``, gap limits 0,
  one thread. The pip package's restricted licence runs offline for models of this size.
* ``daqp``: DAQP's branch and bound with ternary ``U = p − q`` as two binaries and ``p + q ≤ 1``. It
  cannot be interrupted, so a solve that ran past the time limit is reported ``time_limit``. Its
  QP solver needs a positive definite Hessian, so ``λ(x² − x)`` (zero on binaries) is added to the
  objective, which leaves every integer point's cost unchanged. The general class (docs/design.md §2):
  one binary per nonzero level (at most one on per channel and step), ``s1ᵀ|Δu|`` written exactly
  as a quadratic in those binaries (on one-hot binaries ``|u_j − u_{j−1}|`` is the sum of its
  values over the pairs of levels that are on), the step limits as rows on ``Δu``, and ``λ`` large
  enough to make the Hessian definite whatever ``R`` and ``S`` are; DAQP's own time limit is set.
"""

from __future__ import annotations

import importlib

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel, difference_matrix, general_condensed
from mpcq.solvers.base import Deadline, RawSolution, Solver, channel_bounds
from mpcq.solvers.encoding import one_hot
from mpcq.solvers.status import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT

__all__ = [
    "DaqpBranchAndBound",
    "GurobiMIQP",
]


def _require(module: str):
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
    general = True
    #: weight of the exact-on-binaries regulariser λ(x² − x)
    REGULARISER = 1e-2
    #: DAQP's exit flag when its time limit stopped the branch and bound
    TIME_LIMIT_FLAG = 5

    def __init__(self, model: HorizonModel, **settings: float) -> None:
        self._daqp = _require("daqp")
        # the general model's regulariser makes any semidefinite Hessian definite; the paper's
        # model keeps its requirement
        self.needs_definite_hessian = model.scenario.standard
        super().__init__(model)
        self._settings = settings
        self._general = None
        if not model.scenario.standard:
            return
        G = model.hessian
        size = G.shape[0]
        lam = self.REGULARISER * float(np.max(np.diag(G)))
        self._lam = lam
        eye = np.eye(size)
        self._H = 2.0 * np.block([[G + lam * eye, -G], [-G, G + lam * eye]])
        self._A = np.hstack([eye, eye])  # p + q <= 1
        self._size = size
        self._sense = np.concatenate([np.full(2 * size, 16), np.zeros(size)]).astype(np.int32)

    def _build_general(self) -> None:
        """``min ½bᵀHb + f_bᵀb`` over one binary per nonzero level with ``u = V b``: ``bᵀ(VᵀGV)b``
        plus the 1-norm switching term as pairwise terms, rows ``Σ b ≤ 1`` per channel and step and
        the step limits on ``Δu = DVb − u_prev``."""
        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        size = N * m
        values, exists = one_hot(sc.levels)
        values, exists = np.tile(values, (N, 1)), np.tile(exists, (N, 1))
        keep = exists.ravel()
        owner = np.repeat(np.arange(size), values.shape[1])[keep]
        level = values.ravel()[keep]
        K = len(owner)
        V = np.zeros((size, K))
        V[owner, np.arange(K)] = level
        quad = V.T @ model.general_hessian @ V
        lin = np.zeros(K)
        s1 = np.zeros(m) if sc.S1 is None else np.asarray(sc.S1, float)
        weight = s1[owner % m]
        if sc.S1 is not None:
            # on one-hot binaries |u_j − u_{j−1}| = Σ_a |v_a| b_a + Σ_c |v_c| b_c
            #   + Σ_{a,c} (|v_a − v_c| − |v_a| − |v_c|) b_a b_c   (a at step j, c at j − 1, one channel)
            later = owner >= m
            lin += np.where(later, weight * np.abs(level), 0.0)
            lin += np.where(owner < size - m, weight * np.abs(level), 0.0)
            a, c = np.nonzero(owner[:, None] - m == owner[None, :])
            pair = weight[a] * (np.abs(level[a] - level[c]) - np.abs(level[a]) - np.abs(level[c]))
            np.add.at(quad, (a, c), pair / 2)
            np.add.at(quad, (c, a), pair / 2)
        quad = (quad + quad.T) / 2
        scale = float(np.max(np.abs(np.diag(quad)))) or 1.0
        lam = max(0.0, -float(np.linalg.eigvalsh(quad)[0])) + self.REGULARISER * scale
        groups = np.zeros((size, K))
        groups[owner, np.arange(K)] = 1.0
        rows = [groups]
        if sc.max_step is not None:
            rows.append(difference_matrix(N, m) @ V)
        first_level = owner < m
        self._general = {
            "H": 2.0 * (quad + lam * np.eye(K)),
            "lin": lin - lam,
            "V": V,
            "A": np.vstack(rows),
            "owner": owner,
            "level": level,
            "first": first_level,
            "weight": weight,
            "sense": np.concatenate([np.full(K, 16), np.zeros(sum(len(r) for r in rows))]).astype(np.int32),
        }

    def solve_general(self, inst, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        sc = model.scenario
        N, m = model.N, model.m
        if self._general is None:
            self._build_general()
        g = self._general
        owner, level, first = g["owner"], g["level"], g["first"]
        _, f, _ = general_condensed(model, inst)
        lin = 2.0 * (g["V"].T @ f) + g["lin"]
        # the first step's 1-norm term from u_prev: |v_a − u_prev| b_a + |u_prev| (1 − Σ b), linear
        prev = inst.u_prev.astype(float)[owner[first] % m]
        lin[first] += g["weight"][first] * (np.abs(level[first] - prev) - np.abs(prev))
        available = (np.ones(N * m, bool) if masks is None else masks.ravel())[owner].astype(float)
        upper = [available, np.ones(N * m)]
        lower = [np.zeros(len(owner)), np.full(N * m, -1e30)]
        if sc.max_step is not None:
            shift = np.zeros(N * m)
            shift[:m] = inst.u_prev
            step = np.tile(sc.max_step, N).astype(float)
            upper.append(shift + step)
            lower.append(shift - step)
        settings = dict(self._settings)
        remaining = deadline.remaining()
        if remaining is not None:
            settings["time_limit"] = max(remaining, 1e-6)
        x, _, flag, info = self._daqp.solve(
            g["H"], lin, g["A"], np.concatenate(upper), np.concatenate(lower), g["sense"], **settings
        )
        zero = np.zeros((N, m), dtype=np.int8)
        if flag == -1:
            return RawSolution(u=zero, status=INFEASIBLE)
        status = OPTIMAL if flag == 1 else ERROR
        if deadline.expired() or flag == self.TIME_LIMIT_FLAG:
            status = TIME_LIMIT
        b = np.clip(np.rint(np.nan_to_num(x)), 0.0, available)
        if np.any(g["A"][: N * m] @ b > 1.5):  # two levels on in one channel: no solution came back
            return RawSolution(u=zero, status=status if status != OPTIMAL else ERROR)
        u = np.rint(g["V"] @ b).reshape(N, m)
        return RawSolution(u=u.astype(np.int8), status=status, nodes=int(info.get("nodes", 0)))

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
