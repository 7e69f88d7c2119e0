"""mpcq: model predictive control of neuromimetic quantised systems.

Light to import: numpy and scipy only; cvxpy, torch and matplotlib load where they are used.
"""

from mpcq.errors import MpcqInputError
from mpcq.mpc import MPC, Solution
from mpcq.scenario import Scenario, load_scenario
from mpcq.simulate import simulate

__version__ = "0.1.0"

__all__ = ["MPC", "MpcqInputError", "Scenario", "Solution", "load_scenario", "simulate"]
