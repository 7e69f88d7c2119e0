"""mpcq.core.scenarios.pmsm_drive: gym-electric-motor's default PMSM in dq, its hold and its turning
input matrix, checked against an independent integration of the machine's equations."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mpcq
from mpcq.core.scenarios.pmsm_drive import CLARKE, PMSM, dq_model, is_pmsm_drive, park, pmsm_model


def _integrated(i0, u_dq, params=PMSM):
    """One step of the dq equations, u_dq held, by a tight Runge-Kutta integration."""
    w = params.omega

    def f(_, i):
        return [
            (-params.Rs * i[0] + w * params.Lq * i[1] + u_dq[0]) / params.Ld,
            (-params.Rs * i[1] - w * params.Ld * i[0] - w * params.psi_p + u_dq[1]) / params.Lq,
        ]

    return solve_ivp(f, (0, params.tau), i0, rtol=1e-12, atol=1e-12).y[:, -1]


def test_the_hold_is_the_machine_over_one_step():
    Ad, B_dq, w = dq_model()
    rng = np.random.default_rng(0)
    for _ in range(5):
        i0, u = rng.normal(scale=100, size=2), rng.normal(scale=200, size=2)
        np.testing.assert_allclose(Ad @ i0 + B_dq @ u + w, _integrated(i0, u), rtol=1e-9, atol=1e-9)


def test_the_bridge_turns_with_the_rotor_and_its_common_mode_vanishes():
    angles = np.array([0.0, 0.4, 2.0])
    Bd = pmsm_model(PMSM, angles)
    _, B_dq, _ = dq_model()
    s = np.array([1.0, 0.0, 1.0])
    for theta, B in zip(angles, Bd, strict=True):
        # the phase voltages (s - 1/2) U, Clarke, then Park at the step's angle
        alpha_beta = CLARKE @ ((s - 0.5) * PMSM.Vdc)
        u_dq = park(theta) @ alpha_beta
        np.testing.assert_allclose(B @ s, B_dq @ u_dq, rtol=1e-12)
        np.testing.assert_allclose(B @ np.ones(3), 0.0, atol=1e-9)
    sc = mpcq.load_scenario("pmsm-drive")
    assert is_pmsm_drive(sc) and sc.time_varying and sc.allow_singular_R and sc.switching
    np.testing.assert_allclose(sc.Bd, Bd[0])


@pytest.mark.parametrize("N", [1, 2, 3])
def test_a_turning_model_solves_as_brute_force(N):
    sc = mpcq.load_scenario("pmsm-drive")
    exact, brute = mpcq.MPC(sc, N), mpcq.MPC(sc, N, solver="enumerate")
    rng = np.random.default_rng(N)
    step = PMSM.omega * PMSM.tau
    for _ in range(6):
        theta = rng.uniform(0, 2 * np.pi)
        Bd = pmsm_model(PMSM, theta + step * np.arange(N))
        x = np.array([0.0, 120.0]) + rng.normal(scale=5, size=2)
        ref = np.tile([0.0, 120.0], (N + 1, 1))
        u_prev = rng.integers(0, 2, size=3)
        a = exact.solve(x, reference=ref, u_prev=u_prev, Bd=Bd)
        b = brute.solve(x, reference=ref, u_prev=u_prev, Bd=Bd)
        assert a.optimal and b.optimal
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        np.testing.assert_array_equal(a.u, b.u)
