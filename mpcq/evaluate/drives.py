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

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, write_json
from mpcq.common.plots import pyplot, save_figure
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenarios.npc_drive import DRIVE, INV_PARK, DriveParameters, initial_state, npc_drive
from mpcq.loop.mpc import MPC
from mpcq.loop.rollout import simulate

__all__ = ["DriveResult", "simulate_drive", "thd_percent"]

SCHEMA = "mpcq-drive/1"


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

        plt = pyplot()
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
    if periods < 1 or settle_periods < 0:
        raise MpcqInputError("`periods` must be >= 1 and `settle_periods` >= 0")
    sc = npc_drive(params)
    if policy is not None:
        if policy.scenario.fingerprint != sc.fingerprint:
            raise MpcqInputError(
                f"the policy was trained for scenario '{policy.scenario.name}', not this npc-drive"
            )
        horizon = policy.horizon
    controller = policy if policy is not None else MPC(sc, horizon, solver=solver, time_limit=time_limit)
    spp = params.steps_per_period
    steps = (periods + settle_periods) * spp
    run = simulate(
        sc, controller, initial_state(params), steps, reference=np.zeros((steps + horizon, sc.p)),
        timed=True, progress=progress,
    )  # fmt: skip
    name = solver if policy is None else policy.kind
    return DriveResult(
        horizon, name, run.x_qs, run.patterns, run.decision_times, run.status, settle_periods * spp, params
    )
