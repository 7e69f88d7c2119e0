"""mpcq.evaluate.drives: the npc-drive closed loop and the field's figures."""

import json
import subprocess
import sys

import numpy as np
import pytest

import mpcq
from mpcq.core.scenarios.npc_drive import DRIVE, initial_state, is_drive
from mpcq.evaluate.drives import simulate_drive, thd_percent


def test_thd_of_known_signals():
    spp = 800
    t = np.arange(2 * spp) / spp * 2 * np.pi
    phases = np.column_stack([np.sin(t - k * 2 * np.pi / 3) for k in range(3)])
    assert thd_percent(phases, spp) < 1e-9
    fifth = phases + 0.1 * np.column_stack([np.sin(5 * (t - k * 2 * np.pi / 3)) for k in range(3)])
    assert thd_percent(fifth, spp) == pytest.approx(10.0, rel=1e-9)


def test_the_drive_scenario_is_the_example_model():
    sc = mpcq.load_scenario("npc-drive")
    assert is_drive(sc) and sc.tracking and sc.switching and sc.levels == ((-1, 0, 1),) * 3
    assert sc.h == pytest.approx(25e-6 * 2 * np.pi * 50) and DRIVE.steps_per_period == 800
    np.testing.assert_allclose(sc.Ad[4:, 4:], [[np.cos(sc.h), -np.sin(sc.h)], [np.sin(sc.h), np.cos(sc.h)]])
    x0 = initial_state()
    assert abs(np.linalg.norm(x0[:2]) - np.linalg.norm(x0[4:])) < 1e-12  # the reference starts at i_s
    # the two middle levels of a leg are never skipped: |Δu| <= 1
    sol = mpcq.MPC(sc, 2).solve(x0, None, reference=np.zeros((3, 2)), u_prev=[-1, 0, 1])
    assert np.all(np.abs(sol.u[0] - np.array([-1, 0, 1])) <= 1) and sol.optimal


def test_closed_loop_figures_and_files(tmp_path):
    result = simulate_drive(1, periods=1, settle_periods=1)
    s = result.summary()
    assert s["schema"] == "mpcq-drive/1" and s["statuses"] == {"optimal": 800} and s["steps"] == 800
    assert 0 < s["thd_percent"] < 40 and 10 < s["switching_frequency_hz"] < 2000
    assert s["solve_time_median_s"] <= s["solve_time_p99_s"] <= s["solve_time_max_s"]
    files = result.write(tmp_path)
    assert [f.name for f in files] == ["summary.json", "trajectory.parquet", "currents.png"]
    assert json.loads((tmp_path / "summary.json").read_text())["horizon"] == 1


def test_cli_simulate_on_the_drive(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mpcq", "simulate", "--scenario", "npc-drive", "--horizon", "1",
         "--periods", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "thd_percent",
        "switching_frequency_hz",
        "solve_time_median_s",
        "solve_time_p99_s",
        "statuses",
    ):
        assert key in summary
    assert (tmp_path / "currents.png").read_bytes()[:4] == b"\x89PNG"


def test_the_pmsm_drive_tracks_its_currents_with_a_turning_model(tmp_path):
    from mpcq.evaluate.drives import simulate_pmsm_drive

    result = simulate_pmsm_drive(2, periods=1, settle_periods=0)
    s = result.summary()
    assert s["scenario"] == "pmsm-drive" and s["statuses"] == {"optimal": 1000} and s["current_unit"] == "A"
    # a few amperes of ripple on 120 A: a loop that ignored the rotation would leave the reference
    assert s["rms_current_error"] < 10 and 0 < s["thd_percent"] < 10
    assert 100 < s["switching_frequency_hz"] < 50_000
    # the phase currents are the dq currents turned back at each step's angle: same peak
    assert np.abs(result.currents).max() == pytest.approx(120, rel=0.1)
    files = result.write(tmp_path)
    assert [f.name for f in files] == ["summary.json", "trajectory.parquet", "currents.png"]
