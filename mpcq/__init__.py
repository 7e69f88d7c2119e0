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
    """Load any trained policy folder (today: surrogates) as an object with ``act``/``act_batch``."""
    import json
    from pathlib import Path

    meta = Path(path) / "model.json"
    kind = None
    if meta.exists():
        try:
            kind = json.loads(meta.read_text()).get("kind")
        except ValueError:
            kind = None
    if kind in (None, "mpcq-surrogate"):
        return load_surrogate(path, scenario)
    raise MpcqInputError(f"{path} holds a policy of kind '{kind}' that this mpcq cannot load")
