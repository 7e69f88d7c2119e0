"""mpcq.loop.plant.ModelSchedule: simulate(model=k -> (Ad, Bd, w)) steps the plant with step k's
model and predicts with the stages k..k+N-1; against a hand-written loop; one-line refusals."""

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model


@pytest.fixture(scope="module")
def drive():
    return mpcq.load_scenario("pmsm-drive")


def test_simulate_with_a_moving_model_is_the_hand_written_loop(drive):
    N, steps = 2, 30
    step = PMSM.omega * PMSM.tau
    bridge = pmsm_model(PMSM, step * np.arange(steps + N))
    ref = np.tile([0.0, 120.0], (steps + N, 1))
    run = mpcq.simulate(drive, mpcq.MPC(drive, N), [0.0, 110.0], steps, reference=ref,
                        model=lambda k: (None, bridge[k], None))  # fmt: skip
    mpc = mpcq.MPC(drive, N)
    x, u_prev = np.array([0.0, 110.0]), np.zeros(3, np.int8)
    for k in range(steps):
        sol = mpc.solve(x, reference=ref[k : k + N + 1], u_prev=u_prev, Bd=bridge[k : k + N])
        assert sol.optimal
        u_prev = sol.u[0]
        x = drive.Ad @ x + bridge[k] @ u_prev + drive.w
        np.testing.assert_array_equal(run.patterns[k], u_prev)
        np.testing.assert_allclose(run.x_qs[k + 1], x, rtol=1e-12)


@pytest.mark.parametrize(
    "model, words",
    [
        (lambda k: (None, np.zeros((2, 2)), None), ["model(0) Bd", "(2, 3)"]),
        (lambda k: (None, np.full((2, 3), np.nan), None), ["model(0) Bd", "NaN"]),
        (lambda k: (None, np.zeros((2, 3)), None) if k < 2 else (np.eye(2), None, None), ["same entries"]),
        (lambda k: np.zeros((2, 3)), ["tuple (Ad, Bd, w)"]),
        (np.zeros((2, 3)), ["function k -> (Ad, Bd, w)"]),
    ],
)
def test_a_bad_model_is_refused_in_one_line(drive, model, words):
    ref = np.tile([0.0, 120.0], (12, 1))
    with pytest.raises(MpcqInputError) as err:
        mpcq.simulate(drive, mpcq.MPC(drive, 1), [0.0, 0.0], 10, reference=ref, model=model)
    message = str(err.value)
    assert "\n" not in message and all(word in message for word in words), message


def test_a_policy_that_predicts_with_a_fixed_model_is_refused(drive):
    class Fixed:
        scenario, kind, horizon, has_labels = drive, "surrogate", 1, False
        description = "a fixed-model policy"

        def act_pattern(self, *args, **kwargs):
            return np.zeros(3, np.int8)

    ref = np.tile([0.0, 120.0], (12, 1))
    with pytest.raises(MpcqInputError, match="fixed model"):
        mpcq.simulate(drive, Fixed(), [0.0, 0.0], 10, reference=ref, model=lambda k: (None, drive.Bd, None))
