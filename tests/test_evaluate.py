"""mpcq.evaluate: typed reports that round-trip through JSON, one protocol constant, schema checks."""

import json

import pytest

import mpcq
from mpcq import dataset as ds
from mpcq.errors import MpcqInputError
from mpcq.evaluate import ClosedLoopReport, closed_loop_report
from mpcq.io import read_report
from mpcq.simulate import PAPER_TEST_PROTOCOL, ClosedLoopProtocol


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
