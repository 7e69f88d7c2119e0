"""The solver contract (mpcq.solvers.base): every registered solver is a Solver with declared
capabilities, the base refuses what a solver does not do in one line, statuses live in one place."""

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel, instance
from mpcq.solvers import status
from mpcq.solvers.base import Deadline, Solver
from mpcq.solvers.registry import SOLVERS, solver_factory

#: registered solvers that need an optional package, or a guide
NEEDS = {"gurobi": "gurobipy", "daqp": "daqp", "guided": None}


@pytest.mark.parametrize("name", [n for n in SOLVERS if n not in NEEDS])
def test_every_registered_solver_is_a_solver_with_declared_capabilities(name, paper):
    solver = solver_factory(name)(HorizonModel(paper, 2))
    assert isinstance(solver, Solver)
    for flag in ("general", "batched", "needs_alphabet", "needs_definite_hessian"):
        assert isinstance(getattr(type(solver), flag), bool), (name, flag)
    x, xr = np.array([0.4, -0.2]), np.array([0.5, 0.0])
    raw = solver.solve(x, xr, None, Deadline(None))
    assert raw.status in status.STATUSES and raw.u.shape == (2, 4)
    # solve_many is an entry point of every solver: one compiled call where batched, else a loop
    U, cost, nodes = solver.solve_many(x[None], xr[None], None)
    assert U.shape == (1, 2, 4) and np.isclose(cost[0], mpcq.MPC(paper, 2).solve(x, xr).cost)


def test_the_base_refuses_the_general_class_in_one_line(paper):
    class PaperOnly(Solver):
        name = "paper-only"

    model = HorizonModel(paper, 2)
    inst = instance(model, np.zeros(2), np.zeros(2), u_prev=np.zeros(4, np.int64))
    with pytest.raises(MpcqInputError, match="solves only the paper's problem shape"):
        PaperOnly(model).solve_general(inst, None, Deadline(None))
    with pytest.raises(MpcqInputError, match="solves only the paper's problem shape"):
        PaperOnly(HorizonModel(mpcq.load_scenario("npc-drive"), 2))


def test_a_non_finite_optimal_cost_is_reported_as_an_error():
    assert status.reported_status(status.OPTIMAL, float("nan")) == status.ERROR
    assert status.reported_status(status.TIME_LIMIT, float("inf")) == status.TIME_LIMIT
    assert list(status.reported_statuses(np.array([status.OPTIMAL] * 2), np.array([1.0, np.inf]))) == [
        status.OPTIMAL,
        status.ERROR,
    ]
