"""The closed-loop engine: a controller decides, the plant steps, the run is recorded.

One engine serves every closed loop of mpcq: :func:`simulate` (emulation and tracking runs), dataset
generation (many loops in lockstep), the drives (:mod:`mpcq.evaluate.drives`, timed per decision),
and the gymnasium environment, which applies its agent's labels through :func:`label_decision` and
advances a :class:`LoopState`.

A step, for an emulation scenario: the controller sees ``(x_qs, x_ref)`` (and ``u_prev``, the last
pattern, where switching terms make the decision depend on it), the quantised system advances by
``x_qs ← Ad x_qs + Bd u + w`` with the pattern ``u`` it chose and the system to emulate by
``x_ref ← Φ x_ref`` (:class:`~mpcq.loop.plant.Plant`). For a tracking scenario the controller sees
the reference window ``r_k .. r_{k+N}`` instead of ``x_ref``. Any policy drives the loop
(:class:`~mpcq.core.policy.PatternPolicy`): the exact MPC through :class:`RecedingHorizon` (its
shifted previous sequence as the next warm start), a learned one through :class:`PolicyController`
(a label is applied with its cheapest available pattern).

Examples
--------
>>> import numpy as np, mpcq
>>> sc = mpcq.load_scenario("paper")
>>> traj = mpcq.simulate(sc, mpcq.MPC(sc, horizon=2), x0=[1.0, 0.0], steps=5)
>>> traj.x_qs.shape, traj.labels.shape
((6, 2), (5,))
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from mpcq.common.checks import as_state
from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.core.policy import ModelAware, PatternPolicy, SequencePolicy
from mpcq.core.scenario import Scenario
from mpcq.loop.dropout import as_dropout
from mpcq.loop.mpc import MPC
from mpcq.loop.observer import Observer, covariance
from mpcq.loop.plant import ModelSchedule, Plant, StepModel
from mpcq.solvers.status import INFEASIBLE, POLICY

__all__ = [
    "Controller",
    "Decision",
    "LoopState",
    "PlanController",
    "PolicyController",
    "RecedingHorizon",
    "Trajectory",
    "controller_for",
    "held_pattern",
    "label_decision",
    "plans_ahead",
    "shifted_plan",
    "simulate",
    "total_cost",
]


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    x_ref, x_qs : ndarray (T+1, n)
        The emulated LTI trajectory and the quantised one (``x_ref`` is None for a tracking
        scenario, whose run follows ``reference`` instead).
    labels : ndarray (T,)
        Labels applied (-1 where the scenario's patterns cannot be enumerated).
    patterns : ndarray (T, m) int8
        Patterns applied.
    masks : ndarray (T, m) bool or None
        Available channels per step (``None`` without dropout).
    status : list of str
        Solver status per step (``"policy"`` for a learned policy).
    reference : ndarray (T+1, p) or None
        The output reference r_k followed, for a tracking scenario.
    C : ndarray (p, n) or None
        The output matrix the reference is compared through (with ``reference``).
    decision_times : ndarray (T,) or None
        Wall-clock seconds of each decision, for a run made with ``timed=True``.
    x_hat : ndarray (T+1, n) or None
        With an observer: the estimate each decision used (its last row: the prediction after the
        last move).
    """

    x_ref: np.ndarray | None
    x_qs: np.ndarray
    labels: np.ndarray
    patterns: np.ndarray
    masks: np.ndarray | None
    status: list
    reference: np.ndarray | None = None
    C: np.ndarray | None = None
    decision_times: np.ndarray | None = None
    x_hat: np.ndarray | None = None

    @property
    def estimate_errors(self) -> np.ndarray | None:
        """``x_qs − x_hat`` per step (T+1, n), for a run with an observer."""
        return None if self.x_hat is None else self.x_qs - self.x_hat

    @property
    def errors(self) -> np.ndarray:
        """``e = x_ref − x_qs`` per step, (T+1, n); for a tracking run ``r_k − C x_qs(k)``, (T+1, p)."""
        if self.reference is not None:
            return self.reference - self.x_qs @ self.C.T
        return self.x_ref - self.x_qs

    @property
    def tracking_cost(self) -> float:
        """``Σ_k ‖e_k‖²`` over the run (k = 1..T, after each move)."""
        return float(np.sum(self.errors[1:] ** 2))


def total_cost(runs: list[Trajectory]) -> float:
    """``Σ‖e‖²`` summed over closed-loop runs (the paper's metric ``G``)."""
    return float(sum(run.tracking_cost for run in runs))


# ---------------------------------------------------------------------- the loop's state
class LoopState:
    """The state of one closed loop (``x_qs`` (n,)) or of ``B`` loops in lockstep (``x_qs`` (B, n))
    between decisions: the quantised state, the emulated one (None for a tracking scenario), the last
    pattern ``u_prev`` (0 before the first move) and the step count ``k``; with a ``schedule``
    (a model that moves, one loop) the plant steps with the model of step ``k``."""

    def __init__(
        self,
        plant: Plant,
        x_qs: np.ndarray,
        x_ref: np.ndarray | None = None,
        schedule: ModelSchedule | None = None,
    ) -> None:
        self.plant = plant
        self.x_qs = x_qs
        self.x_ref = x_ref
        self.u_prev = np.zeros((*x_qs.shape[:-1], plant.scenario.m), dtype=np.int8)
        self.k = 0
        self.schedule = schedule
        #: the solve keywords ``Ad``, ``Bd``, ``w`` of this step's prediction (empty for a fixed
        #: model), set by :meth:`look_ahead`, and an observer's ``disturbance`` preview
        self.prediction: dict[str, np.ndarray] = {}
        #: what the controller sees of ``x_qs``: an observer's estimate (None: the state itself)
        self.estimate: np.ndarray | None = None

    @property
    def seen(self) -> np.ndarray:
        """The state the controller decides from: the estimate where an observer runs, else ``x_qs``."""
        return self.x_qs if self.estimate is None else self.estimate

    def look_ahead(self) -> None:
        """Set :attr:`prediction` to the schedule's stages ``k .. k+N-1`` (before the decision, and
        outside its timing: the model is the plant's, not the controller's work)."""
        if self.schedule is not None:
            self.prediction = self.schedule.stages(self.k)

    def advance(self, pattern: np.ndarray, model: StepModel | None = None) -> None:
        """Apply ``pattern`` (m,) (or (B, m)): one plant step of both systems, with the schedule's
        model of the step, or ``model`` (loops in lockstep whose models each move their own way,
        ``Bd`` (B, n, m): a dataset's trajectories at other rotor angles)."""
        if model is None and self.schedule is not None:
            model = self.schedule.at(self.k)
        self.x_qs = self.plant.step(self.x_qs, pattern, model)
        if self.x_ref is not None:
            self.x_ref = self.plant.reference_step(self.x_ref)
        self.u_prev = np.asarray(pattern, dtype=np.int8)
        self.k += 1


class Decision(NamedTuple):
    """A controller's move at one step: the pattern applied, its label (-1 where the patterns
    cannot be enumerated) and the status (a solver's, or ``"policy"``)."""

    pattern: np.ndarray
    label: int
    status: str


def held_pattern(u_prev: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The move when step limits admit no sequence: every channel holds its level, a dropped one
    goes to 0 (a transition every step limit allows)."""
    return u_prev if mask is None else np.where(mask, u_prev, 0).astype(np.int8)


def label_decision(scenario: Scenario, label: int, mask: np.ndarray | None) -> np.ndarray:
    """The pattern (m,) int8 that applies direction ``label`` under ``mask``: its cheapest available
    pattern; a label the mask makes unavailable is refused."""
    al = scenario.alphabet(mask)
    try:
        return al.patterns[al.position(label)]
    except KeyError:
        raise ValueError(f"the policy chose direction {label}, unavailable under the mask") from None


def _label_of(scenario: Scenario, pattern: np.ndarray) -> int:
    if not scenario.enumerable:
        return -1
    return int(scenario.alphabet().label_of_pattern(pattern))


@runtime_checkable
class Controller(Protocol):
    """What the engine asks at each step: a :class:`Decision` for the loop's state, the channel
    ``mask`` of the step and, for a tracking scenario, the reference ``window`` r_k..r_{k+N}."""

    horizon: int

    def reset(self) -> None:
        """Forget what the last run left (a warm start) before a new one."""
        ...

    def decide(self, state: LoopState, mask: np.ndarray | None, window: np.ndarray | None) -> Decision:
        """The move at this step."""
        ...


def shifted_plan(plan: np.ndarray, hold_last: bool = False) -> np.ndarray:
    """The next step's warm start from this step's plan (N, m): its steps 1.. moved up one, then
    "do nothing" (0), or with ``hold_last`` the last pattern again (a transition every step limit
    allows)."""
    shifted = np.empty_like(plan)  # filled in place: a third of vstack's time on a decision's path
    shifted[:-1] = plan[1:]
    shifted[-1] = plan[-1] if hold_last else 0
    return shifted


def _policy_decision(sc: Scenario, pattern: np.ndarray, mask: np.ndarray | None) -> Decision:
    """A policy's pattern as the step's decision, refused if it uses a channel the mask dropped."""
    if mask is not None and np.any(pattern[~mask] != 0):
        raise ValueError("the policy used a dropped channel")
    return Decision(pattern, _label_of(sc, pattern), POLICY)


class RecedingHorizon:
    """The exact MPC in closed loop: solve, apply ``u_0``, and hand the next solve the previous
    sequence shifted by one step as its incumbent (then "do nothing", or, with switching terms,
    hold the last pattern: a transition every step limit allows). Where step limits and a dropout
    admit no sequence the channels hold or drop (:func:`held_pattern`).

    ``warm_start`` defaults to emulation runs only: on the general class's tracking problems the
    search needs a few dozen nodes and evaluating an incumbent costs more than it saves.
    """

    def __init__(self, mpc: MPC, warm_start: bool | None = None) -> None:
        self.mpc = mpc
        self.horizon = mpc.horizon
        sc = mpc.scenario
        self._warm_start = not sc.tracking if warm_start is None else warm_start
        self._switching = sc.switching
        self._warm: np.ndarray | None = None

    def reset(self) -> None:
        self._warm = None

    def decide(self, state: LoopState, mask: np.ndarray | None, window: np.ndarray | None) -> Decision:
        sc = self.mpc.scenario
        model = state.prediction
        if window is not None:
            sol = self.mpc.solve(
                state.seen, None, available=mask, reference=window, u_prev=state.u_prev, **model
            )
        elif self._switching:
            sol = self.mpc.solve(state.seen, state.x_ref, available=mask, warm_start=self._warm,
                                 u_prev=state.u_prev, **model)  # fmt: skip
        else:
            sol = self.mpc.solve(state.seen, state.x_ref, available=mask, warm_start=self._warm, **model)
        if sol.status == INFEASIBLE:  # the step limits cannot follow a dropout: channels hold or drop
            self._warm = None
            pattern = held_pattern(state.u_prev, mask)
            return Decision(pattern, _label_of(sc, pattern), sol.status)
        if self._warm_start:
            self._warm = shifted_plan(sol.u, hold_last=self._switching)
        return Decision(sol.u[0], sol.first, sol.status)


class PolicyController:
    """A learned (or any) policy in closed loop: a label is applied with its cheapest available
    pattern, a pattern policy's pattern as it is; the general class's ``u_prev`` and reference
    window are passed where the scenario has them."""

    def __init__(self, policy: PatternPolicy) -> None:
        self.policy = policy
        self.horizon = policy.horizon
        sc = policy.scenario
        self._switching = sc.switching
        self._labels = policy.has_labels
        # asked once: an isinstance against a runtime protocol costs about 20 µs a step
        self._takes_model = isinstance(policy, ModelAware) and policy.takes_model

    def reset(self) -> None:
        pass

    def decide(self, state: LoopState, mask: np.ndarray | None, window: np.ndarray | None) -> Decision:
        sc = self.policy.scenario
        general: dict[str, Any] = dict(state.prediction)
        if general and not self._takes_model:
            raise MpcqInputError(
                f"policy {self.policy.description} predicts with its scenario's fixed model; a loop "
                "whose model moves needs the exact MPC, or a policy trained on the moving parameter"
            )
        if self._switching or window is not None:
            general["u_prev"] = state.u_prev
        if window is not None:
            general["reference"] = window
        if self._labels:
            label = int(self.policy.act(state.seen, state.x_ref, mask, **general))
            return Decision(label_decision(sc, label, mask), label, POLICY)
        pattern = np.asarray(self.policy.act_pattern(state.seen, state.x_ref, mask, **general), np.int8)
        return _policy_decision(sc, pattern, mask)


class PlanController(PolicyController):
    """A policy that decides by searching a whole plan (a :class:`~mpcq.core.policy.SequencePolicy`
    whose ``warm_starts`` is true) in closed loop: as the exact MPC's :class:`RecedingHorizon`, each
    search starts from the previous plan shifted by one step (then 0), besides the policy's own
    start (measured with and without, per training seed, in benchmarks/results/learning_at_scale.md).
    Steps whose decision needs the general class's keywords (a reference window, a model that
    moves) are decided as :class:`PolicyController` decides them, without a plan."""

    def __init__(self, policy: SequencePolicy) -> None:
        super().__init__(policy)
        self._plan: SequencePolicy = policy
        self._warm: np.ndarray | None = None

    def reset(self) -> None:
        self._warm = None

    def decide(self, state: LoopState, mask: np.ndarray | None, window: np.ndarray | None) -> Decision:
        if window is not None or state.prediction or self._switching:
            self._warm = None
            return super().decide(state, mask, window)
        plan = np.asarray(
            self._plan.act_sequence(state.seen, state.x_ref, mask, warm_start=self._warm), np.int8
        )
        self._warm = shifted_plan(plan)
        return _policy_decision(self.policy.scenario, plan[0], mask)


def controller_for(policy: PatternPolicy | Controller) -> Controller:
    """The engine's :class:`Controller` for ``policy``: the MPC's :class:`RecedingHorizon`, a
    :class:`PlanController` for a policy whose plans take a warm start, a :class:`PolicyController`
    for any other policy, a controller as it is."""
    if isinstance(policy, MPC):
        return RecedingHorizon(policy)
    if isinstance(policy, Controller):
        return policy
    if plans_ahead(policy):
        return PlanController(policy)
    return PolicyController(policy)


def plans_ahead(policy: object) -> bool:
    """Whether ``policy`` decides in closed loop by plans that the next step's search starts from
    (a :class:`~mpcq.core.policy.SequencePolicy` whose ``warm_starts`` is true, over more than one
    step): what :func:`controller_for` gives a :class:`PlanController`, and dataset generation's
    driven trajectories carry a plan for."""
    return isinstance(policy, SequencePolicy) and policy.warm_starts and policy.horizon > 1


# ---------------------------------------------------------------------- one run
def _reference_rows(sc: Scenario, reference: Any, count: int) -> np.ndarray:
    """``r_0 .. r_{count-1}`` (count, p) from an array or a callable, checked."""
    if reference is None:
        raise MpcqInputError(
            f"scenario '{sc.name}' is a tracking scenario (no H to emulate): give simulate() a "
            f"`reference`, ({count}, {sc.p}) rows r_k or a function k -> r_k"
        )
    rows = np.array([reference(k) for k in range(count)], dtype=float) if callable(reference) else None
    if rows is None:
        rows = np.asarray(reference, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != sc.p or len(rows) < count:
        raise MpcqInputError(
            f"`reference` must hold at least {count} rows of {sc.p} outputs (steps + horizon), got "
            f"{rows.shape}"
        )
    if not np.all(np.isfinite(rows)):
        raise MpcqInputError("`reference` contains NaN or infinite entries")
    return rows[:count]


def simulate(
    scenario: Scenario | str,
    policy: PatternPolicy | Controller,
    x0: Any,
    steps: int,
    *,
    x_qs0: Any = None,
    dropout: Any = None,
    seed: int = 0,
    reference: Any = None,
    timed: bool = False,
    progress: Callable[[int, int], None] | None = None,
    model: Callable[[int], StepModel] | None = None,
    observer: Observer | None = None,
    measurement_noise: Any = None,
    process_noise: Any = None,
) -> Trajectory:
    """Run ``policy`` closed loop for ``steps`` steps from ``x0``.

    A tracking scenario (no ``H``) follows ``reference`` instead of an emulated system: ``x0`` is
    then its initial state, and at step ``k`` the controller sees ``r_k .. r_{k+N}``.

    Parameters
    ----------
    scenario : Scenario or str
    policy : PatternPolicy or Controller
        The exact :class:`~mpcq.loop.mpc.MPC`, any learned policy, or a :class:`Controller`.
    x0 : array (n,)
        Initial state of the system to emulate (and of the quantised one unless ``x_qs0``).
    steps : int
    x_qs0 : array (n,), optional
        A different initial quantised state.
    dropout : int, float or ChannelDropout, optional
        Channels dropped at random each step (int: how many; float: probability per channel).
    seed : int
        Seed of the dropout draws and (a separate stream) of the noise.
    reference : array (steps + N, p) or callable, optional
        A tracking scenario's output reference: ``r_0 .. r_{steps+N-1}`` as rows (``N`` the
        controller's horizon), or ``reference(k) -> (p,)``. Required for a tracking scenario; given
        for an emulation scenario, the run tracks it instead of ``C Φ^k x0``.
    timed : bool
        Record each decision's wall-clock time (``Trajectory.decision_times``).
    progress : callable(done, total), optional
        Called every 100 steps and at the end.
    model : callable(k) -> (Ad, Bd, w), optional
        A model that moves (docs/design.md §7): the plant's at step ``k``, each entry the scenario's
        shape or None (the scenario's own). The plant steps with it and the controller at step
        ``k`` predicts with the stages ``k .. k+N-1`` (:class:`~mpcq.loop.plant.ModelSchedule`).
    observer : Observer, optional
        Output feedback (docs/design.md §9): each step measures ``y = Cm x_qs + v``, the observer
        corrects its estimate, the controller decides from the estimate (and, with a disturbance
        model, the estimated disturbance as its preview), and the observer predicts with the
        applied pattern and the step's model. It is reset to its own prior first.
    measurement_noise : covariance (p_m × p_m, or its diagonal of variances), optional
        ``v ~ N(0, V)`` on each measurement (needs an observer).
    process_noise : covariance (n × n, or its diagonal), optional
        ``w_k ~ N(0, W)`` added to the plant after each step (with or without an observer).
    """
    sc = load_scenario(scenario)
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise MpcqInputError(f"`steps` must be a positive integer, got {steps!r}")
    controller = controller_for(policy)
    controller.reset()
    tracking = sc.tracking or reference is not None
    N = controller.horizon
    refs = _reference_rows(sc, reference, steps + N) if tracking else None
    x_start = as_state(x0, sc.n, "x0")
    schedule = None if model is None else ModelSchedule(sc, model, N)
    if tracking:
        state = LoopState(Plant(sc), x_start, schedule=schedule)
    else:
        x_qs = x_start.copy() if x_qs0 is None else as_state(x_qs0, sc.n, "x_qs0")
        state = LoopState(Plant(sc), x_qs, x_start, schedule)
    drop = as_dropout(dropout)
    rng = np.random.default_rng(seed)
    noise = _Noise(sc, observer, measurement_noise, process_noise, seed)
    estimates: list[np.ndarray] = []
    states, refs_seen = [state.x_qs], [state.x_ref]
    labels, patterns, masks, status = [], [], [], []
    times = np.zeros(steps) if timed else None
    for k in range(steps):
        mask = drop.sample(rng, sc.m) if drop.active else None
        window = None
        if refs is not None:
            window = refs[k : k + N + 1] if N + 1 + k <= len(refs) else refs[-(N + 1) :]
        state.look_ahead()
        if observer is not None:
            state.estimate = observer.correct(noise.measure(state.x_qs))
            estimates.append(state.estimate)
            if observer.disturbance is not None:
                state.prediction = {**state.prediction, "disturbance": observer.preview(N)}
        start = time.perf_counter() if timed else 0.0
        decision = controller.decide(state, mask, window)
        if timed:
            times[k] = time.perf_counter() - start
        pattern = np.asarray(decision.pattern, dtype=np.int8)
        if observer is not None:
            # the step's model as the function gives it: the observer's own scenario for the rest
            Ad, Bd, w = (None, None, None) if state.schedule is None else state.schedule.given(state.k)
            observer.predict(pattern, Ad=Ad, Bd=Bd, w=w)
        state.advance(pattern)
        if noise.process is not None:
            state.x_qs = state.x_qs + noise.disturb()
        states.append(state.x_qs)
        refs_seen.append(state.x_ref)
        labels.append(decision.label)
        patterns.append(pattern)
        status.append(decision.status)
        masks.append(np.ones(sc.m, bool) if mask is None else mask)
        if progress is not None and ((k + 1) % 100 == 0 or k + 1 == steps):
            progress(k + 1, steps)
    return Trajectory(
        x_ref=None if tracking else np.array(refs_seen),
        x_qs=np.array(states),
        labels=np.array(labels, dtype=np.int64),
        patterns=np.array(patterns, dtype=np.int8).reshape(steps, sc.m),
        masks=np.array(masks) if drop.active else None,
        status=status,
        reference=None if refs is None else refs[: steps + 1],
        C=sc.Cmat if tracking else None,
        decision_times=times,
        x_hat=None if observer is None else np.array([*estimates, observer.x_hat]),
    )


class _Noise:
    """The noise of one run: measurements through the observer's ``Cm`` with covariance ``V``,
    process noise with covariance ``W`` (each drawn through a square root of its covariance), each
    from a stream of its own (the dropout draws stay those of ``seed``)."""

    def __init__(self, sc: Scenario, observer: Observer | None, V: Any, W: Any, seed: int) -> None:
        if V is not None and observer is None:
            raise MpcqInputError("`measurement_noise` needs an `observer` (its Cm says what is measured)")
        # the observer's model may differ from the plant's (a robustness study), its sizes may not
        if observer is not None and observer.Cm.shape[1] != sc.n:
            raise MpcqInputError(
                f"the observer measures {observer.Cm.shape[1]} states, scenario '{sc.name}' has {sc.n}"
            )
        # one stream each, so a full-state run with the same seed sees the same process noise
        self.measure_rng = np.random.default_rng([seed, 9, 0])
        self.process_rng = np.random.default_rng([seed, 9, 1])
        self.Cm = None if observer is None else observer.Cm
        self.measure_root = None if V is None else _root(covariance(V, self.Cm.shape[0], "measurement_noise"))
        self.process = None if W is None else _root(covariance(W, sc.n, "process_noise"))
        if observer is not None:
            observer.reset()  # from its own prior, as every run

    def measure(self, x: np.ndarray) -> np.ndarray:
        y = self.Cm @ x
        if self.measure_root is not None:
            y = y + self.measure_root @ self.measure_rng.standard_normal(len(y))
        return y

    def disturb(self) -> np.ndarray:
        return self.process @ self.process_rng.standard_normal(self.process.shape[0])


def _root(cov: np.ndarray) -> np.ndarray:
    """A square root ``F`` with ``F Fᵀ = cov`` (semidefinite allowed)."""
    vals, vecs = np.linalg.eigh(cov)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))
