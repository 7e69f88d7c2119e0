"""``guided``: the certified learned mode — a policy proposes, the exact search proves or corrects.

``MPC(scenario, N, solver="guided", guide=policy)`` (``guide``: any policy with ``act_pattern``, e.g.
a :class:`~mpcq.learn.heads.ChannelPolicy` or a surrogate loaded with
:func:`mpcq.learn.checkpoint.load_policy`).
Each solve

1. asks the guide for a whole sequence: in one call where it offers ``act_sequence`` for this
   horizon (a :class:`~mpcq.learn.heads.ChannelPolicy`: its level search on ``J`` from the heads'
   pattern), else its first pattern at ``(x_qs, x_ref)``, then its pattern at each predicted state
   of the quantised and emulated systems (a rollout of the policy, ``N`` calls);
2. hands that sequence to the exact solver (``exact``'s choice for the scenario, e.g. ``box-bnb``)
   as its incumbent, beside the caller's ``warm_start`` if any (the cheaper of the two is kept);
3. returns the exact search's answer and status unchanged: ``"optimal"`` only when the search proved
   it, ``"time_limit"`` when the deadline stopped it (with the best of the proposal and what it found).

Outside the support of the guide's training inputs (:meth:`mpcq.learn.mlp.MLPPolicy.in_support`)
the proposal is not used: the exact search runs as it would unguided. A guide that counts its
decisions outside (``out_of_support``: mpcq's policies, checked inside their compiled call) is
judged by its first decision's count (:class:`~mpcq.core.policy.SupportAware`), so the check costs
nothing extra (it warns once, as for any decision there).
:attr:`GuidedSolver.stats` counts solves, proposals, deferrals and how often the proposal was
already optimal (its cost within the tie tolerance ``1e-9 (1 + |J*|)`` of the proven optimum), and
whether its first move was.

Examples
--------
>>> import numpy as np, mpcq
>>> from mpcq.solvers.guided import GuidedSolver
>>> guide = mpcq.MPC("paper", horizon=3)  # any policy with act_pattern will do
>>> mpc = mpcq.MPC("paper", horizon=3, solver="guided", guide=guide)
>>> sol = mpc.solve([0.5, 0.0], [0.6, 0.1])
>>> sol.status, mpc._solver.stats["proposal_optimal"]
('optimal', 1)
"""

from __future__ import annotations

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import HorizonModel
from mpcq.core.optimality import tie_tolerance
from mpcq.core.policy import PatternPolicy, SequencePolicy, SupportAware
from mpcq.solvers.base import Deadline, RawSolution, Solver
from mpcq.solvers.kernels.local_search import least_squares_value
from mpcq.solvers.least_squares import least_squares_form
from mpcq.solvers.registry import solver_factory
from mpcq.solvers.status import OPTIMAL

__all__ = ["GuidedSolver", "propose_sequence"]


def _proposes_sequences(policy: PatternPolicy, model: HorizonModel) -> bool:
    return isinstance(policy, SequencePolicy) and policy.horizon == model.N and model.scenario.standard


def propose_sequence(
    policy: PatternPolicy,
    model: HorizonModel,
    x_qs: np.ndarray,
    x_ref: np.ndarray,
    masks: np.ndarray | None,
    in_support_only: bool = False,
) -> np.ndarray | None:
    """The policy's proposal over the horizon (N, m) int8: its ``act_sequence`` where it has one for
    ``model.N`` (under the first step's mask; later steps' masks zero their channels), else its
    pattern at each predicted state pair, under each step's mask. With ``in_support_only``, None
    when the policy's first decision was outside its training support (its ``out_of_support``
    count grew: the policies of :mod:`mpcq.learn` check it inside their compiled call)."""
    counts = in_support_only and isinstance(policy, SupportAware)
    return _propose(policy, model, x_qs, x_ref, masks, _proposes_sequences(policy, model), counts)


def _propose(
    policy: PatternPolicy, model: HorizonModel, x_qs, x_ref, masks, whole: bool, counts: bool
) -> np.ndarray | None:
    """:func:`propose_sequence` with its two questions about the policy answered: whether it
    proposes ``whole`` sequences and whether it ``counts`` its decisions outside its support (an
    ``isinstance`` against a runtime protocol costs about 20 µs: a solver asks once)."""
    sc = model.scenario
    outside = policy.out_of_support if counts else 0
    if whole:
        U = policy.act_sequence(x_qs, x_ref, None if masks is None else masks[0])
        if counts and policy.out_of_support > outside:
            return None
        return U if masks is None else np.where(masks, U, 0).astype(np.int8)
    U = np.zeros((model.N, model.m), np.int8)
    xi, rho = np.asarray(x_qs, float), np.asarray(x_ref, float)
    for j in range(model.N):
        mask = None if masks is None else masks[j]
        U[j] = policy.act_pattern(xi, rho, mask)
        if j == 0 and counts and policy.out_of_support > outside:
            return None
        xi = sc.Ad @ xi + sc.Bd @ U[j]
        rho = sc.Phi @ rho
    return U


class GuidedSolver(Solver):
    """A learned proposal as the exact search's incumbent (see the module docs).

    Parameters
    ----------
    model : HorizonModel
    guide : policy
        Anything with ``act_pattern(x_qs, x_ref, available)`` for this scenario; ``in_support`` is used
        where it has one.
    exact : str
        The registered solver that proves (default ``exact``); it must take a ``warm_start``.
    """

    name = "guided"

    def __init__(self, model: HorizonModel, guide: PatternPolicy | None = None, exact: str = "exact") -> None:
        super().__init__(model)
        if not isinstance(guide, PatternPolicy):
            raise MpcqInputError(
                "solver 'guided' needs a policy to propose moves: MPC(..., solver='guided', guide=policy)"
            )
        if guide.scenario.fingerprint != model.scenario.fingerprint:
            raise MpcqInputError(
                f"the guide controls scenario '{guide.scenario.name}', not '{model.scenario.name}'"
            )
        if exact == "guided":
            raise MpcqInputError("solver 'guided' needs an exact solver to prove with, not itself")
        self.guide = guide
        self.exact = solver_factory(exact)(model)
        self.name = f"guided({self.exact.name})"
        self.stats = {"solves": 0, "proposed": 0, "deferred": 0, "proposal_optimal": 0, "first_optimal": 0}
        # outside the guide's training inputs its proposal is a guess: defer to the exact search. A
        # guide that counts its decisions outside (mpcq's policies, inside their compiled call) says
        # so through its count; another is asked first
        self._counts = isinstance(guide, SupportAware)
        self._whole = _proposes_sequences(guide, model)
        # J of a sequence in the least-squares form (one small product) instead of a rollout: the
        # rollout cost more than the proposal saved
        self._form = least_squares_form(model) if model.scenario.standard else None

    def _cost(self, x_qs, x_ref, U: np.ndarray) -> float:
        if self._form is None:
            return float(self.model.cost(x_qs, x_ref, U))

        form = self._form
        xq, xr = np.asarray(x_qs, float), np.asarray(x_ref, float)
        e0 = xq - xr
        flat = np.ascontiguousarray(U, dtype=float).ravel()
        root = (form.root_index, form.root_value)
        value = least_squares_value(form.At, *root, form.offset, form.d, xq, xr, flat)
        return float(e0 @ self.model.scenario.Q @ e0 + value)

    def _defer(self, x_qs, x_ref, masks, deadline: Deadline, warm_start) -> RawSolution:
        self.stats["deferred"] += 1
        return self.exact.solve(x_qs, x_ref, masks, deadline, warm_start)

    @property
    def proposal_optimal_rate(self) -> float:
        """The fraction of proposals (made in support and proven) that were already optimal."""
        return self.stats["proposal_optimal"] / max(self.stats["proposed"], 1)

    def solve(self, x_qs, x_ref, masks, deadline: Deadline, warm_start=None) -> RawSolution:
        model = self.model
        self.stats["solves"] += 1
        proposal = _propose(self.guide, model, x_qs, x_ref, masks, self._whole, self._counts)
        if proposal is None:
            return self._defer(x_qs, x_ref, masks, deadline, warm_start)
        incumbent = proposal
        proposal_cost = self._cost(x_qs, x_ref, proposal)
        if warm_start is not None and self._cost(x_qs, x_ref, warm_start) < proposal_cost:
            incumbent = warm_start
        raw = self.exact.solve(x_qs, x_ref, masks, deadline, incumbent)
        if raw.status == OPTIMAL:
            self.stats["proposed"] += 1
            if raw.cost is None:
                raw.cost = self._cost(x_qs, x_ref, raw.u)  # MPC takes it as computed
            best = raw.cost
            self.stats["proposal_optimal"] += int(proposal_cost <= best + tie_tolerance(best))
            self.stats["first_optimal"] += int(np.array_equal(proposal[0], raw.u[0]))
        return raw
