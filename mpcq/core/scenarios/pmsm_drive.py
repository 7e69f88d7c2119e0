"""``pmsm-drive``: dq current control of a permanent-magnet synchronous machine behind a two-level
B6 bridge, the most common finite-control-set plant, and the model that moves with its rotor.

The machine and bridge are gym-electric-motor's defaults (its ``Finite-CC-PMSM-v0``): ``p = 3`` pole
pairs, ``L_d = 0.37 mH``, ``L_q = 1.2 mH``, ``R_s = 18 mΩ``, ``ψ_p = 66 mWb``, a 420 V dc link and
``τ = 10 µs`` (docs/design.md §7). In the rotor (dq) frame at electrical speed ``ω``

    L_d di_d/dt = −R_s i_d + ω L_q i_q + u_d,      L_q di_q/dt = −R_s i_q − ω L_d i_d − ω ψ_p + u_q,

linear at a given speed. The bridge applies the phase voltages ``(s − 1/2)·U`` (``s ∈ {0, 1}³`` the
upper switches), which in dq are ``u_dq = P(θ) T s·U`` with ``T`` the amplitude-invariant Clarke
transform (the common mode ``1/2`` vanishes) and ``P(θ)`` the Park rotation by the electrical angle
``θ`` at the start of the step (the voltage is held in dq over the step, as gym-electric-motor's
simulator holds it). The zero-order hold of the dq model gives ``i⁺ = Ad i + B_dq u_dq + w``, hence
the input matrix ``Bd(θ) = B_dq P(θ) T U``: it turns by ``ω τ`` every step. :func:`pmsm_model` gives
it per stage for a solve (``MPC.solve(..., Bd=)``).

>>> sc = pmsm_drive()
>>> sc.n, sc.m, sc.tracking, sc.time_varying, sc.levels
(2, 3, True, True, ((0, 1), (0, 1), (0, 1)))
>>> Bd = pmsm_model(PMSM, np.array([0.0, 0.5]))
>>> Bd.shape, bool(np.allclose(Bd[0], sc.Bd))
((2, 2, 3), True)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
from scipy.linalg import expm

from mpcq.core.scenario import Scenario

__all__ = [
    "CLARKE",
    "PMSM",
    "PmsmParameters",
    "dq_model",
    "is_pmsm_drive",
    "park",
    "pmsm_drive",
    "pmsm_model",
]

#: The amplitude-invariant Clarke transform (abc -> αβ), gym-electric-motor's ``t_23``.
CLARKE = 2.0 / 3.0 * np.array([[1.0, -0.5, -0.5], [0.0, np.sqrt(3) / 2, -np.sqrt(3) / 2]])


@dataclass(frozen=True)
class PmsmParameters:
    """Machine, bridge, operating point and switching weight of ``pmsm-drive``."""

    pole_pairs: int = 3  #: p
    Ld: float = 0.37e-3  #: d-axis inductance (H)
    Lq: float = 1.2e-3  #: q-axis inductance (H)
    Rs: float = 18e-3  #: stator resistance (Ω)
    psi_p: float = 66e-3  #: permanent-magnet flux (Wb)
    Vdc: float = 420.0  #: dc-link voltage (V)
    tau: float = 10e-6  #: sampling period (s)
    #: mechanical speed (rad/s): 2000 rpm, an electrical fundamental of exactly 100 Hz
    speed: float = 2000.0 * 2.0 * np.pi / 60.0
    i_d_ref: float = 0.0  #: d-axis current reference (A)
    i_q_ref: float = 120.0  #: q-axis current reference (A; half the machine's nominal 240 A)
    #: λ of ``S1 = λ·[1, 1, 1]`` on ``|Δs|`` (A² per leg transition), against the cost ``‖i − i*‖²``
    switching_weight: float = 30.0

    @property
    def omega(self) -> float:
        """Electrical speed ``ω = p·ω_m`` (rad/s)."""
        return self.pole_pairs * self.speed

    @property
    def frequency(self) -> float:
        """Electrical fundamental (Hz)."""
        return self.omega / (2.0 * np.pi)

    @property
    def steps_per_period(self) -> int:
        return int(round(1.0 / (self.frequency * self.tau)))


PMSM = PmsmParameters()


def park(angles: np.ndarray) -> np.ndarray:
    """The Park rotations αβ -> dq, (..., 2, 2), at electrical angles ``angles`` (...)."""
    angles = np.asarray(angles, dtype=float)
    out = np.empty((*angles.shape, 2, 2))
    out[..., 0, 0] = out[..., 1, 1] = np.cos(angles)
    out[..., 0, 1] = np.sin(angles)
    out[..., 1, 0] = -out[..., 0, 1]
    return out


def dq_model(
    params: PmsmParameters = PMSM, speed: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact zero-order hold of the dq current dynamics at mechanical ``speed`` (default the
    parameters'): ``(Ad (2, 2), B_dq (2, 2), w (2,))`` with ``i⁺ = Ad i + B_dq u_dq + w``
    (read-only arrays, remembered per speed: a loop asks at every step)."""
    return _dq_model(params, params.speed if speed is None else float(speed))


@lru_cache(maxsize=256)
def _dq_model(params: PmsmParameters, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    omega = params.pole_pairs * speed
    Ld, Lq, Rs = params.Ld, params.Lq, params.Rs
    A = np.array([[-Rs / Ld, omega * Lq / Ld], [-omega * Ld / Lq, -Rs / Lq]])
    B = np.diag([1.0 / Ld, 1.0 / Lq])
    e = np.array([0.0, -omega * params.psi_p / Lq])
    block = np.zeros((5, 5))  # [[A, B, e], [0, 0, 0]]: one exponential gives all three
    block[:2, :2], block[:2, 2:4], block[:2, 4] = A, B, e
    hold = expm(block * params.tau)
    out = (hold[:2, :2].copy(), hold[:2, 2:4].copy(), hold[:2, 4].copy())
    for arr in out:
        arr.flags.writeable = False
    return out


def pmsm_model(params: PmsmParameters, angles: np.ndarray, speed: float | None = None) -> np.ndarray:
    """``Bd(θ) = B_dq P(θ) T U`` at each electrical angle: (len(angles), 2, 3), one per stage of a
    solve (``MPC.solve(..., Bd=)``) when ``angles`` are the stages' ``θ_k + j ω τ``."""
    _, B_dq, _ = dq_model(params, speed)
    return params.Vdc * (B_dq @ park(np.asarray(angles, dtype=float)) @ CLARKE)


def pmsm_drive(params: PmsmParameters = PMSM) -> Scenario:
    """dq current tracking of gym-electric-motor's default PMSM on a 420 V B6 bridge at a given speed.

    State ``x = [i_d, i_q]`` (A), inputs the three legs ``s ∈ {0, 1}³``, outputs the currents
    (``Q = P = I``: the cost is ``Σ‖i − i*‖²`` in A²), ``R = 0`` and the switching effort
    ``S1 = λ·[1, 1, 1]`` on ``|Δs|``. The scenario's own ``Bd`` is the one at ``θ = 0``; the rotor
    turns it by ``ω τ`` each step, so a solve passes its stages' ``Bd`` (:func:`pmsm_model`), and
    the scenario labels its moves by pattern (``time_varying``). ``allow_singular_R``: the two zero
    vectors (all legs low, all high) apply the same voltage, so ``R = 0`` leaves the Hessian
    singular along the common mode; the exact solvers handle it.
    """
    Ad, _, w = dq_model(params)
    return Scenario.from_matrices(
        name="pmsm-drive",
        Ad=Ad,
        Bd=pmsm_model(params, np.zeros(1))[0],
        w=w,
        h=params.tau,
        P=np.eye(2),
        Q=np.eye(2),
        R=np.zeros((3, 3)),
        allow_singular_R=True,
        time_varying=True,
        levels=[0, 1],
        S1=np.full(3, params.switching_weight),
    )


@cache
def _default_fingerprint() -> str:
    return pmsm_drive().fingerprint


def is_pmsm_drive(scenario: Scenario) -> bool:
    """Whether ``scenario`` is the built-in ``pmsm-drive`` (same matrices and weights)."""
    return scenario.fingerprint == _default_fingerprint()
