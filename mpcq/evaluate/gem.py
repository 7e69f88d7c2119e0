"""gym-electric-motor as a client: mpcq's exact MPC (or any controller) closes the loop on its
finite-set current-control environments, with the model built from the environment's own motor,
converter, supply and sampling time (``pip install mpcq[gem]``).

Two environments are understood (docs/design.md §7):

* ``Finite-CC-PMSM-v0`` (and any PMSM on a ``FiniteB6BridgeConverter``): states ``i_d, i_q``; the
  three legs ``s ∈ {0, 1}³`` (action ``4 s_a + 2 s_b + s_c``); the model is
  :mod:`~mpcq.core.scenarios.pmsm_drive`'s at the environment's speed, with ``Bd`` turned to each
  stage's rotor angle (the solve's ``Ad``, ``Bd``, ``w`` are rebuilt from the measured speed and
  angle every step);
* ``Finite-CC-PermExDc-v0`` (a permanently excited DC motor on a ``FiniteFourQuadrantConverter``):
  the armature current ``i``, one channel ``u ∈ {−1, 0, 1}`` (actions 2, 0, 1), ``w`` from the
  measured speed's back EMF.

:func:`run_gem` runs ``steps`` steps from ``env.reset(seed=...)`` and returns a :class:`GemRun`: RMS
current error, THD of the phase currents (over whole electrical periods, where the reference is
constant and the speed fixed), switching frequency per device, decision times, statuses and whether
the environment ever ended the episode (a limit violated). :class:`GemOneStep` is the baseline:
gym-electric-motor's own one-step enumeration, every action predicted one step ahead with the
environment's motor equations (``electrical_ode``, explicit Euler) and the closest to the reference
applied.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.pmsm_drive import PmsmParameters, dq_model, pmsm_model
from mpcq.evaluate.drives import thd_percent
from mpcq.loop.mpc import MPC
from mpcq.solvers.status import OPTIMAL, POLICY

__all__ = [
    "GemController",
    "GemDecision",
    "GemMPC",
    "GemOneStep",
    "GemPlant",
    "GemRun",
    "gem_plant",
    "make_env",
    "run_gem",
]

SCHEMA = "mpcq-gem-run/1"


def make_env(env_id: str, *, speed: float | None = None, reference: Any = None, **kwargs: Any):
    """``gym_electric_motor.make(env_id)`` with, optionally, a constant mechanical ``speed`` (rad/s,
    a ``ConstantSpeedLoad``) and constant current references (``reference``: the normalised values,
    ``(i_sd, i_sq)`` for a PMSM, ``(i,)`` for a DC motor), as THD needs a steady sinusoid."""
    import gym_electric_motor as gem
    from gym_electric_motor.physical_systems.mechanical_loads import ConstantSpeedLoad
    from gym_electric_motor.reference_generators import ConstReferenceGenerator, MultipleReferenceGenerator

    if speed is not None:
        kwargs["load"] = ConstantSpeedLoad(omega_fixed=float(speed))
    if reference is not None:
        names = ("i_sd", "i_sq") if "PMSM" in env_id else ("i",)
        values = np.atleast_1d(np.asarray(reference, dtype=float))
        if values.shape != (len(names),):
            raise MpcqInputError(f"`reference` for {env_id} holds {len(names)} normalised values {names}")
        subs = [ConstReferenceGenerator(name, float(v)) for name, v in zip(names, values, strict=True)]
        kwargs["reference_generator"] = subs[0] if len(subs) == 1 else MultipleReferenceGenerator(subs)
    return gem.make(env_id, **kwargs)


@dataclass(frozen=True)
class GemPlant:
    """What mpcq reads of a gym-electric-motor environment: the scenario built from its parameters,
    how to read the currents, reference, speed and angle from its (normalised) state, and how a
    pattern maps to its action."""

    kind: str  #: "pmsm" or "dc"
    scenario: Scenario
    tau: float
    limits: np.ndarray  #: the environment's state limits (its states are normalised by them)
    current_index: np.ndarray  #: positions of the controlled currents in the state
    reference_limits: np.ndarray  #: the references' normalisation
    omega_index: int
    epsilon_index: int  #: -1 for a DC motor
    phase_index: np.ndarray  #: positions of i_a, i_b, i_c (empty for a DC motor)
    actions: dict  #: pattern (tuple) -> action
    params: PmsmParameters | None  #: the PMSM's data (None for a DC motor)
    dc: tuple = ()  #: (r_a, l_a, psi_e, u_sup) of a DC motor

    def currents(self, state: np.ndarray) -> np.ndarray:
        return state[self.current_index] * self.limits[self.current_index]

    def reference(self, ref: np.ndarray) -> np.ndarray:
        return np.asarray(ref, dtype=float) * self.reference_limits

    def speed(self, state: np.ndarray) -> float:
        return float(state[self.omega_index] * self.limits[self.omega_index])

    def angle(self, state: np.ndarray) -> float:
        return float(state[self.epsilon_index] * self.limits[self.epsilon_index])

    def stages(self, state: np.ndarray, horizon: int) -> dict[str, np.ndarray]:
        """The solve's model at the measured speed (and angle): ``Ad``, ``Bd``, ``w`` (per stage for
        a PMSM, whose bridge turns ``ω τ`` each step)."""
        omega = self.speed(state)
        if self.kind == "pmsm":
            Ad, _, w = dq_model(self.params, omega)
            step = self.params.pole_pairs * omega * self.tau
            Bd = pmsm_model(self.params, self.angle(state) + step * np.arange(horizon), omega)
            return {"Ad": Ad, "Bd": Bd, "w": w}
        r_a, l_a, psi_e, _ = self.dc
        gain = -np.expm1(-r_a / l_a * self.tau) / r_a  # ∫ e^{-R s / L} ds / L over the step
        return {"w": np.array([-psi_e * omega * gain])}


def gem_plant(env: Any, switching_weight: float | None = None) -> GemPlant:
    """The :class:`GemPlant` of ``env`` (a PMSM on a B6 bridge, or a permanently excited DC motor on
    a four-quadrant converter), its scenario's switching weight ``switching_weight`` (A² per leg
    transition; default 30 for the PMSM, 3 for the DC motor)."""
    ps = env.unwrapped.physical_system
    motor, converter = type(ps.electrical_motor).__name__, type(ps.converter).__name__
    mp = ps.electrical_motor.motor_parameter
    names = list(ps.state_names)
    limits = np.asarray(ps.limits, dtype=float)
    u_sup = float(ps.supply.u_nominal)
    tau = float(ps.tau)
    ref_names = env.unwrapped.reference_generator.reference_names
    if motor == "PermanentMagnetSynchronousMotor" and converter == "FiniteB6BridgeConverter":
        params = PmsmParameters(
            pole_pairs=int(mp["p"]), Ld=mp["l_d"], Lq=mp["l_q"], Rs=mp["r_s"], psi_p=mp["psi_p"], Vdc=u_sup,
            tau=tau, switching_weight=30.0 if switching_weight is None else switching_weight,
        )  # fmt: skip
        Ad, _, w = dq_model(params, 0.0)
        sc = Scenario.from_matrices(
            name="gem-pmsm", Ad=Ad,
            Bd=pmsm_model(params, np.zeros(1))[0], w=w, h=tau, P=np.eye(2), Q=np.eye(2), R=np.zeros((3, 3)),
            allow_singular_R=True, time_varying=True, levels=[0, 1], S1=np.full(3, params.switching_weight),
        )  # fmt: skip
        actions = {(a >> 2 & 1, a >> 1 & 1, a & 1): a for a in range(8)}
        currents = ["i_sd", "i_sq"]
        return GemPlant(
            "pmsm", sc, tau, limits, _indices(names, currents),
            _ref_limits(ref_names, currents, names, limits),
            names.index("omega"), names.index("epsilon"), _indices(names, ["i_a", "i_b", "i_c"]), actions,
            params,
        )  # fmt: skip
    if motor == "DcPermanentlyExcitedMotor" and converter == "FiniteFourQuadrantConverter":
        r_a, l_a, psi_e = float(mp["r_a"]), float(mp["l_a"]), float(mp["psi_e"])
        decay = np.exp(-r_a / l_a * tau)
        gain = -np.expm1(-r_a / l_a * tau) / r_a
        weight = 3.0 if switching_weight is None else switching_weight
        sc = Scenario.from_matrices(
            name="gem-dc", Ad=[[decay]], Bd=[[u_sup * gain]], h=tau, P=[[1.0]], Q=[[1.0]], R=[[0.0]],
            levels=[-1, 0, 1], S1=[weight],
        )  # fmt: skip
        return GemPlant(
            "dc", sc, tau, limits, _indices(names, ["i"]), _ref_limits(ref_names, ["i"], names, limits),
            names.index("omega"), -1, np.zeros(0, dtype=int), {(1,): 1, (0,): 0, (-1,): 2}, None,
            (r_a, l_a, psi_e, u_sup),
        )  # fmt: skip
    raise MpcqInputError(
        f"mpcq's gym-electric-motor adapter takes a PMSM on a FiniteB6BridgeConverter or a permanently "
        f"excited DC motor on a FiniteFourQuadrantConverter, got {motor} on {converter}"
    )


def _indices(names: list[str], wanted: list[str]) -> np.ndarray:
    return np.array([names.index(name) for name in wanted])


def _ref_limits(ref_names, currents, names, limits) -> np.ndarray:
    """The normalisation of the references, which must be the ``currents`` in that order."""
    # gym-electric-motor 3.0 lists a MultipleReferenceGenerator of ConstReferenceGenerators by the
    # characters of their names: compare the names joined
    joined = ref_names if isinstance(ref_names, str) else "".join(ref_names)
    if joined != "".join(currents):
        raise MpcqInputError(
            f"the environment references {ref_names!r}; the adapter tracks {currents} (in that order)"
        )
    return limits[_indices(names, currents)]


class GemDecision(NamedTuple):
    """A controller's move: the pattern, the status (a solver's, or ``"policy"``) and the seconds
    its solver (or search) took, without reading the model from the environment."""

    pattern: np.ndarray
    status: str
    solve_time: float


class GemController(Protocol):
    """A controller of a :class:`GemPlant`: the pattern for the measured state and reference."""

    plant: GemPlant
    description: str

    def decide(self, state: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> GemDecision:
        """The move for the environment's normalised ``state``, the reference currents (A) and the
        pattern applied before."""
        ...


class GemMPC:
    """mpcq's exact MPC on the environment: the reference held over the horizon, ``u_prev`` the
    applied pattern, the model rebuilt from the measured speed and angle at every step."""

    def __init__(self, plant: GemPlant, horizon: int, solver: str = "exact", time_limit: float | None = None):
        self.plant = plant
        self.mpc = MPC(plant.scenario, horizon, solver=solver, time_limit=time_limit)
        self.description = f"mpcq {self.mpc.method} MPC N = {horizon}"

    def decide(self, state: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> GemDecision:
        N = self.mpc.horizon
        x = self.plant.currents(state)
        sol = self.mpc.solve(
            x, reference=np.tile(reference, (N + 1, 1)), u_prev=u_prev, **self.plant.stages(state, N)
        )
        return GemDecision(sol.u[0], sol.status, sol.solve_time)


class GemOneStep:
    """gym-electric-motor's own one-step enumeration: each action's next current by one explicit
    Euler step of the environment's ``electrical_ode`` (its voltages through its converter's levels
    and ``abc_to_dq_space``), the closest to the reference applied."""

    description = "one-step enumeration (gym-electric-motor's motor model)"

    def __init__(self, env: Any, plant: GemPlant) -> None:
        self.plant = plant
        self._ps = env.unwrapped.physical_system
        self._patterns = [np.array(p) for p in plant.actions]

    def decide(self, state: np.ndarray, reference: np.ndarray, u_prev: np.ndarray) -> GemDecision:
        start = time.perf_counter()
        plant, ps = self.plant, self._ps
        i = plant.currents(state)
        omega = plant.speed(state)
        motor = ps.electrical_motor
        best, best_err = None, np.inf
        for pattern in self._patterns:
            if plant.kind == "pmsm":
                eps = plant.angle(state)
                u_abc = (pattern - 0.5) * plant.params.Vdc
                u_dq = ps.abc_to_dq_space(u_abc, eps)
                derivative = motor.electrical_ode(np.array([i[0], i[1], eps]), u_dq, omega)[:2]
            else:
                derivative = motor.electrical_ode(np.array([i[0]]), [float(pattern[0]) * plant.dc[3]], omega)[
                    :1
                ]
            err = float(np.sum((i + plant.tau * derivative - reference) ** 2))
            if err < best_err:
                best, best_err = pattern, err
        return GemDecision(best, POLICY, time.perf_counter() - start)


@dataclass(frozen=True)
class GemRun:
    """One closed loop on a gym-electric-motor environment."""

    env_id: str
    controller: str
    currents: np.ndarray  #: (T+1, n) controlled currents (A), from the reset
    references: np.ndarray  #: (T, n) references (A) each decision tracked
    patterns: np.ndarray  #: (T, m) applied patterns
    phase_currents: np.ndarray | None  #: (T+1, 3) i_a, i_b, i_c (A) for a PMSM
    decision_times: np.ndarray  #: (T,) seconds per decision, reading the model included
    solve_times: np.ndarray  #: (T,) seconds of the solver (or search) alone
    statuses: list
    ended: bool  #: whether the environment ended the episode (a limit violated)
    tau: float
    devices: int
    steps_per_period: int | None  #: of the electrical fundamental, when it is constant
    settle_steps: int  #: steps before the measured window (the start-up from zero current)

    @property
    def steps(self) -> int:
        return len(self.patterns)

    def _window(self) -> slice:
        return slice(min(self.settle_steps, self.steps - 1), self.steps)

    @property
    def rms_error(self) -> float:
        """RMS of the current error's norm after each move in the measured window (A)."""
        err = (self.currents[1:] - self.references)[self._window()]
        return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))

    @property
    def switching_frequency_hz(self) -> float:
        """Device ON transitions per device and second in the measured window."""
        prev = np.vstack([np.zeros((1, self.patterns.shape[1]), int), self.patterns[:-1]])
        window = self._window()
        on = np.abs(self.patterns.astype(int) - prev)[window].sum()
        return float(on / self.devices / ((window.stop - window.start) * self.tau))

    @property
    def thd_percent(self) -> float | None:
        """THD of the phase currents in the measured window relative to the reference's peak (a PMSM
        at constant speed and reference, at least one electrical period measured; else None)."""
        if self.phase_currents is None or self.steps_per_period is None:
            return None
        phases = self.phase_currents[1:][self._window()]
        if len(phases) < self.steps_per_period:
            return None
        peak = float(np.linalg.norm(self.references[-1]))
        return thd_percent(phases, self.steps_per_period, peak)

    def summary(self) -> dict:
        counts: dict[str, int] = {}
        for s in self.statuses:
            counts[s] = counts.get(s, 0) + 1
        times = self.decision_times
        return {
            "schema": SCHEMA,
            "env": self.env_id,
            "controller": self.controller,
            "steps": self.steps,
            "settle_steps": self.settle_steps,
            "rms_current_error_A": self.rms_error,
            "thd_percent": self.thd_percent,
            "switching_frequency_hz": self.switching_frequency_hz,
            "decision_time_median_s": float(np.median(times)),
            "decision_time_p99_s": float(np.percentile(times, 99)),
            "solve_time_median_s": float(np.median(self.solve_times)),
            "solve_time_p99_s": float(np.percentile(self.solve_times, 99)),
            "statuses": counts,
            "all_optimal": counts.get(OPTIMAL, 0) == self.steps,
            "limit_violated": self.ended,
        }


def run_gem(
    env: Any,
    ctrl: GemController,
    steps: int,
    *,
    seed: int = 0,
    settle_steps: int = 500,
    progress: Callable[[int, int], None] | None = None,
) -> GemRun:
    """Close the loop on ``env`` with ``ctrl`` (e.g. ``GemMPC(gem_plant(env), 3)``) for ``steps``
    steps from ``env.reset(seed=seed)``, stopping early if the environment ends the episode; the
    figures are measured after ``settle_steps`` (the start-up from zero current).

    Examples
    --------
    >>> env = make_env("Finite-CC-PermExDc-v0")  # doctest: +SKIP
    >>> run = run_gem(env, GemMPC(gem_plant(env), horizon=3), steps=2000)  # doctest: +SKIP
    >>> run.summary()["all_optimal"], run.summary()["limit_violated"]  # doctest: +SKIP
    (True, False)
    """
    if not isinstance(steps, int | np.integer) or steps < 1:
        raise MpcqInputError(f"`steps` must be a positive integer, got {steps!r}")
    plant = ctrl.plant
    with warnings.catch_warnings():
        # gymnasium's checker flags gym-electric-motor's own normalised states; they are as it makes them
        warnings.filterwarnings("ignore", message=".*not within the observation space.*")
        warnings.filterwarnings("ignore", message=".*Box observation space maximum and minimum.*")
        (state, ref), _ = env.reset(seed=seed)
        m = plant.scenario.m
        u_prev = np.zeros(m, dtype=np.int64)
        currents, refs, patterns, phases, times, solves, statuses = (
            [plant.currents(state)],
            [],
            [],
            [],
            [],
            [],
            [],
        )
        if plant.kind == "pmsm":
            phases.append(state[plant.phase_index] * plant.limits[plant.phase_index])
        ended = False
        for k in range(steps):
            reference = plant.reference(ref)
            start = time.perf_counter()
            pattern, status, solve_time = ctrl.decide(state, reference, u_prev)
            times.append(time.perf_counter() - start)
            solves.append(solve_time)
            pattern = np.asarray(pattern, dtype=np.int64)
            (state, ref), _, terminated, truncated, _ = env.step(
                plant.actions[tuple(int(v) for v in pattern)]
            )
            u_prev = pattern
            currents.append(plant.currents(state))
            refs.append(reference)
            patterns.append(pattern)
            statuses.append(status)
            if plant.kind == "pmsm":
                phases.append(state[plant.phase_index] * plant.limits[plant.phase_index])
            if progress is not None and ((k + 1) % 500 == 0 or k + 1 == steps):
                progress(k + 1, steps)
            if terminated or truncated:
                ended = bool(terminated)
                break
    spp = None
    if plant.kind == "pmsm":
        frequency = plant.params.pole_pairs * plant.speed(state) / (2 * np.pi)
        spp = int(round(1.0 / (frequency * plant.tau))) if frequency > 0 else None
    return GemRun(
        env.spec.id if env.spec is not None else type(env.unwrapped).__name__,
        ctrl.description,
        np.array(currents),
        np.array(refs),
        np.array(patterns, dtype=np.int8),
        np.array(phases) if phases else None,
        np.array(times),
        np.array(solves),
        statuses,
        ended,
        plant.tau,
        6 if plant.kind == "pmsm" else 4,
        spp,
        settle_steps,
    )
