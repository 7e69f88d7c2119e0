"""Loading a scenario by name, from a TOML file or from a python-control system.

>>> load_scenario("paper").Phi.shape
(2, 2)
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios import BUILTIN_SCENARIOS
from mpcq.core.statespace import is_statespace

__all__ = ["load_scenario"]


def load_scenario(spec: Any = "paper", **statespace_keys: Any) -> Scenario:
    """A built-in scenario (``paper``, ``paper-rotated``, ``paper-skewed``, ``ternary16``,
    ``overcomplete-m32``/``-m64``/``-m128``, ``binary-neuromimetic``, ``npc-drive``), a TOML file or
    a python-control ``StateSpace``.

    Parameters
    ----------
    spec : str, Path, Scenario or control.StateSpace
        A built-in name, or a path to a TOML file with top-level keys ``name, A, B, h, H`` (or
        ``K``), ``P, Q, R`` (matrices as arrays of rows). A :class:`Scenario` is returned as is.
        A ``StateSpace`` lacks the weights (and a continuous one the sample time): they come as
        keywords, ``load_scenario(sys, h=0.05, H=..., P=..., Q=..., R=...)`` being
        :meth:`Scenario.from_statespace` ``(sys, ...)``.
    **statespace_keys
        The keywords of :meth:`Scenario.from_statespace`; only with a ``StateSpace``.

    Raises
    ------
    MpcqInputError
        Unknown name, unreadable or malformed file, or any validation fault.

    Examples
    --------
    >>> load_scenario("paper").Phi.shape
    (2, 2)
    """
    if is_statespace(spec):
        return Scenario.from_statespace(spec, **statespace_keys)
    if statespace_keys:
        raise MpcqInputError(
            f"load_scenario takes {', '.join(sorted(statespace_keys))} only with a control.StateSpace "
            "(a built-in name, a TOML file or a Scenario carries its own)"
        )
    if isinstance(spec, Scenario):
        return spec
    text = str(spec)
    if text in BUILTIN_SCENARIOS:
        return BUILTIN_SCENARIOS[text]()
    path = Path(text)
    if not path.exists():
        raise MpcqInputError(
            f"no built-in scenario or file named '{text}'; built-ins: "
            f"{', '.join(BUILTIN_SCENARIOS)}, or give the path of a TOML scenario file"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise MpcqInputError(f"cannot read scenario file {path}: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise MpcqInputError(f"scenario file {path} is not valid TOML: {err}") from None
    return Scenario.from_dict(data, default_name=path.stem)
