"""mpcq: model predictive control of neuromimetic quantised systems.

The package is a house of layers (docs/design.md), each a subpackage importing only those below
it: ``common``, ``core``, ``solvers``, ``loop``, ``data``, ``learn``, ``evaluate``, ``deploy``,
``apps``, ``cli``. ``import mpcq`` loads the light floors only (numpy and scipy: scenarios, the
solvers' contract, the MPC and the closed loop); the other layers, and the names that live there
(:func:`load_policy`, :func:`load_surrogate`), are imported on first access (PEP 562), as is
``mpcq.transfer`` (the public name of :mod:`mpcq.learn.transfer`, docs/design.md §3).
"""

import importlib

from mpcq.common.errors import MpcqInputError
from mpcq.common.version import __version__
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy, Policy
from mpcq.core.scenario import Scenario
from mpcq.loop.mpc import MPC, Solution
from mpcq.loop.observer import Observer
from mpcq.loop.rollout import simulate

__all__ = [
    "MPC",
    "MpcqInputError",
    "Observer",
    "PatternPolicy",
    "Policy",
    "Scenario",
    "Solution",
    "__version__",
    "load_policy",
    "load_scenario",
    "load_surrogate",
    "simulate",
]

#: attribute -> module imported on first access, so `import mpcq` stays light
_LAZY_MODULES = {
    **{
        layer: f"mpcq.{layer}"
        for layer in ("common", "core", "solvers", "loop", "data", "learn", "evaluate", "deploy", "apps")
    },
    "cli": "mpcq.cli",
    "transfer": "mpcq.learn.transfer",
}
#: attribute -> (the module that registers every policy format, the module that defines it)
_LAZY_NAMES = {
    "load_policy": ("mpcq.deploy", "mpcq.learn.checkpoint"),
    "load_surrogate": ("mpcq.deploy", "mpcq.learn.surrogate"),
}


def __getattr__(name):
    if name in _LAZY_MODULES:
        return importlib.import_module(_LAZY_MODULES[name])
    if name in _LAZY_NAMES:
        registering, defining = _LAZY_NAMES[name]
        importlib.import_module(registering)  # the learners' and the ONNX runtime's formats
        return getattr(importlib.import_module(defining), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY_MODULES) | set(_LAZY_NAMES))
