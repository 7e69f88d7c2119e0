"""mpcq: model predictive control of neuromimetic quantised systems.

Light to import: numpy and scipy only; cvxpy, torch and matplotlib load where they are used.
The submodules in ``_LAZY_SUBMODULES`` (``mpcq.transfer``, ``mpcq.rl``, ``mpcq.dataset``, ...) are
reachable after a plain ``import mpcq`` and are imported on first access (PEP 562).
"""

import importlib
import importlib.util

from mpcq.errors import MpcqInputError
from mpcq.mpc import MPC, Solution
from mpcq.policy import Policy, load_policy
from mpcq.scenario import Scenario, load_scenario
from mpcq.simulate import simulate

__version__ = "0.1.0"

__all__ = [
    "MPC",
    "MpcqInputError",
    "Policy",
    "Scenario",
    "Solution",
    "load_policy",
    "load_scenario",
    "load_surrogate",
    "simulate",
]


def load_surrogate(path, scenario=None):
    """Load a surrogate written by ``mpcq train-surrogate --out PATH`` (see :mod:`mpcq.surrogate`);
    :func:`load_policy` loads any policy folder (a surrogate or a DQN)."""
    return load_policy(path, scenario, kinds=("surrogate",))


# imported on first attribute access, so `import mpcq` stays light; a name whose module does not
# exist (yet) is an AttributeError like any other missing attribute
_LAZY_SUBMODULES = frozenset(
    {
        "bench",
        "dataset",
        "evaluate",
        "export",
        "features",
        "io",
        "paths",
        "pipeline",
        "plots",
        "policy",
        "reproduce",
        "rl",
        "statespace",
        "surrogate",
        "transfer",
    }
)


def __getattr__(name):
    if name in _LAZY_SUBMODULES:
        try:
            return importlib.import_module(f"mpcq.{name}")
        except ModuleNotFoundError as e:
            # only the submodule itself missing; a missing dependency inside it propagates
            if e.name != f"mpcq.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    present = {name for name in _LAZY_SUBMODULES if importlib.util.find_spec(f"mpcq.{name}") is not None}
    return sorted(set(globals()) | present)
