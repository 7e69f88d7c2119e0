"""Layer ``evaluate`` (docs/design.md §4): policies judged against the exact MPC, every result one
typed report with one renderer: decision quality (:mod:`~mpcq.evaluate.decisions`), closed loops
(:mod:`~mpcq.evaluate.closed_loop`), whole evaluations (:mod:`~mpcq.evaluate.evaluation`),
transfer studies (:mod:`~mpcq.evaluate.transfer`), ``mpcq simulate``'s report
(:mod:`~mpcq.evaluate.simulation`) and the drives (:mod:`~mpcq.evaluate.drives`)."""

from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.evaluate.decisions import DecisionQuality, decision_quality
from mpcq.evaluate.drives import DriveResult, simulate_drive
from mpcq.evaluate.evaluation import EvaluationReport, evaluate_policy
from mpcq.evaluate.simulation import SimulationReport
from mpcq.evaluate.transfer import FinetuneReport, ZeroShotReport

__all__ = [
    "ClosedLoopReport",
    "DecisionQuality",
    "DriveResult",
    "EvaluationReport",
    "FinetuneReport",
    "SimulationReport",
    "ZeroShotReport",
    "closed_loop_report",
    "decision_quality",
    "evaluate_policy",
    "simulate_drive",
]
