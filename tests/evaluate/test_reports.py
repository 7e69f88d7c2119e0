"""mpcq.evaluate.reports: typed reports that round-trip through JSON, one protocol constant, schema checks."""

import json

import pytest

import mpcq
import mpcq.data as ds
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import read_report
from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL, ClosedLoopProtocol


def test_the_paper_protocol_is_the_test_split():
    assert (PAPER_TEST_PROTOCOL.starts, PAPER_TEST_PROTOCOL.steps, PAPER_TEST_PROTOCOL.seed) == (12, 70, 0)
    assert ds.test_split_config().n == PAPER_TEST_PROTOCOL.samples == 840
    assert ds.test_split_config().steps == PAPER_TEST_PROTOCOL.steps


def test_the_exact_mpc_against_itself_and_a_round_trip(paper, tmp_path):
    protocol = ClosedLoopProtocol(starts=3, steps=15)
    loop = closed_loop_report(mpcq.MPC(paper, 2), protocol=protocol)
    assert [row.dropout for row in loop.rows] == [0, 1]
    assert loop.nominal.ratio == pytest.approx(1.0) and loop.at(1).ratio == pytest.approx(1.0)
    assert loop.at(1).feasible == 1.0 and loop.dropout_ratio > 1.0
    assert len(loop.trajectories[0]) == 3 and loop.trajectories[0][0].x_qs.shape == (16, 2)
    (tmp_path / "loop.json").write_text(json.dumps(loop.to_dict()))
    again = ClosedLoopReport.from_dict(read_report(tmp_path / "loop.json", ClosedLoopReport.SCHEMA))
    assert again == loop and again.to_markdown() == loop.to_markdown()
    assert "| 1 |" in loop.to_markdown() and "exact MPC N=2" in loop.to_markdown()


def test_reports_with_another_schema_are_refused_in_one_line(tmp_path):
    (tmp_path / "old.json").write_text(json.dumps({"schema": "mpcq-closed-loop/0"}))
    with pytest.raises(MpcqInputError, match="schema 'mpcq-closed-loop/0', this mpcq reads") as err:
        read_report(tmp_path / "old.json", ClosedLoopReport.SCHEMA)
    assert "\n" not in str(err.value)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(MpcqInputError, match="not a readable JSON"):
        read_report(tmp_path / "bad.json", ClosedLoopReport.SCHEMA)
    with pytest.raises(MpcqInputError, match="no report at"):
        read_report(tmp_path / "missing.json", ClosedLoopReport.SCHEMA)
    with pytest.raises(MpcqInputError, match="schema None"):
        ClosedLoopReport.from_dict({"rows": []})


def test_evaluate_cli_past_the_alphabet(tmp_path):
    """A per-channel surrogate on m = 20 (no labels): scored on its first patterns against the test
    split, its closed loop from the unit-sphere starts (8 × 40), exit 0, a report without a label
    confusion matrix."""
    import subprocess
    import sys

    from mpcq.core.scenarios.overcomplete import overcomplete
    from mpcq.learn.surrogate import TrainConfig, train_surrogate
    from mpcq.loop.protocol import SPHERE_TEST_PROTOCOL

    sc = overcomplete(20)
    common = dict(steps=20, horizon=2, scenario=sc.name, scenario_data=sc.to_dict())
    ds.generate(ds.GenerationConfig(n=800, **common), tmp_path / "train.parquet", workers=1)
    ds.generate(ds.GenerationConfig(n=120, split="test", **common), tmp_path / "test.parquet", workers=1)
    policy, _ = train_surrogate(
        tmp_path / "train.parquet", TrainConfig(hidden=(64, 64), epochs=10, threads=1)
    )
    policy.save(tmp_path / "model")
    res = subprocess.run(
        [sys.executable, "-m", "mpcq", "evaluate", "model", "--data", "test.parquet", "--out", "ev"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "ev" / "report.json").read_text())
    on_path = report["decisions"]["on_path"]
    assert on_path["rows"] == 120 and on_path["feasible"] == 1.0
    assert 0.0 <= on_path["exact_label_accuracy"] <= on_path["optimal_aware_accuracy"] <= 1.0
    loop = report["closed_loop"]
    assert (loop["starts"], loop["steps"]) == (SPHERE_TEST_PROTOCOL.starts, SPHERE_TEST_PROTOCOL.steps)
    assert loop["rows"][0]["ratio"] >= 1.0 - 1e-9
    assert not (tmp_path / "ev" / "confusion.png").exists()
