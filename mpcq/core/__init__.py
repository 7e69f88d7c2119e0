"""Layer ``core`` (docs/design.md §1–§4): the mathematics of the problem, with no solver in it.

:class:`~mpcq.core.scenario.Scenario` (validated, frozen), the built-in catalogue
(:mod:`mpcq.core.scenarios`), :func:`~mpcq.core.loading.load_scenario`, python-control systems in
and out (:mod:`~mpcq.core.statespace`), the direction alphabet (:mod:`~mpcq.core.alphabet`), label
sets and the check of ``u_prev`` (:mod:`~mpcq.core.labels`), the prediction forms of a horizon and
the one LQ recursion (:mod:`~mpcq.core.horizon`), what optimal means
(:mod:`~mpcq.core.optimality`) and the protocols every policy follows (:mod:`~mpcq.core.policy`).
"""

from mpcq.core.alphabet import Alphabet
from mpcq.core.horizon import HorizonModel, Instance, instance
from mpcq.core.loading import load_scenario
from mpcq.core.optimality import TIE_RTOL, agrees, tie_tolerance
from mpcq.core.policy import ModelAware, PatternPolicy, Policy, SequencePolicy, SupportAware
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios import BUILTIN_SCENARIOS

__all__ = [
    "BUILTIN_SCENARIOS",
    "TIE_RTOL",
    "Alphabet",
    "HorizonModel",
    "Instance",
    "PatternPolicy",
    "Policy",
    "Scenario",
    "SequencePolicy",
    "SupportAware",
    "ModelAware",
    "agrees",
    "instance",
    "load_scenario",
    "tie_tolerance",
]
