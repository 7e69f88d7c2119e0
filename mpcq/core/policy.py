"""What a controller offers the closed loop: the :class:`Policy` and :class:`PatternPolicy` protocols.

Every controller mpcq runs — the exact :class:`~mpcq.loop.mpc.MPC`, a learned surrogate, a DQN, a
per-channel policy, a policy mapped to another system, an ONNX graph, a Stable-Baselines3 agent —
satisfies :class:`PatternPolicy` (Stable-Baselines3's ``PolicyPredictor`` is the model): it names its
``scenario``, its ``kind`` and the ``horizon`` of the law it follows, says whether it has direction
``labels``, and gives the pattern it applies for a state. Where the scenario's patterns can be
enumerated it is also a :class:`Policy`, with ``act`` and ``act_batch`` returning labels.

``kind`` says what a policy's decisions are judged against, so no caller infers it:

* ``"mpc"``: the exact MPC itself;
* ``"surrogate"``: a network that learned the MPC law of horizon ``horizon`` (its decisions have
  optimal labels, its closed loop is compared with that MPC);
* ``"dqn"``: a Q network rewarded with ``−‖e‖²`` (no MPC law; ``horizon`` is 0).

The keywords of the general class (docs/design.md §2) are the same for every policy: ``u_prev`` (the
pattern applied before, which switching terms and step limits measure from) and ``reference`` (a
tracking scenario's output reference). The closed loop (:mod:`mpcq.loop.rollout`) passes them to
every policy alike.

These protocols live in ``core`` because every layer above takes policies: the ``guided`` solver a
guide, the closed loop (:mod:`mpcq.loop.rollout`) its controller, the reports the policies they
judge; the MPC (:mod:`mpcq.loop.mpc`) and the learned policies of :mod:`mpcq.learn` implement them.

Examples
--------
>>> import mpcq
>>> mpc = mpcq.MPC("paper", horizon=3)
>>> isinstance(mpc, Policy), isinstance(mpc, PatternPolicy), mpc.kind, mpc.description
(True, True, 'mpc', 'exact MPC (N=3)')
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mpcq.core.labels import label_pattern
from mpcq.core.scenario import Scenario

__all__ = ["LabelPolicy", "ModelAware", "PatternPolicy", "Policy", "SequencePolicy", "SupportAware"]


@runtime_checkable
class PatternPolicy(Protocol):
    """A controller that gives the pattern it applies for a state (every policy is one).

    Attributes
    ----------
    scenario : Scenario
        The system it controls.
    kind : str
        ``"mpc"``, ``"surrogate"`` or ``"dqn"`` (see the module docs).
    horizon : int
        The MPC horizon (of the law a surrogate learned); 0 for a DQN.
    has_labels : bool
        Whether :class:`Policy`'s ``act`` and ``act_batch`` give direction labels (the scenario's
        patterns can be enumerated).
    description : str
        How reports name it: ``"exact MPC (N=3)"``, ``"surrogate (N=3)"``, ``"DQN"``, ...
    """

    scenario: Scenario
    kind: str
    horizon: int
    has_labels: bool
    description: str

    def act_pattern(
        self,
        x_qs: Any,
        x_ref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
    ) -> np.ndarray:
        """The pattern (m,) int8 applied at state ``x_qs`` (and ``x_ref``), within the channels
        ``available`` (m,) bool, measured from ``u_prev`` (m,) where the scenario needs it."""
        ...


@runtime_checkable
class Policy(PatternPolicy, Protocol):
    """A :class:`PatternPolicy` that also picks direction labels (where :attr:`has_labels`)."""

    def act(
        self,
        x_qs: Any,
        x_ref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
    ) -> int:
        """The label of the chosen (available) move for one state pair."""
        ...

    def act_batch(
        self,
        Xqs: Any,
        Xref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
    ) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` is (m,) for all rows or (B, m) per row,
        ``u_prev`` (m,) or (B, m)."""
        ...


class LabelPolicy:
    """What every policy whose outputs are direction labels shares: the pattern it applies is the
    cheapest available pattern of the label :meth:`act` picks (surrogates and DQNs, policies mapped
    to another system, ONNX graphs, Stable-Baselines3 agents derive from it)."""

    scenario: Scenario
    #: its outputs are the scenario's labels
    has_labels = True

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        raise NotImplementedError  # pragma: no cover - each policy decides its own way

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The pattern (m,) int8 of the move :meth:`act` picks (the cheapest available pattern of
        its direction); ``general`` holds the keywords :meth:`act` takes."""
        return label_pattern(self.scenario, self.act(x_qs, x_ref, available, **general), available)


@runtime_checkable
class SupportAware(Protocol):
    """A learned policy that knows the support of its training inputs and counts the decisions it
    takes outside it (:class:`~mpcq.common.errors.OutOfSupportWarning`)."""

    out_of_support: int

    def in_support(self, x_qs: Any, x_ref: Any = None, u_prev: Any = None) -> np.ndarray:
        """Whether states (B, n) (or one (n,)) lie inside the training support, (B,) bool."""
        ...

    def uncounted(self) -> AbstractContextManager:
        """A context in which decisions are not counted nor warned about (timing states, say)."""
        ...


@runtime_checkable
class ModelAware(Protocol):
    """A policy that decides with the model of the solve when the model moves (docs/design.md §7):
    its ``act`` and ``act_pattern`` take ``Ad``, ``Bd``, ``w`` (held or per stage) as keywords."""

    takes_model: bool


@runtime_checkable
class SequencePolicy(Protocol):
    """A policy that proposes a whole sequence (N, m) for its horizon in one call (the incumbent the
    ``guided`` solver hands the exact search).

    Where :attr:`warm_starts` is true the sequence is a searched plan whose first pattern is the
    policy's decision, and ``warm_start`` seeds the search: in closed loop the previous plan shifted
    by one step (:class:`~mpcq.loop.rollout.PlanController`, as the exact MPC's receding horizon
    does)."""

    horizon: int
    #: whether the first step of :meth:`act_sequence` is the decision and ``warm_start`` seeds it
    warm_starts: bool

    def act_sequence(
        self, x_qs: Any, x_ref: Any = None, available: Any = None, warm_start: Any = None
    ) -> np.ndarray:
        """A feasible sequence (N, m) int8 for one state pair; ``available`` masks the first step;
        ``warm_start`` (N, m), each entry one of its channel's levels, where a search starts beyond
        the first step (None: at 0)."""
        ...
