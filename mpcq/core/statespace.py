"""python-control systems in and out: :meth:`Scenario.from_statespace` and :meth:`Scenario.to_statespace`.

A ``control.StateSpace`` carries the plant ``(A, B, C, D)`` and its timebase; a :class:`Scenario` adds
what a StateSpace cannot say (the sample time of a continuous plant, the system to emulate, the
weights, the level sets, the switching terms). The conversion rules:

* continuous (``sys.dt == 0``, or ``None``, python-control's "unspecified"): ``A, B`` become the
  scenario's continuous model, discretised by the exact zero-order hold at ``h`` (``h`` is required);
* discrete (``sys.dt > 0``): ``A, B`` are taken as ``Ad, Bd`` and ``h = sys.dt``; ``dt=True``
  (discrete with no sample time) is refused, since ``Φ = e^{Hh}`` needs the number;
* ``C`` becomes the output matrix (``Q`` and ``P`` are then ``p × p``); the identity is the default;
* a nonzero ``D`` is refused: mpcq's output is ``y = C x`` with no direct feedthrough, and dropping
  ``D`` silently would change the output the costs weigh;
* ``H`` given, ``K`` given (``H = A + B K``, continuous plants only), or neither (a *tracking*
  scenario: every solve then needs a ``reference``).

python-control is an optional extra (``pip install 'mpcq[control]'``), imported only by these
functions.

Examples
--------
>>> import control, numpy as np, mpcq
>>> from mpcq import Scenario
>>> plant = control.ss(np.zeros((2, 2)), [[1, 0, -1, 0], [0, 1, 0, 1]], np.eye(2), 0)
>>> sc = Scenario.from_statespace(plant, h=0.05, H=[[0, 1], [-1, -2]], P=5 * np.eye(2),
...                               Q=5 * np.eye(2), R=0.05 * np.eye(4), name="paper")
>>> sc.fingerprint == mpcq.load_scenario("paper").fingerprint
True
>>> back = sc.to_statespace()
>>> back.dt, back.B.shape
(0, (2, 4))
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from mpcq.common.errors import MpcqInputError

if TYPE_CHECKING:
    from mpcq.core.scenario import Scenario

__all__ = ["is_statespace", "statespace_keywords", "to_statespace"]

MISSING = "python-control is not installed; pip install 'mpcq[control]'"
#: python-control names an unnamed system ``sys[k]``; such a name says nothing about the system
_GENERIC_NAME = re.compile(r"^sys\[\d+\]$")


def _control():
    try:
        import control
    except ImportError:
        raise MpcqInputError(MISSING) from None
    return control


def is_statespace(obj: Any) -> bool:
    """Whether ``obj`` is a ``control.StateSpace`` (checked by type, without importing python-control).

    >>> is_statespace("paper")
    False
    """
    return any(
        cls.__name__ == "StateSpace" and cls.__module__.split(".")[0] == "control"
        for cls in type(obj).__mro__
    )


def statespace_keywords(
    sys: Any,
    *,
    P: Any,
    Q: Any,
    R: Any,
    h: float | None = None,
    H: Any = None,
    K: Any = None,
    name: str | None = None,
    **general: Any,
) -> dict[str, Any]:
    """The keywords of :meth:`Scenario.from_matrices <mpcq.core.scenario.Scenario.from_matrices>`
    for the python-control system ``sys`` (see the module docs for the rules);
    :meth:`Scenario.from_statespace <mpcq.core.scenario.Scenario.from_statespace>` builds the
    scenario from them.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous (``dt = 0``) or discrete (``dt > 0``) plant ``(A, B, C, D)`` with ``D = 0``.
    P, Q, R : array_like
        Terminal and stage weights on the output error (``p × p``) and the input weight (``m × m``).
    h : float, optional
        Sample time; required for a continuous ``sys``, equal to ``sys.dt`` (or omitted) for a
        discrete one.
    H, K : array_like, optional
        The system to emulate, or a stabilising gain with ``H = A + B K``; neither: a tracking
        scenario.
    name : str, optional
        Default: the system's own name when it was given one, else ``"custom"``.
    **general
        The general keys of :meth:`Scenario.from_matrices` (``levels, S, S1, max_step, w,
        allow_singular_R``); ``A, B, Ad, Bd`` and ``C`` come from ``sys``.

    Raises
    ------
    MpcqInputError
        python-control missing, not a StateSpace, nonzero ``D``, a missing or conflicting sample
        time, or any validation fault of the scenario.
    """
    control = _control()
    if not isinstance(sys, control.StateSpace):
        hint = "; convert it with control.ss(sys)" if isinstance(sys, control.LTI) else ""
        raise MpcqInputError(f"expected a control.StateSpace, got {type(sys).__name__}{hint}")
    label = name if name is not None else (sys.name if not _GENERIC_NAME.match(str(sys.name)) else "custom")
    taken = sorted(set(general) & {"A", "B", "Ad", "Bd", "C"})
    if taken:
        raise MpcqInputError(
            f"scenario '{label}': {', '.join(taken)} come from the StateSpace; give them in control.ss(...)"
        )
    A, B, C, D = (np.asarray(mat, dtype=float) for mat in (sys.A, sys.B, sys.C, sys.D))
    if D.size and np.any(D):
        raise MpcqInputError(
            f"scenario '{label}': the StateSpace has a nonzero feedthrough D; mpcq's output is y = C x, "
            "so give the system with D = 0"
        )
    if C.shape[0] == 0:
        raise MpcqInputError(f"scenario '{label}': the StateSpace has no outputs; give C (e.g. the identity)")
    if sys.dt is True:
        raise MpcqInputError(
            f"scenario '{label}': the StateSpace is discrete with no sample time (dt=True); "
            "give its sample time, e.g. control.ss(A, B, C, D, dt=0.05)"
        )
    discrete = bool(sys.dt)  # 0 and None (python-control's "unspecified") are continuous
    if discrete:
        dt = float(sys.dt)
        if h is not None and not math.isclose(float(h), dt, rel_tol=1e-12, abs_tol=0.0):
            raise MpcqInputError(
                f"scenario '{label}': h={h} differs from the discrete system's dt={dt}; omit h"
            )
        model = {"Ad": A, "Bd": B, "h": dt}
    else:
        if h is None:
            raise MpcqInputError(
                f"scenario '{label}': the StateSpace is continuous; give the sample time h of its "
                "zero-order hold (or a discrete system, dt > 0)"
            )
        model = {"A": A, "B": B, "h": h}
    return {"name": label, "H": H, "K": K, "P": P, "Q": Q, "R": R, "C": C, **model, **general}


def to_statespace(sc: Scenario) -> Any:
    """The plant of ``sc`` as a ``control.StateSpace``: continuous ``(A, B, C, 0)`` when the scenario
    has ``A, B``, else discrete ``(Ad, Bd, C, 0)`` with ``dt = h``; named after the scenario.

    Everything else of the scenario (``H``, the weights, the levels, the switching terms) is no part
    of a StateSpace; the affine term ``w`` cannot be expressed in one, so a scenario with ``w`` is
    refused.
    """
    control = _control()
    if sc.w is not None:
        raise MpcqInputError(
            f"scenario '{sc.name}' has an affine term w, which a linear StateSpace cannot carry"
        )
    D = np.zeros((sc.p, sc.m))
    if sc.A is not None:
        return control.ss(sc.A, sc.B, sc.Cmat, D, name=sc.name)
    Ad, Bd = sc.discrete
    return control.ss(Ad, Bd, sc.Cmat, D, dt=sc.h, name=sc.name)
