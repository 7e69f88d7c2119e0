"""The solvers by name: what ``MPC(..., solver=NAME)`` and ``--solver NAME`` accept.

A solver's module is imported when it is first asked for, so ``import mpcq`` stays light.

>>> solver_factory("enumerate").__name__
'Enumerate'
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from mpcq.common.errors import MpcqInputError

__all__ = ["SOLVERS", "solver_factory"]

#: name -> (module, class or factory). ``exact`` is the default.
SOLVERS: dict[str, tuple[str, str]] = {
    "exact": ("mpcq.solvers.exact", "exact_solver"),
    "alphabet-bnb": ("mpcq.solvers.bnb", "AlphabetBranchAndBound"),
    "sphere": ("mpcq.solvers.sphere", "SphereDecoding"),
    "box-bnb": ("mpcq.solvers.box", "BoxBranchAndBound"),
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


def solver_factory(name: str) -> Callable:
    """The class (or factory function) that builds the solver registered under ``name``."""
    if name not in SOLVERS:
        raise MpcqInputError(f"unknown solver '{name}'; choose one of: {', '.join(SOLVERS)}")
    module, cls = SOLVERS[name]
    return getattr(importlib.import_module(module), cls)
