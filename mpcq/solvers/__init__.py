"""The MPC solvers, by name. Imported lazily so ``import mpcq`` stays light."""

from __future__ import annotations

import importlib

from mpcq.errors import MpcqInputError

#: name -> (module, class). ``exact`` is the default.
SOLVERS: dict[str, tuple[str, str]] = {
    "exact": ("mpcq.solvers.bnb", "AlphabetBranchAndBound"),
    "enumerate": ("mpcq.solvers.enumerate", "Enumerate"),
    "scip": ("mpcq.solvers.cvx", "ScipMIQP"),
    "highs": ("mpcq.solvers.cvx", "HighsMILP"),
    "osqp-bnb": ("mpcq.solvers.osqp_bnb", "OsqpBranchAndBound"),
}


def solver_class(name: str) -> type:
    """The solver class registered under ``name``."""
    if name not in SOLVERS:
        raise MpcqInputError(f"unknown solver '{name}'; choose one of: {', '.join(SOLVERS)}")
    module, cls = SOLVERS[name]
    return getattr(importlib.import_module(module), cls)
