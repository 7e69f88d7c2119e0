"""mpcq.evaluate.output_feedback and `mpcq simulate --measure`: loops from estimates beside
full-state ones under the same process noise; the files; one-line refusals."""

import json

import numpy as np

import mpcq
from mpcq.evaluate.output_feedback import output_feedback_report

from ..helpers import assert_clean_failure, run


def test_the_report_compares_estimates_with_the_full_state_under_the_same_noise():
    sc = mpcq.load_scenario("paper")
    obs = mpcq.Observer.kalman(sc, np.eye(2), 1e-5, 1e-4)
    report = output_feedback_report(sc, mpcq.MPC(sc, 2), obs, points=2, steps=30, measurement_noise=1e-4,
                                    process_noise=1e-5, known_start=True)  # fmt: skip
    s = report.summary()
    assert s["schema"] == "mpcq-output-feedback/1" and s["starts"] == 2 and s["steps"] == 30
    # the same process noise: with the state measured nearly exactly, the two loops stay close
    assert 0.5 < s["ratio"] < 2.0 and s["rms_estimate_error"] < 0.02
    for est, full in zip(report.estimated, report.full_state, strict=True):
        assert est.x_hat is not None and full.x_hat is None
        np.testing.assert_array_equal(est.x_ref, full.x_ref)


def test_cli_simulate_measure(tmp_path):
    proc = run("simulate", "--scenario", "paper", "--measure", "1,0;0,1", "--points", "2", "--steps", "20",
               "--known-start", "--out", str(tmp_path))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "output_feedback.json").read_text())
    assert summary["starts"] == 2 and (tmp_path / "output_feedback.png").read_bytes()[:4] == b"\x89PNG"
    # the paper's states never mix (Ad = I): one coordinate cannot see the other
    assert_clean_failure(run("simulate", "--scenario", "paper", "--measure", "1,0", "--out", str(tmp_path)),
                         "not observable")  # fmt: skip
