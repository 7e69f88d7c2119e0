"""The MPC solvers, by name. Imported lazily so ``import mpcq`` stays light."""

from __future__ import annotations

import importlib

from mpcq.errors import MpcqInputError

#: name -> (module, class or factory). ``exact`` is the default.
SOLVERS: dict[str, tuple[str, str]] = {
    "exact": ("mpcq.solvers.bnb", "exact_solver"),
    "alphabet-bnb": ("mpcq.solvers.bnb", "AlphabetBranchAndBound"),
    "sphere": ("mpcq.solvers.sphere", "SphereDecoding"),
    "box-bnb": ("mpcq.solvers.sphere", "BoxBranchAndBound"),
    "enumerate": ("mpcq.solvers.enumerate", "Enumerate"),
    "scip": ("mpcq.solvers.cvx", "ScipMIQP"),
    "highs": ("mpcq.solvers.cvx", "HighsMILP"),
    "osqp-bnb": ("mpcq.solvers.osqp_bnb", "OsqpBranchAndBound"),
    # certified learned mode: MPC(..., solver="guided", guide=policy) (mpcq.solvers.guided)
    "guided": ("mpcq.solvers.guided", "GuidedSolver"),
    # optional peers (pip install -e '.[bench]')
    "gurobi": ("mpcq.solvers.peers", "GurobiMIQP"),
    "daqp": ("mpcq.solvers.peers", "DaqpBranchAndBound"),
}


def solver_factory(name: str):
    """The class (or factory function) that builds the solver registered under ``name``."""
    if name not in SOLVERS:
        raise MpcqInputError(f"unknown solver '{name}'; choose one of: {', '.join(SOLVERS)}")
    module, cls = SOLVERS[name]
    return getattr(importlib.import_module(module), cls)
