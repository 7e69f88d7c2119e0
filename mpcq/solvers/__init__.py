"""Layer ``solvers``: the MPC solvers behind one contract (docs/design.md).

:class:`~mpcq.solvers.base.Solver` declares every entry point and capability,
:mod:`~mpcq.solvers.status` the status words, :mod:`~mpcq.solvers.registry` the names; each solver
is one module (``exact``, ``bnb``, ``general``, ``sphere``, ``box``, ``enumerate``, ``cvx``,
``osqp_bnb``, ``peers``, ``guided``) and the compiled inner loops are :mod:`mpcq.solvers.kernels`.
"""

from mpcq.solvers.base import Deadline, RawSolution, Solver
from mpcq.solvers.registry import SOLVERS, solver_factory
from mpcq.solvers.status import ERROR, INFEASIBLE, OPTIMAL, POLICY, TIME_LIMIT, reported_status

__all__ = [
    "ERROR",
    "INFEASIBLE",
    "OPTIMAL",
    "POLICY",
    "SOLVERS",
    "TIME_LIMIT",
    "Deadline",
    "RawSolution",
    "Solver",
    "reported_status",
    "solver_factory",
]
