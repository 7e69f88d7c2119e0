"""The built-in scenario catalogue: every name :func:`~mpcq.core.loading.load_scenario` knows.

* ``paper``: Section V of the paper (:mod:`~mpcq.core.scenarios.paper`); ``paper-rotated``, its
  transfer target ``H_o = O H O⁻¹`` with a rotation ``O``; ``paper-skewed``, the paper's Figs. 5/6
  target (not a similarity);
* ``ternary16`` (n = 3, m = 16 seeded ternary channels) and ``overcomplete-m32``, ``-m64``,
  ``-m128`` (n = 4, Gaussian channels) (:mod:`~mpcq.core.scenarios.overcomplete`);
* ``binary-neuromimetic``: the paper's system on 8 on/off channels
  (:mod:`~mpcq.core.scenarios.neuromimetic`);
* ``npc-drive``: a three-level NPC inverter and induction machine
  (:mod:`~mpcq.core.scenarios.npc_drive`);
* ``pmsm-drive``: gym-electric-motor's default PMSM behind a two-level bridge, dq current control
  with an input matrix that turns with the rotor (:mod:`~mpcq.core.scenarios.pmsm_drive`);
* ``chain3``: a third-order chain on six ternary channels, observable from its first state alone:
  output feedback (:mod:`~mpcq.core.scenarios.chain`).
"""

from __future__ import annotations

from collections.abc import Callable

from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.chain import chain3
from mpcq.core.scenarios.neuromimetic import binary_neuromimetic
from mpcq.core.scenarios.npc_drive import npc_drive
from mpcq.core.scenarios.overcomplete import overcomplete, ternary16
from mpcq.core.scenarios.paper import paper, paper_rotated, paper_skewed, reward_matched
from mpcq.core.scenarios.pmsm_drive import pmsm_drive

__all__ = [
    "BUILTIN_SCENARIOS",
    "binary_neuromimetic",
    "chain3",
    "npc_drive",
    "overcomplete",
    "paper",
    "paper_rotated",
    "paper_skewed",
    "pmsm_drive",
    "reward_matched",
    "ternary16",
]

#: name -> factory of every built-in scenario
BUILTIN_SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "paper": paper,
    "paper-rotated": paper_rotated,
    "paper-skewed": paper_skewed,
    "ternary16": ternary16,
    "overcomplete-m32": lambda: overcomplete(32),
    "overcomplete-m64": lambda: overcomplete(64),
    "overcomplete-m128": lambda: overcomplete(128),
    "binary-neuromimetic": binary_neuromimetic,
    "npc-drive": npc_drive,
    "pmsm-drive": pmsm_drive,
    "chain3": chain3,
}
