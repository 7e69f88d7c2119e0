"""The drives' closed loops, measured as the power-electronics field measures them: ``npc-drive``
(a three-level NPC inverter and an induction machine, :func:`simulate_drive`) and ``pmsm-drive``
(a PMSM behind a two-level bridge, its model turning with the rotor, :func:`simulate_pmsm_drive`).

Over whole fundamental periods (after settling ones) the exact MPC tracks the current reference;
:class:`DriveResult` gives the field's figures: the phase-current total harmonic distortion (THD,
%, the DFT over an integer number of periods with the fundamental and its neighbouring bins
removed, relative to the reference's peak, averaged over the phases), the average device switching
frequency (Hz: each unit step ``|Δu| = 1`` of a leg turns one device on; ON transitions over the
devices and the simulated time), the RMS current error, solve-time median / p99 / max and statuses.

``npc-drive``'s per-unit parameters, 25 µs sampling and 50 Hz fundamental are those of miOSQP's
power-converter example (Stellato, Geyer & Goulart); ``pmsm-drive``'s are gym-electric-motor's default
PMSM (:mod:`mpcq.core.scenarios.pmsm_drive`); the code here is mpcq's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, write_json
from mpcq.common.plots import pyplot, save_figure
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.npc_drive import DRIVE, INV_PARK, DriveParameters, initial_state, npc_drive
from mpcq.core.scenarios.pmsm_drive import PMSM, PmsmParameters, park, pmsm_drive, pmsm_model
from mpcq.loop.mpc import MPC
from mpcq.loop.rollout import Trajectory, simulate

__all__ = ["DriveResult", "DriveSpec", "simulate_drive", "simulate_pmsm_drive", "thd_percent"]

SCHEMA = "mpcq-drive/1"


def thd_percent(phase_currents: np.ndarray, samples_per_period: int, peak: float = 1.0) -> float:
    """Phase-current THD (%) of (T, 3) phase currents over their whole periods, relative to the
    fundamental's ``peak`` (1 pu by default): the one-sided DFT amplitudes without the fundamental
    and its two neighbouring bins."""
    periods = len(phase_currents) // samples_per_period
    if periods < 1:
        raise MpcqInputError("THD needs at least one whole fundamental period")
    x = phase_currents[: periods * samples_per_period]
    spectrum = np.fft.rfft(x, axis=0) / len(x)
    spectrum[1:] *= 2.0
    out = []
    for phase in range(x.shape[1]):
        amp = np.abs(spectrum[:, phase])
        k = int(np.argmax(amp))
        amp[max(0, k - 1) : k + 2] = 0.0
        out.append(100.0 * np.sqrt(np.sum(amp**2)) / peak)
    return float(np.mean(out))


@dataclass(frozen=True)
class DriveSpec:
    """What the figures of a drive need to know of it."""

    name: str  #: the scenario's name
    Ts: float  #: sampling period (s)
    steps_per_period: int  #: steps per fundamental period
    devices: int  #: switching devices (one turns on per unit step of a leg)
    peak: float  #: the reference's phase-current peak (the THD's base)
    unit: str  #: the currents' unit ("pu", "A")
    switching_weight: float  #: λ of the scenario's ``S1``

    @classmethod
    def npc(cls, params: DriveParameters = DRIVE) -> DriveSpec:
        return cls("npc-drive", params.Ts, params.steps_per_period, 12, 1.0, "pu", params.switching_weight)

    @classmethod
    def pmsm(cls, params: PmsmParameters = PMSM) -> DriveSpec:
        peak = float(np.hypot(params.i_d_ref, params.i_q_ref))
        return cls("pmsm-drive", params.tau, params.steps_per_period, 6, peak, "A", params.switching_weight)


@dataclass
class DriveResult:
    """One closed loop of a drive: states, patterns, phase currents, solve times and statuses."""

    horizon: int
    solver: str
    X: np.ndarray  #: (T+1, n) states
    U: np.ndarray  #: (T, 3) applied patterns
    solve_times: np.ndarray  #: (T,) seconds
    statuses: list
    settle_steps: int  #: steps before the measured window
    spec: DriveSpec = field(default_factory=DriveSpec.npc)
    currents: np.ndarray | None = None  #: (T, 3) phase currents after each move
    references: np.ndarray | None = None  #: (T, 3) their references
    errors: np.ndarray | None = None  #: (T, 2) the tracked current error after each move

    @property
    def controller(self) -> str:
        """``"exact MPC N = 5"``, or ``"surrogate of the N = 5 MPC"`` for a learned policy."""
        if self.solver in ("surrogate", "dqn"):
            return f"{self.solver} of the N = {self.horizon} MPC"
        return f"{self.solver} MPC N = {self.horizon}"

    def _window(self) -> slice:
        return slice(self.settle_steps, len(self.U))

    def phase_currents(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured and reference phase currents (T, 3)."""
        return self.currents, self.references

    @property
    def thd_percent(self) -> float:
        return thd_percent(self.currents[self._window()], self.spec.steps_per_period, self.spec.peak)

    @property
    def switching_frequency_hz(self) -> float:
        window = self._window()
        prev = (
            self.U[window.start - 1 : window.stop - 1]
            if window.start > 0
            else np.vstack([np.zeros((1, 3)), self.U[: window.stop - 1]])
        )
        on = np.abs(self.U[window].astype(int) - prev.astype(int)).sum()
        seconds = (window.stop - window.start) * self.spec.Ts
        return float(on / self.spec.devices / seconds)

    @property
    def rms_error(self) -> float:
        """RMS of the current error's norm over the measured window (the currents' unit)."""
        return float(np.sqrt(np.mean(np.sum(self.errors[self._window()] ** 2, axis=1))))

    def summary(self) -> dict:
        window = self._window()
        times = self.solve_times[window]
        statuses = self.statuses[window]
        counts: dict[str, int] = {}
        for s in statuses:
            counts[s] = counts.get(s, 0) + 1
        spp = self.spec.steps_per_period
        return {
            "schema": SCHEMA,
            "scenario": self.spec.name,
            "horizon": self.horizon,
            "solver": self.solver,
            "periods": (window.stop - window.start) // spp,
            "settle_periods": self.settle_steps // spp,
            "steps": window.stop - window.start,
            "switching_weight": self.spec.switching_weight,
            "thd_percent": self.thd_percent,
            "switching_frequency_hz": self.switching_frequency_hz,
            "rms_current_error": self.rms_error,
            "current_unit": self.spec.unit,
            "solve_time_median_s": float(np.median(times)),
            "solve_time_p99_s": float(np.percentile(times, 99)),
            "solve_time_max_s": float(np.max(times)),
            "statuses": counts,
        }

    def to_markdown(self) -> str:
        s = self.summary()
        statuses = ", ".join(f"{k}: {v}" for k, v in s["statuses"].items())
        return (
            "\n".join(
                [
                    f"{self.spec.name}, {self.controller}: {s['periods']} fundamental periods "
                    f"({s['steps']} steps of {self.spec.Ts * 1e6:g} µs) after {s['settle_periods']} "
                    "settling.",
                    "",
                    "| THD | switching frequency per device | RMS current error | solve median | p99 | max "
                    "| statuses |",
                    "|---|---|---|---|---|---|---|",
                    f"| {s['thd_percent']:.2f} % | {s['switching_frequency_hz']:.0f} Hz | "
                    f"{s['rms_current_error']:.3g} {self.spec.unit} | "
                    f"{s['solve_time_median_s'] * 1e6:.0f} µs | {s['solve_time_p99_s'] * 1e6:.0f} µs | "
                    f"{s['solve_time_max_s'] * 1e6:.0f} µs | {statuses} |",
                ]
            )
            + "\n"
        )

    def write(self, out: str | Path) -> list[Path]:
        """``summary.json``, ``trajectory.parquet`` and ``currents.png`` (phase currents against
        their references over the last measured period, and the switch positions) into ``out``."""
        import pandas as pd

        out = Path(out)
        files = [write_json(out / "summary.json", self.summary())]
        currents, refs = self.phase_currents()
        frame = pd.DataFrame(
            {
                "step": np.arange(len(self.U)),
                "time_s": np.arange(1, len(self.U) + 1) * self.spec.Ts,
                **{f"i_{p}": currents[:, k] for k, p in enumerate("abc")},
                **{f"i_ref_{p}": refs[:, k] for k, p in enumerate("abc")},
                **{f"u_{p}": self.U[:, k] for k, p in enumerate("abc")},
                "solve_time_s": self.solve_times,
                "status": self.statuses,
            }
        )
        with atomic_path(out / "trajectory.parquet") as tmp:
            frame.to_parquet(tmp, index=False)
        files.append(out / "trajectory.parquet")
        files.append(self.plot(out / "currents.png"))
        return files

    def plot(self, path: Path) -> Path:
        plt = pyplot()
        spp = self.spec.steps_per_period
        last = slice(len(self.U) - spp, len(self.U))
        currents, refs = self.phase_currents()
        t_ms = np.arange(spp) * self.spec.Ts * 1e3
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        low, high = min(self.U.min(), 0), max(self.U.max(), 1)
        gap = 1.5 * (high - low)
        for k, colour in enumerate(("tab:orange", "tab:green", "tab:blue")):
            ax.plot(t_ms, currents[last, k], color=colour, lw=1.0, label=f"i_{'abc'[k]}")
            ax.plot(t_ms, refs[last, k], color=colour, ls="--", lw=1.0)
            bx.step(t_ms, self.U[last, k] + gap * (1 - k), color=colour, lw=0.8, where="post")
        s = self.summary()
        ax.set_title(
            f"{self.spec.name}, {self.controller}: THD {s['thd_percent']:.2f} %, "
            f"{s['switching_frequency_hz']:.0f} Hz per device, solve median "
            f"{s['solve_time_median_s'] * 1e6:.0f} µs (p99 {s['solve_time_p99_s'] * 1e6:.0f} µs)",
            fontsize=9,
        )
        ax.set_ylabel(f"phase current ({self.spec.unit}); dashed: reference")
        ax.set_ylim(-1.3 * self.spec.peak, 1.3 * self.spec.peak)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        bx.set_yticks([gap, 0, -gap], ["u_a", "u_b", "u_c"])
        bx.set_xlabel("time in the last period (ms)")
        bx.grid(alpha=0.3)
        return save_figure(fig, path)


def _controller(sc: Scenario, horizon: int, solver: str, time_limit: float | None, policy):
    """The MPC, or the learned ``policy`` checked against the drive's scenario."""
    if policy is None:
        return MPC(sc, horizon, solver=solver, time_limit=time_limit)
    if policy.scenario.fingerprint != sc.fingerprint:
        raise MpcqInputError(
            f"the policy was trained for scenario '{policy.scenario.name}', not this {sc.name}"
        )
    return policy


def _result(run: Trajectory, horizon: int, name: str, settle: int, spec: DriveSpec, currents, refs, errors):
    return DriveResult(
        horizon, name, run.x_qs, run.patterns, run.decision_times, run.status, settle, spec, currents, refs,
        errors,
    )  # fmt: skip


def simulate_drive(
    horizon: int,
    *,
    periods: int = 2,
    settle_periods: int = 1,
    solver: str = "exact",
    time_limit: float | None = None,
    params: DriveParameters = DRIVE,
    progress: Callable[[int, int], None] | None = None,
    policy: PatternPolicy | None = None,
) -> DriveResult:
    """The exact MPC (``solver``) of ``npc-drive`` in closed loop from the steady state, over
    ``settle_periods + periods`` fundamental periods (800 steps each); figures are measured on the
    last ``periods``. The closed-loop engine (:func:`~mpcq.loop.rollout.simulate`) tracks the zero
    current error with ``u_prev`` the applied pattern (no warm start: at these sizes the search
    needs a few dozen nodes, and evaluating an incumbent costs more than it saves), timing each
    decision.

    ``policy``: a learned policy of ``npc-drive`` (e.g. a surrogate from ``mpcq train-surrogate``)
    drives the loop instead of the MPC; ``horizon`` is then the one of the law it learned, the
    statuses read ``policy`` and the solve times are its decision times.
    """
    _check_periods(periods, settle_periods)
    sc = npc_drive(params)
    controller = _controller(sc, horizon, solver, time_limit, policy)
    horizon = controller.horizon
    spp = params.steps_per_period
    steps = (periods + settle_periods) * spp
    run = simulate(
        sc, controller, initial_state(params), steps, reference=np.zeros((steps + horizon, sc.p)),
        timed=True, progress=progress,
    )  # fmt: skip
    name = solver if policy is None else policy.kind
    X = run.x_qs[1:]
    currents, refs = X[:, :2] @ INV_PARK.T, X[:, 4:6] @ INV_PARK.T
    errors = X[:, :2] - X[:, 4:6]
    return _result(run, horizon, name, settle_periods * spp, DriveSpec.npc(params), currents, refs, errors)


def _check_periods(periods: int, settle_periods: int) -> None:
    if periods < 1 or settle_periods < 0:
        raise MpcqInputError("`periods` must be >= 1 and `settle_periods` >= 0")


def simulate_pmsm_drive(
    horizon: int,
    *,
    periods: int = 2,
    settle_periods: int = 1,
    solver: str = "exact",
    time_limit: float | None = None,
    params: PmsmParameters = PMSM,
    progress: Callable[[int, int], None] | None = None,
    policy: PatternPolicy | None = None,
) -> DriveResult:
    """The exact MPC (``solver``) of ``pmsm-drive`` in closed loop over ``settle_periods + periods``
    electrical periods (1000 steps each at the default 2000 rpm), from the reference currents at
    rotor angle 0; figures are measured on the last ``periods``.

    The rotor turns by ``ω τ`` each step, so the plant's ``Bd`` moves every step and each solve
    predicts with its stages' ``Bd(θ_k + j ω τ)`` (:func:`~mpcq.core.scenarios.pmsm_drive.pmsm_model`,
    through :func:`~mpcq.loop.rollout.simulate`'s ``model``); ``u_prev`` is the applied pattern. Solve
    times are the decisions' (the model's stages are computed before each, outside its timing).

    ``policy``: a learned policy of ``pmsm-drive`` that decides with the step's model (a surrogate
    with the ``Bd`` feature, from ``mpcq train-surrogate`` on a ``pmsm-drive`` dataset) drives the
    loop instead of the MPC, as :func:`simulate_drive`'s does.
    """
    _check_periods(periods, settle_periods)
    sc = pmsm_drive(params)
    controller = _controller(sc, horizon, solver, time_limit, policy)
    horizon = controller.horizon
    spp = params.steps_per_period
    steps = (periods + settle_periods) * spp
    angles = params.omega * params.tau * np.arange(steps + horizon + 1)
    bridge = pmsm_model(params, angles)  # every step's Bd at once
    target = np.array([params.i_d_ref, params.i_q_ref])
    run = simulate(
        sc, controller, target, steps, reference=np.tile(target, (steps + horizon, 1)),
        timed=True, progress=progress, model=lambda k: (None, bridge[k], None),
    )  # fmt: skip
    X = run.x_qs[1:]
    # dq -> abc at the angle each current is sampled at (the start of the next step)
    to_abc = INV_PARK @ np.swapaxes(park(angles[1 : steps + 1]), 1, 2)  # (T, 3, 2)
    currents = np.einsum("tad,td->ta", to_abc, X)
    refs = to_abc @ target
    name = solver if policy is None else policy.kind
    return _result(
        run, horizon, name, settle_periods * spp, DriveSpec.pmsm(params), currents, refs, X - target
    )
