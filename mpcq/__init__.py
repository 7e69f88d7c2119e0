"""mpcq: model predictive control of neuromimetic quantised systems.

Light to import: numpy and scipy only; cvxpy, torch and matplotlib load where they are used.
"""

from mpcq.errors import MpcqInputError
from mpcq.mpc import MPC, Solution
from mpcq.scenario import Scenario, load_scenario
from mpcq.simulate import simulate

__version__ = "0.1.0"

__all__ = [
    "MPC",
    "MpcqInputError",
    "Scenario",
    "Solution",
    "load_policy",
    "load_scenario",
    "load_surrogate",
    "simulate",
]


def load_surrogate(path, scenario=None):
    """Load a surrogate written by ``mpcq train-surrogate --out PATH`` (see :mod:`mpcq.surrogate`)."""
    from mpcq.surrogate import load_surrogate as _load

    return _load(path, scenario)


def load_policy(path, scenario=None):
    """Load any trained policy folder (a surrogate or a DQN) as an object with ``act``/``act_batch``."""
    from mpcq.surrogate import load_surrogate as _load

    return _load(path, scenario, kinds=("mpcq-surrogate", "mpcq-dqn"))
