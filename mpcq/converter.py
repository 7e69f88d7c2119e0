"""The ``npc-drive`` closed loop: finite-control-set MPC of a three-level NPC inverter driving an
induction machine, measured as the power-electronics field measures it.

Over whole fundamental periods (after settling ones) the exact MPC tracks the sinusoidal stator
current reference; :class:`DriveResult` gives the field's figures: the stator-current total
harmonic distortion (THD, %, the DFT over an integer number of periods with the fundamental and its
neighbouring bins removed, relative to the 1 pu peak, averaged over the phases), the average device
switching frequency (Hz: each ``|Δu| = 1`` transition of a leg turns one of its four devices on;
ON transitions over 12 devices and the simulated time), solve-time median / p99 / max and statuses.

The machine's per-unit parameters, the 25 µs sampling time and the 50 Hz fundamental are those of
miOSQP's power-converter example (Stellato, Geyer & Goulart); the code here is mpcq's own.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.errors import MpcqInputError

__all__ = [
    "DRIVE",
    "DriveParameters",
    "DriveResult",
    "initial_state",
    "is_drive",
    "operating_points",
    "simulate_drive",
    "thd_percent",
]

SCHEMA = "mpcq-drive/1"


@dataclass(frozen=True)
class DriveParameters:
    """Per-unit machine and inverter data, sampling and the switching-effort weight of ``npc-drive``."""

    Rs: float = 0.0108  #: stator resistance
    Rr: float = 0.0091  #: rotor resistance
    Xls: float = 0.1493  #: stator leakage reactance
    Xlr: float = 0.1104  #: rotor leakage reactance
    Xm: float = 2.3489  #: mutual reactance
    D: float = 0.6266  #: Xs Xr − Xm² (as the example rounds it)
    omegar: float = 0.9911  #: rotor speed
    Vdc: float = 1.930  #: dc-link voltage
    kT: float = 1.2361  #: torque constant (pu correction)
    Ts: float = 25e-6  #: sampling time (s)
    freq: float = 50.0  #: fundamental (Hz)
    torque: float = 1.0  #: torque of the steady state the loop starts from
    #: λ of ``S1 = λ·[1, 1, 1]`` (the direct |Δu| penalty that stands in for the example's filtered
    #: switching-frequency term), tuned to about 300 Hz per device at N = 5 (fewer at shorter horizons)
    switching_weight: float = 0.03

    @property
    def steps_per_period(self) -> int:
        return int(round(1.0 / self.freq / self.Ts))


DRIVE = DriveParameters()
#: inverse Park (αβ -> abc)
INV_PARK = np.array([[1.0, 0.0], [-0.5, np.sqrt(3) / 2], [-0.5, -np.sqrt(3) / 2]])


def initial_state(params: DriveParameters = DRIVE) -> np.ndarray:
    """The steady state at ``params.torque`` with the stator flux (1 pu) on the α axis, and the
    reference oscillator started at the stator current."""
    xs, xr = params.Xls + params.Xm, params.Xlr + params.Xm
    psi_s = np.array([1.0, 0.0])
    psi_rb = -params.torque / psi_s[0] * params.D / params.Xm / params.kT
    disc = np.sqrt(params.Xm**2 * psi_s[0] ** 2 - 4 * xs**2 * psi_rb**2)
    psi_r = np.array([(params.Xm * psi_s[0] + disc) / (2 * xs), psi_rb])
    i_s = np.array([xr * psi_s[0] - params.Xm * psi_r[0], xr * psi_s[1] - params.Xm * psi_r[1]]) / params.D
    return np.concatenate([i_s, psi_r, i_s])


def operating_points(angles: np.ndarray, params: DriveParameters = DRIVE) -> np.ndarray:
    """Steady states (len(angles), 6) at the given electrical angles: :func:`initial_state` with its
    stator current, rotor flux and reference oscillator each rotated by the angle in the αβ plane
    (the machine and the reference are rotation-invariant, so every point lies on the orbit)."""
    base = initial_state(params).reshape(3, 2)
    angles = np.asarray(angles, dtype=float)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    alpha, beta = base[:, 0][None, :], base[:, 1][None, :]
    rotated = np.stack([c * alpha - s * beta, s * alpha + c * beta], axis=2)  # (B, 3 pairs, 2)
    return rotated.reshape(len(angles), 6)


def thd_percent(phase_currents: np.ndarray, samples_per_period: int) -> float:
    """Stator-current THD (%) of (T, 3) phase currents over their whole periods, relative to a 1 pu
    peak: the one-sided DFT amplitudes without the fundamental and its two neighbouring bins."""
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
        out.append(100.0 * np.sqrt(np.sum(amp**2)))
    return float(np.mean(out))


@dataclass
class DriveResult:
    """One closed loop of ``npc-drive``: states, patterns, solve times and statuses per step."""

    horizon: int
    solver: str
    X: np.ndarray  #: (T+1, 6) states
    U: np.ndarray  #: (T, 3) applied patterns
    solve_times: np.ndarray  #: (T,) seconds
    statuses: list
    settle_steps: int  #: steps before the measured window
    params: DriveParameters = field(default=DRIVE)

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
        return self.X[1:, :2] @ INV_PARK.T, self.X[1:, 4:6] @ INV_PARK.T

    @property
    def thd_percent(self) -> float:
        currents, _ = self.phase_currents()
        return thd_percent(currents[self._window()], self.params.steps_per_period)

    @property
    def switching_frequency_hz(self) -> float:
        window = self._window()
        prev = (
            self.U[window.start - 1 : window.stop - 1]
            if window.start > 0
            else np.vstack([np.zeros((1, 3)), self.U[: window.stop - 1]])
        )
        on = np.abs(self.U[window].astype(int) - prev.astype(int)).sum()
        seconds = (window.stop - window.start) * self.params.Ts
        return float(on / 12.0 / seconds)

    def summary(self) -> dict:
        window = self._window()
        times = self.solve_times[window]
        statuses = self.statuses[window]
        counts: dict[str, int] = {}
        for s in statuses:
            counts[s] = counts.get(s, 0) + 1
        return {
            "schema": SCHEMA,
            "scenario": "npc-drive",
            "horizon": self.horizon,
            "solver": self.solver,
            "periods": (window.stop - window.start) // self.params.steps_per_period,
            "settle_periods": self.settle_steps // self.params.steps_per_period,
            "steps": window.stop - window.start,
            "switching_weight": self.params.switching_weight,
            "thd_percent": self.thd_percent,
            "switching_frequency_hz": self.switching_frequency_hz,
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
                    f"npc-drive, {self.controller}: {s['periods']} fundamental periods "
                    f"({s['steps']} steps of {self.params.Ts * 1e6:g} µs) after {s['settle_periods']} "
                    "settling.",
                    "",
                    "| THD | switching frequency per device | solve median | p99 | max | statuses |",
                    "|---|---|---|---|---|---|",
                    f"| {s['thd_percent']:.2f} % | {s['switching_frequency_hz']:.0f} Hz | "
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

        from mpcq.io import atomic_path, write_json

        out = Path(out)
        files = [write_json(out / "summary.json", self.summary())]
        currents, refs = self.phase_currents()
        frame = pd.DataFrame(
            {
                "step": np.arange(len(self.U)),
                "time_s": np.arange(1, len(self.U) + 1) * self.params.Ts,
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
        from mpcq.plots import _pyplot, save_figure

        plt = _pyplot()
        spp = self.params.steps_per_period
        last = slice(len(self.U) - spp, len(self.U))
        currents, refs = self.phase_currents()
        t_ms = np.arange(spp) * self.params.Ts * 1e3
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        for k, colour in enumerate(("tab:orange", "tab:green", "tab:blue")):
            ax.plot(t_ms, currents[last, k], color=colour, lw=1.0, label=f"i_{'abc'[k]}")
            ax.plot(t_ms, refs[last, k], color=colour, ls="--", lw=1.0)
            bx.step(t_ms, self.U[last, k] + 2.5 * (1 - k), color=colour, lw=0.8, where="post")
        s = self.summary()
        ax.set_title(
            f"npc-drive, {self.controller}: THD {s['thd_percent']:.2f} %, "
            f"{s['switching_frequency_hz']:.0f} Hz per device, solve median "
            f"{s['solve_time_median_s'] * 1e6:.0f} µs (p99 {s['solve_time_p99_s'] * 1e6:.0f} µs)",
            fontsize=9,
        )
        ax.set_ylabel("phase current (pu); dashed: reference")
        ax.set_ylim(-1.3, 1.3)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        bx.set_yticks([2.5, 0, -2.5], ["u_a", "u_b", "u_c"])
        bx.set_xlabel("time in the last period (ms)")
        bx.grid(alpha=0.3)
        return save_figure(fig, path)


def simulate_drive(
    horizon: int,
    *,
    periods: int = 2,
    settle_periods: int = 1,
    solver: str = "exact",
    time_limit: float | None = None,
    params: DriveParameters = DRIVE,
    progress: Any = None,
    policy: Any = None,
) -> DriveResult:
    """The exact MPC (``solver``) of ``npc-drive`` in closed loop from the steady state, over
    ``settle_periods + periods`` fundamental periods (800 steps each); figures are measured on the
    last ``periods``. Each step solves with ``u_prev`` the applied pattern (no warm start: at these
    sizes the search needs a few dozen nodes, and evaluating an incumbent costs more than it saves).

    ``policy``: a learned policy of ``npc-drive`` (e.g. a surrogate from ``mpcq train-surrogate``)
    drives the loop instead of the MPC, through ``act_pattern(x, u_prev=...)``; ``horizon`` is then
    the one of the law it learned, the statuses read ``policy`` and the solve times are its decision
    times.
    """
    from mpcq.mpc import MPC
    from mpcq.scenario import npc_drive

    if periods < 1 or settle_periods < 0:
        raise MpcqInputError("--periods must be >= 1 and the settling periods >= 0")
    sc = npc_drive() if params.switching_weight == DRIVE.switching_weight else _drive_with(params)
    if policy is not None:
        if policy.scenario.fingerprint != sc.fingerprint:
            raise MpcqInputError(
                f"the policy was trained for scenario '{policy.scenario.name}', not this npc-drive"
            )
        horizon = policy.horizon
    mpc = None if policy is not None else MPC(sc, horizon, solver=solver, time_limit=time_limit)
    spp = params.steps_per_period
    steps = (periods + settle_periods) * spp
    X = np.zeros((steps + 1, sc.n))
    X[0] = initial_state(params)
    U = np.zeros((steps, sc.m), dtype=np.int8)
    times = np.zeros(steps)
    statuses = []
    reference = np.zeros((horizon + 1, sc.p))
    u_prev = np.zeros(sc.m, dtype=np.int8)
    for k in range(steps):
        start = time.perf_counter()
        if mpc is None:
            U[k] = policy.act_pattern(X[k], None, u_prev=u_prev)
            status = "policy"
        else:
            sol = mpc.solve(X[k], None, reference=reference, u_prev=u_prev)
            U[k], status = sol.u[0], sol.status
        times[k] = time.perf_counter() - start
        statuses.append(status)
        X[k + 1] = sc.Ad @ X[k] + sc.Bd @ U[k]
        u_prev = U[k]
        if progress is not None and (k + 1) % 100 == 0:
            progress(k + 1, steps)
    name = solver if policy is None else getattr(policy, "kind", "policy")
    return DriveResult(horizon, name, X, U, times, statuses, settle_periods * spp, params)


def is_drive(scenario) -> bool:
    """Whether ``scenario`` is the built-in ``npc-drive`` (same matrices and weights)."""
    from mpcq.scenario import npc_drive

    return scenario.fingerprint == npc_drive().fingerprint


def _drive_with(params: DriveParameters):
    """``npc-drive`` with another switching weight (for tuning)."""
    from mpcq.scenario import Scenario, npc_drive

    base = npc_drive().to_dict()
    base["S1"] = [params.switching_weight] * 3
    return Scenario.from_dict(base)
