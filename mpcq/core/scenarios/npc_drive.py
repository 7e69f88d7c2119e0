"""``npc-drive``: a three-level NPC inverter driving an induction machine (miOSQP's power-converter
example, Stellato, Geyer & Goulart: its per-unit parameters, 25 µs sampling and 50 Hz fundamental),
and the drive's steady states the closed loops and datasets start from.

The closed loop and the field's figures (THD, switching frequency) are :mod:`mpcq.evaluate.drives`.

>>> sc = npc_drive()
>>> sc.n, sc.m, sc.p, is_drive(sc)
(6, 3, 2, True)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from mpcq.core.scenario import Scenario

__all__ = [
    "DRIVE",
    "INV_PARK",
    "DriveParameters",
    "initial_state",
    "is_drive",
    "npc_drive",
    "operating_points",
]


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


def npc_drive(params: DriveParameters = DRIVE) -> Scenario:
    """A three-level neutral-point-clamped inverter driving an induction machine (the power-converter
    example of miOSQP, Stellato, Geyer & Goulart; its per-unit parameters and sampling time).

    State ``x = [i_sα, i_sβ, ψ_rα, ψ_rβ, i*_α, i*_β]``: stator currents and rotor fluxes in the
    stationary frame, and the reference oscillator (a rotation at the fundamental, 1 pu). Inputs:
    the three phase legs ``u ∈ {-1, 0, 1}³`` with ``|Δu| ≤ 1`` (a leg never jumps from −1 to +1).
    Outputs ``y = i_s − i*`` (the current error, tracked to 0: ``Q = P = I``). Per-unit time: the
    sample time ``h = ωb·Ts`` with ``Ts = 25 µs`` and ``ωb = 2π·50``; ``R = 0``.

    The example penalises a switching frequency filtered from ``|Δu|``; docs/design.md §2 cannot express
    that filter, so the switching effort is the direct ``S1 = λ·[1, 1, 1]`` on ``|Δu|``, with ``λ``
    tuned so the closed loop switches each device at about the example's 300 Hz
    (:mod:`mpcq.evaluate.drives`). ``params`` gives other machine data or another ``λ`` (tuning).
    """
    p = params
    xr = p.Xlr + p.Xm
    taus = xr * p.D / (p.Rs * xr**2 + p.Rr * p.Xm**2)
    taur = xr / p.Rr
    F = np.array(
        [
            [-1 / taus, 0, p.Xm / (taur * p.D), p.omegar * p.Xm / p.D],
            [0, -1 / taus, -p.omegar * p.Xm / p.D, p.Xm / (taur * p.D)],
            [p.Xm / taur, 0, -1 / taur, -p.omegar],
            [0, p.Xm / taur, p.omegar, -1 / taur],
        ]
    )
    park = 2 / 3 * np.array([[1, -1 / 2, -1 / 2], [0, np.sqrt(3) / 2, -np.sqrt(3) / 2]])
    G = xr / p.D * p.Vdc / 2 * np.vstack([park, np.zeros((2, 3))])
    A = np.zeros((6, 6))
    A[:4, :4] = F
    A[4:, 4:] = [[0, -1], [1, 0]]  # the reference oscillator, 1 pu
    B = np.vstack([G, np.zeros((2, 3))])
    C = np.hstack([np.eye(2), np.zeros((2, 2)), -np.eye(2)])
    return Scenario.from_matrices(
        name="npc-drive",
        A=A,
        B=B,
        h=p.Ts * 2 * np.pi * p.freq,
        P=np.eye(2),
        Q=np.eye(2),
        R=np.zeros((3, 3)),
        allow_singular_R=True,
        C=C,
        S1=np.full(3, p.switching_weight),
        max_step=1,
    )


@cache
def _default_fingerprint() -> str:
    return npc_drive().fingerprint


def is_drive(scenario: Scenario) -> bool:
    """Whether ``scenario`` is the built-in ``npc-drive`` (same matrices and weights)."""
    return scenario.fingerprint == _default_fingerprint()
