"""mpcq.evaluate.gem: gym-electric-motor's finite-set current-control environments driven by mpcq.

The model mpcq builds from an environment's own parameters predicts the environment's next current
(gym-electric-motor integrates the machine with scipy); short closed loops stay optimal and within
the limits. Short runs: CI time is kept small."""

import numpy as np
import pytest

pytest.importorskip("gym_electric_motor")

from mpcq.common.errors import MpcqInputError  # noqa: E402
from mpcq.evaluate.gem import GemMPC, GemOneStep, gem_plant, make_env, run_gem  # noqa: E402

PMSM = "Finite-CC-PMSM-v0"
DC = "Finite-CC-PermExDc-v0"
STEADY = {"speed": 2 * np.pi * 50 / 3, "reference": (0.0, 0.3)}  # 50 Hz electrical, 120 A on q


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id, options", [(PMSM, STEADY), (DC, {})])
def test_the_model_predicts_the_environments_next_current(env_id, options):
    env = make_env(env_id, **options)
    plant = gem_plant(env)
    (state, _), _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    patterns = list(plant.actions)
    for _ in range(40):
        pattern = np.array(patterns[rng.integers(len(patterns))])
        model = plant.stages(state, 1)
        Ad = model.get("Ad", plant.scenario.Ad)
        Bd = model["Bd"][0] if "Bd" in model else plant.scenario.Bd
        w = model.get("w", plant.scenario.w)
        predicted = Ad @ plant.currents(state) + Bd @ pattern + w
        (state, _), _, terminated, _, _ = env.step(plant.actions[tuple(pattern)])
        np.testing.assert_allclose(plant.currents(state), predicted, rtol=1e-6, atol=1e-4)
        if terminated:
            (state, _), _ = env.reset(seed=4)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_the_exact_mpc_closes_the_pmsm_loop_optimally_and_within_the_limits():
    env = make_env(PMSM, **STEADY)
    plant = gem_plant(env, switching_weight=0.0)
    mpc = run_gem(env, GemMPC(plant, 3), 700, seed=0, settle_steps=200).summary()
    one = run_gem(env, GemOneStep(env, plant), 700, seed=0, settle_steps=200).summary()
    assert mpc["all_optimal"] and not mpc["limit_violated"] and not one["limit_violated"]
    # a few amperes of ripple on 120 A, about the one-step enumeration's
    assert mpc["rms_current_error_A"] < 3.0 and one["rms_current_error_A"] < 3.0
    assert mpc["rms_current_error_A"] < 1.1 * one["rms_current_error_A"]
    assert mpc["schema"] == "mpcq-gem-run/1" and mpc["thd_percent"] is None  # under one period


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_the_dc_current_loop_and_a_motor_the_adapter_does_not_know():
    env = make_env(DC)
    run = run_gem(env, GemMPC(gem_plant(env), 3), 300, seed=1, settle_steps=50)
    s = run.summary()
    assert s["all_optimal"] and not s["limit_violated"] and s["switching_frequency_hz"] > 0
    assert run.currents.shape == (301, 1) and run.patterns.shape == (300, 1)
    with pytest.raises(MpcqInputError, match="takes a PMSM") as err:
        gem_plant(make_env("Finite-CC-SeriesDc-v0"))
    assert "\n" not in str(err.value)
