"""Layer ``evaluate`` (docs/design.md §4): policies judged against the exact MPC, every result one
typed report with one renderer: decision quality (:mod:`~mpcq.evaluate.decisions`), closed loops
(:mod:`~mpcq.evaluate.closed_loop`), whole evaluations (:mod:`~mpcq.evaluate.evaluation`),
transfer studies (:mod:`~mpcq.evaluate.transfer`), ``mpcq simulate``'s report
(:mod:`~mpcq.evaluate.simulation`), the drives (:mod:`~mpcq.evaluate.drives`) and
gym-electric-motor's environments driven by mpcq (:mod:`~mpcq.evaluate.gem`) and output feedback
against the full state (:mod:`~mpcq.evaluate.output_feedback`)."""

from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.evaluate.decisions import DecisionQuality, decision_quality
from mpcq.evaluate.drives import DriveResult, DriveSpec, simulate_drive, simulate_pmsm_drive
from mpcq.evaluate.evaluation import EvaluationReport, evaluate_policy
from mpcq.evaluate.gem import GemMPC, GemOneStep, GemRun, gem_plant, run_gem
from mpcq.evaluate.output_feedback import OutputFeedbackReport, output_feedback_report
from mpcq.evaluate.simulation import SimulationReport
from mpcq.evaluate.transfer import FinetuneReport, ZeroShotReport

__all__ = [
    "ClosedLoopReport",
    "DecisionQuality",
    "DriveResult",
    "DriveSpec",
    "EvaluationReport",
    "FinetuneReport",
    "GemMPC",
    "GemOneStep",
    "GemRun",
    "OutputFeedbackReport",
    "SimulationReport",
    "ZeroShotReport",
    "closed_loop_report",
    "decision_quality",
    "evaluate_policy",
    "gem_plant",
    "output_feedback_report",
    "run_gem",
    "simulate_drive",
    "simulate_pmsm_drive",
]
