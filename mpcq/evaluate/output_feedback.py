"""Output feedback (docs/design.md §9): a controller run from an observer's estimates, against the
same controller with the whole state measured, under the same noise.

:func:`output_feedback_report` runs the emulation scenario's closed loops from unit-circle (or
unit-sphere) starts twice with the same seeds: once from the observer's estimates of the measured
outputs ``y = Cm x + v``, once full-state, both with the same process noise. Its
:class:`OutputFeedbackReport` gives per start the true Σ‖e‖² of each, their ratio and the RMS
estimate error, as a table and a figure (true against estimated states).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.plots import pyplot, save_figure
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.loop.observer import Observer
from mpcq.loop.protocol import start_points
from mpcq.loop.rollout import Trajectory, simulate

__all__ = ["OutputFeedbackReport", "output_feedback_report"]

SCHEMA = "mpcq-output-feedback/1"


@dataclass(frozen=True)
class OutputFeedbackReport:
    """Closed loops from estimates beside full-state ones, start by start, under the same noise."""

    scenario: str
    title: str
    estimated: list  #: Trajectory per start, from the observer's estimates
    full_state: list  #: Trajectory per start, the whole state measured
    measurement_noise: Any
    process_noise: Any

    def rows(self) -> list[dict]:
        out = []
        for est, full in zip(self.estimated, self.full_state, strict=True):
            err = est.estimate_errors
            ratio = est.tracking_cost / full.tracking_cost if full.tracking_cost > 0 else float("inf")
            out.append(
                {
                    "start": est.x_ref[0].tolist(),
                    "cost_output_feedback": est.tracking_cost,
                    "cost_full_state": full.tracking_cost,
                    "ratio": ratio,
                    "rms_estimate_error": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
                }
            )
        return out

    def summary(self) -> dict:
        rows = self.rows()
        est = sum(r["cost_output_feedback"] for r in rows)
        full = sum(r["cost_full_state"] for r in rows)
        return {
            "schema": SCHEMA,
            "scenario": self.scenario,
            "title": self.title,
            "starts": len(rows),
            "steps": len(self.estimated[0].labels),
            "cost_output_feedback": est,
            "cost_full_state": full,
            "ratio": est / full if full > 0 else float("inf"),
            "rms_estimate_error": float(np.sqrt(np.mean([r["rms_estimate_error"] ** 2 for r in rows]))),
            "rows": rows,
        }

    def to_markdown(self) -> str:
        s = self.summary()
        lines = [
            f"Output feedback ({self.title}), {s['steps']} steps from {s['starts']} starts: Σ‖e‖² "
            f"{s['cost_output_feedback']:.4g} from estimates against {s['cost_full_state']:.4g} full-state "
            f"({s['ratio']:.3f}×), RMS estimate error {s['rms_estimate_error']:.3g}.",
            "",
            "| start | Σ‖e‖² from estimates | full state | ratio | RMS estimate error |",
            "|---|---|---|---|---|",
        ]
        for row in s["rows"]:
            start = " ".join(f"{v:+.3f}" for v in row["start"])
            lines.append(
                f"| {start} | {row['cost_output_feedback']:.4f} | {row['cost_full_state']:.4f} | "
                f"{row['ratio']:.3f} | {row['rms_estimate_error']:.4f} |"
            )
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path) -> Path:
        """True against estimated states of the first start, and the estimate error's norm of all."""
        plt = pyplot()
        first: Trajectory = self.estimated[0]
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
        k = np.arange(len(first.x_qs))
        for i in range(first.x_qs.shape[1]):
            (line,) = ax.plot(k, first.x_qs[:, i], lw=1.0, label=f"x_{i}")
            ax.plot(k, first.x_hat[:, i], ls="--", lw=1.0, color=line.get_color(), label=f"x̂_{i}")
        ax.set_xlabel("step")
        ax.set_title(f"{self.title}\ntrue (solid) and estimated (dashed), first start", fontsize=9)
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
        for run in self.estimated:
            bx.semilogy(np.linalg.norm(run.estimate_errors, axis=1) + 1e-16, lw=0.8)
        bx.set_xlabel("step")
        bx.set_ylabel("‖x − x̂‖")
        bx.set_title("estimate error, every start", fontsize=9)
        bx.grid(alpha=0.3)
        return save_figure(fig, path)


def output_feedback_report(
    scenario: Scenario | str,
    controller: PatternPolicy,
    observer: Observer,
    *,
    points: int = 8,
    steps: int = 100,
    measurement_noise: Any = None,
    process_noise: Any = None,
    seed: int = 0,
    known_start: bool = False,
) -> OutputFeedbackReport:
    """``controller`` in closed loop from ``points`` starts (:func:`~mpcq.loop.protocol.start_points`)
    from ``observer``'s estimates and full-state, start ``i`` with noise seed ``seed + i`` in both.

    The observer starts from its own prior (``known_start=False``: it must find the start from the
    measurements), or from each true start (``known_start=True``)."""
    sc = load_scenario(scenario)
    if sc.tracking:
        raise MpcqInputError(
            f"scenario '{sc.name}' tracks an output reference: run mpcq.simulate(..., observer=...) "
            "with a reference from Python"
        )
    if points < 1:
        raise MpcqInputError(f"`points` must be >= 1, got {points}")
    estimated, full = [], []
    for i, x0 in enumerate(start_points(points, sc.n, seed)):
        start = observer.with_prior(x0) if known_start else observer
        estimated.append(
            simulate(
                sc,
                controller,
                x0,
                steps,
                seed=seed + i,
                observer=start,
                measurement_noise=measurement_noise,
                process_noise=process_noise,
            )  # fmt: skip
        )
        full.append(simulate(sc, controller, x0, steps, seed=seed + i, process_noise=process_noise))
    outputs = observer.Cm.shape[0]
    title = (
        f"{sc.name}: {controller.description}, {observer.kind} observer of {outputs} "
        f"output{'s' if outputs > 1 else ''}"
    )
    return OutputFeedbackReport(sc.name, title, estimated, full, measurement_noise, process_noise)
