"""mpcq.loop.observer: the Kalman gain against the Riccati equation and python-control's dlqe,
Luenberger poles, one-line refusals, the closed loop from outputs against a hand-written loop, the
estimate error against the steady covariance, offset-free tracking with a disturbance model."""

import numpy as np
import pytest

import mpcq
from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.loop.observer import Observer


def oscillator() -> Scenario:
    """A damped oscillator on three ternary channels, emulating a faster one: one position output
    sees both states (the paper's own Ad = I would not: its states never mix)."""
    return Scenario.from_matrices(
        name="oscillator", A=[[0.0, 1.0], [-1.0, -0.3]], B=[[0.0, 0.5, 0.0], [1.0, 0.0, -1.0]], h=0.1,
        H=[[-1.0, 0.5], [-0.5, -1.0]], P=np.eye(2), Q=np.eye(2), R=0.01 * np.eye(3),
    )  # fmt: skip


@pytest.fixture(scope="module")
def paper():
    return oscillator()


def test_the_kalman_gain_solves_the_riccati_equation_and_equals_dlqe(paper):
    A, Cm = paper.Ad, np.array([[1.0, 0.0]])
    W, V = np.diag([1e-4, 4e-4]), np.array([[4e-4]])
    obs = Observer.kalman(paper, Cm, W, V)
    P = obs.covariance
    # the prior covariance is the fixed point of predict(correct(P))
    posterior = P - P @ Cm.T @ np.linalg.solve(Cm @ P @ Cm.T + V, Cm @ P)
    np.testing.assert_allclose(A @ posterior @ A.T + W, P, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(obs.gain, P @ Cm.T @ np.linalg.inv(Cm @ P @ Cm.T + V), rtol=1e-10)
    control = pytest.importorskip("control")
    L, P_control, _ = control.dlqe(A, np.eye(2), Cm, W, V)
    np.testing.assert_allclose(P, P_control, rtol=1e-10)
    np.testing.assert_allclose(A @ obs.gain, L, rtol=1e-10)  # python-control's predictor form


def test_luenberger_places_the_poles_of_the_estimate_error(paper):
    Cm = np.array([[0.0, 1.0]])
    obs = Observer.luenberger(paper, Cm, [0.5, 0.6])
    error_map = (np.eye(2) - obs.gain @ Cm) @ paper.Ad
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(error_map).real), [0.5, 0.6], atol=1e-9)


def _decoupled() -> Scenario:
    return Scenario.from_matrices(
        Ad=np.diag([0.9, 0.8]), Bd=[[0.1], [0.1]], h=0.1, C=[[1.0, 1.0]], P=[[1.0]], Q=[[1.0]], R=[[0.1]],
        levels=[-1, 0, 1],
    )  # fmt: skip


@pytest.mark.parametrize(
    "build, words",
    [
        (lambda sc: Observer.kalman(_decoupled(), [[1.0, 0.0]], 1e-3, 1e-3), ["not observable", "Cm"]),
        (lambda sc: Observer.kalman(sc, [[1.0, 0.0, 0.0]], 1e-3, 1e-3), ["`Cm`", "n=2 columns"]),
        (lambda sc: Observer.kalman(sc, [[1.0, 0.0]], 1e-3, [[0.0]]), ["`V`", "positive definite"]),
        (lambda sc: Observer.kalman(sc, [[1.0, 0.0]], [-1.0, 1.0], 1e-3), ["`W`", "semidefinite"]),
        (lambda sc: Observer.kalman(sc, [[np.nan, 0.0]], 1e-3, 1e-3), ["`Cm`", "NaN"]),
        (lambda sc: Observer.luenberger(sc, [[1.0, 0.0]], [0.5, 1.5]), ["unit disk"]),
        (lambda sc: Observer.luenberger(sc, [[1.0, 0.0]], [0.5]), ["`poles`", "2 finite numbers"]),
        (lambda sc: Observer.kalman(sc, [[1.0, 0.0]], 1e-3, 1e-3, disturbance="state"), ["not observable"]),
        (lambda sc: Observer.kalman(sc, [[1.0, 0.0]], 1e-3, 1e-3, disturbance="input"), ["`disturbance`"]),
    ],
)
def test_bad_observers_are_refused_in_one_line(paper, build, words):
    with pytest.raises(MpcqInputError) as err:
        build(paper)
    message = str(err.value)
    assert "\n" not in message and all(word in message for word in words), message


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda obs: obs.correct([np.nan]), "`y` contains NaN"),
        (lambda obs: obs.correct(np.zeros(2)), "`y` must be 1 measurements"),
        (lambda obs: obs.correct(["a"]), "`y` must be a matrix of numbers"),
        (lambda obs: obs.predict(np.zeros(2, np.int8)), "`u` must be the applied pattern, 3 levels"),
        (lambda obs: obs.predict(np.array(["a", "b", "c"])), "`u` must be the applied pattern"),
        (lambda obs: obs.predict(np.zeros(3), Bd=np.zeros((2, 2))), "Bd"),
        (lambda obs: obs.update(np.zeros(2, np.int8), [0.1]), "`u` must be the applied pattern, 3 levels"),
        (lambda obs: obs.update(np.zeros(3), [np.inf]), "`y` contains NaN"),
        (lambda obs: obs.update([0, 1, 0], np.zeros(3)), "`y` must be 1 measurements"),
    ],
)
def test_bad_measurements_and_patterns_are_refused_and_change_nothing(paper, call, words):
    obs = Observer.kalman(paper, [[1.0, 0.0]], 1e-4, 4e-4, x0=[0.3, -0.1])
    obs.correct([0.25])
    before = obs.x_hat
    with pytest.raises(MpcqInputError, match=words):
        call(obs)
    np.testing.assert_array_equal(obs.x_hat, before)
    obs.predict(np.zeros(3, np.int8))  # the observer goes on as if the bad call had not been made
    np.testing.assert_allclose(obs.x_hat, paper.Ad @ before)


def test_the_compiled_updates_are_the_filter_equations_for_every_kind_of_input(paper):
    """correct and predict (one compiled call each, reading y and u as float64 1-D without looking)
    against the equations in numpy: lists, int8 patterns, float32 and strided measurements, two
    predictions in a row, a step's own model, and the disturbance-augmented state."""
    Cm = np.array([[1.0, 0.0]])
    for disturbance in (None, np.array([[1.0], [0.0]])):
        obs = Observer.kalman(paper, Cm, 1e-4, 4e-4, x0=[0.3, -0.1], disturbance=disturbance)
        size = obs.gain.shape[0]
        A = np.eye(size)
        A[:2, :2] = paper.Ad
        if disturbance is not None:
            A[:2, 2:] = disturbance
        B = np.zeros((size, paper.m))
        B[:2] = paper.Bd
        Ca = np.hstack([Cm, np.zeros((1, size - 2))])
        z = np.r_[0.3, -0.1, np.zeros(size - 2)]
        measurements = [
            [0.25],
            np.array([0.2], np.float32),
            np.array([0.0, 0.1, 0.0])[1::2],
            np.array([-0.05]),
        ]
        patterns = [[1, 0, -1], np.array([0, 1, 1], np.int8), np.array([-1.0, 0.0, 1.0])]
        for k, y in enumerate(measurements):
            z = z + obs.gain @ (np.asarray(y, float) - Ca @ z)
            np.testing.assert_allclose(obs.correct(y), z[:2], rtol=1e-13, atol=1e-15)
            u = np.asarray(patterns[k % len(patterns)], float)
            z = A @ z + B @ u
            obs.predict(patterns[k % len(patterns)])
            z = A @ z + B @ u  # and again: the second prediction starts from the last prior
            obs.predict(u)
            np.testing.assert_allclose(obs.x_hat, z[:2], rtol=1e-13, atol=1e-15)
        if disturbance is not None:
            np.testing.assert_allclose(obs.d_hat, z[2:], rtol=1e-13, atol=1e-15)
        moved_Ad, moved_Bd, moved_w = 0.9 * paper.Ad, -paper.Bd, np.array([0.01, -0.02])
        z = z + obs.gain @ (np.array([0.1]) - Ca @ z)
        obs.correct([0.1])
        obs.predict(patterns[0], Ad=moved_Ad, Bd=moved_Bd, w=moved_w)
        A[:2, :2], B[:2] = moved_Ad, moved_Bd
        z = A @ z + B @ np.asarray(patterns[0], float) + np.r_[moved_w, np.zeros(size - 2)]
        np.testing.assert_allclose(obs.x_hat, z[:2], rtol=1e-13, atol=1e-15)
        obs.predict(patterns[1])  # the step's model was that step's only: the scenario's again
        A[:2, :2], B[:2] = paper.Ad, paper.Bd
        np.testing.assert_allclose(obs.x_hat, (A @ z + B @ patterns[1])[:2], rtol=1e-13, atol=1e-15)


def test_update_is_predict_then_correct_in_one_call(paper):
    """update(u, y) gives, bit for bit, what predict(u) then correct(y) give, for int8, float and
    list patterns, with and without a disturbance model."""
    rng = np.random.default_rng(4)
    for disturbance in (None, np.array([[1.0], [0.0]])):
        one = Observer.kalman(paper, [[1.0, 0.0]], 1e-4, 4e-4, x0=[0.3, -0.1], disturbance=disturbance)
        two = one.with_prior([0.3, -0.1])
        np.testing.assert_array_equal(one.correct([0.2]), two.correct([0.2]))
        for k in range(300):
            u = rng.integers(-1, 2, size=paper.m).astype(np.int8)
            u = (u, u.astype(float), u.tolist())[k % 3]
            y = rng.normal(size=1)
            two.predict(u)
            np.testing.assert_array_equal(one.update(u, y), two.correct(y))
        if disturbance is not None:
            np.testing.assert_array_equal(one.d_hat, two.d_hat)


def test_the_estimates_returned_stay_what_they_were(paper):
    """correct returns rows of blocks it allocates once per many: every estimate returned keeps its
    value through later updates and across blocks."""
    obs = Observer.kalman(paper, [[1.0, 0.0]], 1e-4, 4e-4, x0=[0.3, -0.1])
    rng = np.random.default_rng(0)
    returned, copies = [], []
    for _ in range(600):
        returned.append(obs.correct(rng.normal(size=1)))
        copies.append(obs.x_hat)
        obs.predict(rng.integers(-1, 2, size=paper.m).astype(np.int8))
    np.testing.assert_array_equal(np.array(returned), np.array(copies))
    assert len({id(x) for x in returned}) == len(returned)


def test_the_closed_loop_from_outputs_is_the_hand_written_loop(paper):
    Cm, V, W = np.array([[1.0, 0.0]]), 4e-4, 1e-4
    obs = Observer.kalman(paper, Cm, W, V)
    mpc = mpcq.MPC(paper, 2)
    x0, steps, seed = np.array([0.6, -0.3]), 25, 3
    run = mpcq.simulate(paper, mpc, x0, steps, observer=obs, measurement_noise=V, process_noise=W, seed=seed)
    measure_rng, process_rng = np.random.default_rng([seed, 9, 0]), np.random.default_rng([seed, 9, 1])
    hand = Observer.kalman(paper, Cm, W, V)
    x, x_ref, sd_v, sd_w = x0.copy(), x0.copy(), np.sqrt(V), np.sqrt(W)
    for k in range(steps):
        y = Cm @ x + sd_v * measure_rng.standard_normal(1)
        x_hat = hand.correct(y)
        np.testing.assert_allclose(run.x_hat[k], x_hat, rtol=1e-12)
        u = mpc.solve(x_hat, x_ref).u[0]  # the warm start changes no optimal answer
        np.testing.assert_array_equal(run.patterns[k], u)
        hand.predict(u)
        x = paper.Ad @ x + paper.Bd @ u + sd_w * process_rng.standard_normal(2)
        x_ref = paper.Phi @ x_ref
        np.testing.assert_allclose(run.x_qs[k + 1], x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(run.x_hat[-1], hand.x_hat)
    assert run.estimate_errors.shape == (steps + 1, 2)


def test_the_estimate_error_matches_the_steady_covariance(paper):
    """Over a long run with known inputs the posterior error's mean square is the trace of the steady
    posterior covariance (P - P Cm' (Cm P Cm' + V)^-1 Cm P), within 10 %."""
    Cm, W, V = np.array([[1.0, 0.0]]), np.diag([1e-4, 4e-4]), np.array([[4e-4]])
    obs = Observer.kalman(paper, Cm, W, V)
    P = obs.covariance
    posterior = P - P @ Cm.T @ np.linalg.solve(Cm @ P @ Cm.T + V, Cm @ P)
    rng = np.random.default_rng(0)
    x, errors = np.zeros(2), []
    for k in range(20_000):
        x_hat = obs.correct(Cm @ x + np.sqrt(V[0, 0]) * rng.standard_normal(1))
        if k >= 200:
            errors.append(x - x_hat)
        u = rng.integers(-1, 2, size=paper.m).astype(np.int8)
        obs.predict(u)
        x = paper.Ad @ x + paper.Bd @ u + np.sqrt(np.diag(W)) * rng.standard_normal(2)
    measured = float(np.mean(np.sum(np.array(errors) ** 2, axis=1)))
    assert measured == pytest.approx(np.trace(posterior), rel=0.10)


def test_a_disturbance_model_makes_tracking_offset_free():
    """A constant disturbance the controller's model does not have: without a disturbance model the
    loop settles off the reference, with one its mean error is (nearly) zero."""
    nominal = Scenario.from_matrices(
        Ad=[[0.9]], Bd=[[0.02]], h=0.1, P=[[1.0]], Q=[[1.0]], R=[[0.0]], levels=list(range(-8, 9)), S1=[0.0],
    )  # fmt: skip
    plant = Scenario.from_matrices(**{**nominal.to_dict(), "w": [0.03]})
    reference = np.full((400, 1), 1.0)
    offsets = {}
    for disturbance in (None, "state"):
        obs = Observer.kalman(nominal, [[1.0]], 1e-6, 1e-4, disturbance=disturbance)
        run = mpcq.simulate(plant, mpcq.MPC(nominal, 3), [0.0], 300, reference=reference, observer=obs,
                            measurement_noise=1e-6, seed=1)  # fmt: skip
        offsets[disturbance] = float(np.mean(run.errors[-100:]))
    assert abs(offsets[None]) > 0.05  # the disturbance pushes the uncorrected loop off
    assert abs(offsets["state"]) < 0.2 * abs(offsets[None])
