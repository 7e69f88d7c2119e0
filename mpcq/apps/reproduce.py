"""``mpcq reproduce``: every figure of the paper from scratch, and a one-page report beside its numbers.

The run reads top to bottom: directions (Fig. 1 and the mapping figure), datasets from the exact
MPC, the exact MPC's closed loop (Fig. 2(a)), the surrogates (the paper's 3×1200 network and ours;
Fig. 2(b)), the DQN (Figs. 3(a), 3(b)), zero-shot transfer to the rotated system (Figs. 4(a), 4(b)),
to the skewed one (Figs. 5(a), 5(b)), and fine-tuning from transferred vs random weights (Fig. 6).
Everything is seeded (seed 0); everything lands under ``out`` (datasets and models included), so the
user's ``datasets/`` and ``surrogates/`` are never touched.
"""

from __future__ import annotations

import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mpcq.data as ds
from mpcq.apps.bench.recording import now
from mpcq.apps.bench.runner import machine
from mpcq.common.io import atomic_path, read_report, write_json
from mpcq.common.plots import (
    plot_directions,
    plot_emulation,
    plot_first_layer,
    plot_partition,
    plot_two_step_pairs,
)
from mpcq.common.version import __version__
from mpcq.core.loading import load_scenario
from mpcq.evaluate.closed_loop import closed_loop_report
from mpcq.evaluate.decisions import decision_quality, labelled_states
from mpcq.evaluate.transfer import finetune_comparison, zero_shot_report
from mpcq.learn.rl.dqn import DQNConfig, train_dqn
from mpcq.learn.surrogate import TrainConfig, train_surrogate
from mpcq.loop.mpc import MPC
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL
from mpcq.loop.rollout import total_cost

__all__ = [
    "CAPTIONS",
    "PAPER",
    "ROTATE",
    "SIZES",
    "SKEW",
    "STEPS",
    "ReproductionReport",
    "reproduce",
]

ROTATE = [[0.0, 1.0], [-1.0, 0.0]]
SKEW = [[1.0, 0.5], [-0.5, 1.0]]
#: the numbers the paper reports (Section V); the rest of its results are figures
PAPER = {
    "directions": 25,
    "train_rows": 10000,
    "test_rows": 840,
    "train_accuracy": 0.941,
    "test_accuracy": 0.907,
}
#: the paper's sizes, and tiny ones that exercise every step (``quick``, for tests)
SIZES = {
    "full": dict(rows=10000, epochs=None, episodes=None, finetune_episodes=20, seeds=5),
    "quick": dict(rows=600, epochs=2, episodes=15, finetune_episodes=2, seeds=2),
}
STEPS = 12  #: progress messages one run sends
#: (figure key, caption) in the order of the report
CAPTIONS = [
    ("1a", "Fig. 1(a): the quantised directions Bd u of Example 1."),
    ("1b", "Fig. 1(b): greedy (red) vs best (blue) two-step pairs against the LTI steps (black)."),
    ("partition", "Mapping figure: cells of the nearest non-zero direction (red boundaries)."),
    ("2a", "Fig. 2(a): exact MPC (N = 3); blue LTI, red quantised."),
    ("2b", "Fig. 2(b): the MPC surrogate in closed loop."),
    ("3a", "Fig. 3(a): the DQN."),
    ("3b", "Fig. 3(b): the same DQN, one channel dropped at random per step."),
    ("4a", "Fig. 4(a): the surrogate transferred to ż = [[-2,1],[-1,0]] z."),
    ("4b", "Fig. 4(b): the DQN transferred to the same system."),
    ("5a", "Fig. 5(a): directions of paper (black) and of B_o = O B (red)."),
    ("5b", "Fig. 5(b): the DQN mapped to ż = [[-0.5,0],[-1,-2.5]] z."),
    ("6a", "Fig. 6(a): after fine-tuning from random weights (seed 0)."),
    ("6b", "Fig. 6(b): after fine-tuning from the transferred weights (seed 0)."),
    ("6curves", "Fig. 6 learning curves, mean ± std over seeds."),
    ("Q", "Q-network figure: first-layer weights before and after absorbing diag(O⁻¹, O⁻¹)."),
]


def reproduce(
    out: str | Path, progress: Callable[[str], None] = lambda text: None, *, quick: bool = False
) -> ReproductionReport:
    """Regenerate the paper's figures into ``out`` and write ``out/report.md`` and ``out/numbers.json``.

    ``quick`` shrinks every step (600 rows, 2 epochs, 15 DQN episodes, 2 × 2 fine-tuning episodes)
    to check the pipeline; its numbers mean nothing.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    sc = load_scenario("paper")
    al = sc.alphabet()
    numbers: dict[str, Any] = {"directions": len(al)}
    figures: dict[str, str] = {}

    def figure(key: str, path: Path) -> None:
        figures[key] = path.name

    def publish(key: str, source: Path, name: str) -> None:
        """A figure a report wrote into its own folder, also under the paper's name in ``out``."""
        shutil.copyfile(source, out / name)
        figure(key, out / name)

    progress("Fig. 1: directions, two-step pairs, nearest-direction partition")
    figure(
        "1a", plot_directions(al.directions, out / "fig1a_directions.png", title="the 25 directions of paper")
    )
    figure("1b", plot_two_step_pairs(sc.H, sc.Phi, al.directions, out / "fig1b_two_step_pairs.png"))
    figure(
        "partition",
        plot_partition(al.directions, out / "fig_mapping_partition.png", title="nearest non-zero direction"),
    )

    progress("datasets: 10 000 training rows and the 840-row test split from the exact MPC (N = 3)")
    data = out / "data"
    train, test = data / "paper-N3-train.parquet", data / "paper-N3-test.parquet"
    size = SIZES["quick" if quick else "full"]
    ds.generate(ds.train_split_config("paper", 3, n=size["rows"]), train, command="mpcq reproduce")
    ds.generate(ds.test_split_config("paper", 3), test, command="mpcq reproduce")
    rotated_test = data / "paper-rotated-N3-test.parquet"
    ds.generate(ds.test_split_config("paper-rotated", 3), rotated_test, command="mpcq reproduce")
    numbers["train_rows"], numbers["test_rows"] = (
        len(labelled_states(train, sc, 3).labels),
        len(labelled_states(test, sc, 3).labels),
    )

    progress("Fig. 2(a): the exact MPC in closed loop")
    mpc_runs = PAPER_TEST_PROTOCOL.run(MPC(sc, 3), sc)
    numbers["mpc_cost"] = total_cost(mpc_runs)
    figure("2a", plot_emulation(mpc_runs, out / "fig2a_mpc.png", title="exact MPC (N = 3) on paper"))

    surrogates = {}
    x_qs, x_ref, labels, *_ = labelled_states(test, sc, 3)
    for arch in ("paper", "default"):
        progress(f"surrogate: training the {arch} architecture")
        policy, _ = train_surrogate(train, TrainConfig(arch=arch, seed=0, epochs=size["epochs"]))
        policy.save(out / "models" / f"surrogate-{arch}")
        q = decision_quality(policy, sc, 3, x_qs, x_ref, labels)
        loop = closed_loop_report(policy)
        runs = loop.trajectories
        surrogates[arch] = policy
        numbers[f"surrogate_{arch}"] = {
            "train_accuracy": policy.meta["metrics"]["train_accuracy"],
            "test_exact_label": q.exact_label_accuracy,
            "test_optimal_aware": q.optimal_aware_accuracy,
            "test_mean_regret": q.mean_regret,
            "closed_loop_ratio": loop.nominal.ratio,
            "dropout_feasible": loop.at(1).feasible,
            "seconds": policy.meta["training"].get("seconds"),
        }
        if arch == "default":
            figure(
                "2b",
                plot_emulation(runs[0], out / "fig2b_surrogate.png", title="MPC surrogate (ours) on paper"),
            )
        else:
            plot_emulation(
                runs[0], out / "fig2b_surrogate_paper_arch.png", title="MPC surrogate, 3×1200 network"
            )

    progress("Figs. 3(a), 3(b): the DQN (Algorithm 1), without and with dropout")
    config = DQNConfig(seed=0) if size["episodes"] is None else DQNConfig(seed=0, episodes=size["episodes"])
    dqn, history = train_dqn(config)
    dqn.save(out / "models" / "dqn")
    loop = closed_loop_report(dqn)
    runs = loop.trajectories
    numbers["dqn"] = {
        "cost": loop.nominal.policy_cost,
        "yardsticks": loop.nominal.yardsticks,
        "ratio": loop.nominal.ratio,
        "dropout_ratio": loop.dropout_ratio,
        "dropout_feasible": loop.at(1).feasible,
        "seconds": history.seconds,
    }
    figure("3a", plot_emulation(runs[0], out / "fig3a_dqn.png", title="DQN on paper"))
    figure(
        "3b",
        plot_emulation(runs[1], out / "fig3b_dqn_dropout.png", title="DQN, one channel dropped per step"),
    )

    progress("Figs. 4(a), 4(b): zero-shot transfer to H_o = [[-2,1],[-1,0]] (O = [[0,1],[-1,0]])")
    for key, policy, name in (("4a", surrogates["default"], "surrogate"), ("4b", dqn, "dqn")):
        extra = dict(source_data=test, target_data=rotated_test) if policy.kind == "surrogate" else {}
        report = zero_shot_report(policy, ROTATE, "paper-rotated", **extra)
        folder = out / f"transfer-{name}-rotated"
        report.write(folder)
        publish(key, folder / "transfer_closed_loop.png", f"fig{key}_transfer_{name}.png")
        numbers[f"transfer_{name}"] = {
            "cost_ratio": report.cost_ratio,
            "check": report.check,
            **(
                {
                    "source_accuracy": report.decisions["source"]["optimal_aware_accuracy"],
                    "target_accuracy": report.decisions["target"]["optimal_aware_accuracy"],
                }
                if report.decisions
                else {}
            ),
        }

    progress("Figs. 5(a), 5(b): the skewed system (O = [[1,.5],[-.5,1]], not a similarity)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = zero_shot_report(dqn, SKEW, "paper-skewed", allow_nonsimilar=True)
    folder = out / "transfer-dqn-skewed"
    report.write(folder)
    publish("5a", folder / "alphabets.png", "fig5a_directions.png")
    publish("5b", folder / "transfer_closed_loop.png", "fig5b_transfer.png")
    numbers["transfer_skewed"] = {
        "warning": str(caught[0].message) if caught else None,
        "cost": report.target_loop.nominal.policy_cost,
        "yardsticks": report.target_loop.nominal.yardsticks,
    }

    progress("Fig. 6: 20 fine-tuning episodes from transferred vs random weights, 5 seeds")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the non-similarity, reported above
        tuned = finetune_comparison(
            dqn,
            SKEW,
            "paper-skewed",
            episodes=size["finetune_episodes"],
            seeds=size["seeds"],
            allow_nonsimilar=True,
        )
    folder = out / "finetune-dqn-skewed"
    tuned.write(folder)
    publish("6a", folder / "finetune_random.png", "fig6a_finetune_random.png")
    publish("6b", folder / "finetune_transferred.png", "fig6b_finetune_transferred.png")
    publish("6curves", folder / "finetune_curves.png", "fig6_curves.png")
    absorbed = tuned.policies["init"]  # the transferred network both fine-tuning arms compare against
    figure("Q", plot_first_layer(dqn.layers[0][0], absorbed.layers[0][0], out / "fig_q_parameters.png"))
    numbers["finetune"] = {
        "summary": tuned.summary,
        "zero_shot_cost": tuned.zero_shot_cost,
        "yardstick": tuned.yardstick,
        "transferred_lower": tuned.transferred_lower,
        "episodes": tuned.episodes,
        "seeds": tuned.seeds,
    }

    numbers["seconds"] = time.perf_counter() - start
    numbers["quick"] = quick
    progress("report")
    about = {
        "command": "mpcq reproduce" + (" --quick" if quick else ""),
        "created": now(),
        "machine": machine(),
        "package_version": __version__,
    }
    result = ReproductionReport(numbers, figures, about)
    write_json(out / "numbers.json", result.to_dict())
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(result.to_markdown())
    return result


@dataclass(frozen=True)
class ReproductionReport:
    """What ``mpcq reproduce`` measured (``numbers``) and drew (``figures``: key -> file name), and
    its provenance (``about``: the ``command``, when it was ``created``, the ``machine`` and the
    ``package_version``, as every recorded report carries them)."""

    numbers: dict
    figures: dict
    about: dict

    SCHEMA = "mpcq-reproduce/2"
    ABOUT = ("command", "created", "machine", "package_version")

    def to_dict(self) -> dict:
        return {"schema": self.SCHEMA, **self.about, "figures": self.figures, "numbers": self.numbers}

    @classmethod
    def read(cls, path: str | Path) -> ReproductionReport:
        """A ``numbers.json`` written by :func:`reproduce` (refused in one line if its schema differs)."""
        data = read_report(path, cls.SCHEMA, "reproduction report")
        return cls(data["numbers"], data["figures"], {key: data[key] for key in cls.ABOUT})

    def to_markdown(self) -> str:
        """The one-page report: :meth:`table_markdown` and every figure with its caption."""
        lines = [self.table_markdown(), ""]
        for key, caption in CAPTIONS:
            lines += [f"**{caption}**", "", f"![{key}]({self.figures[key]})", ""]
        return "\n".join(lines)

    def table_markdown(self) -> str:
        """The title, the run's description and the table of the paper's numbers beside ours."""
        numbers = self.numbers
        sp, sd = numbers["surrogate_paper"], numbers["surrogate_default"]
        dq, ts, td = numbers["dqn"], numbers["transfer_surrogate"], numbers["transfer_dqn"]
        ft, sk = numbers["finetune"], numbers["transfer_skewed"]
        t, r = ft["summary"]["transferred"], ft["summary"]["random"]
        rows = [
            ("directions in the alphabet (Example 1)", "25", f"{numbers['directions']}"),
            ("training rows from the MPC", "10 000", f"{numbers['train_rows']:,}"),
            ("test rows (unit-circle starts)", "840", f"{numbers['test_rows']}"),
            (
                "training accuracy, 1200-1200-1200 network, 20 epochs",
                "94.1 %",
                f"{sp['train_accuracy']:.1%} (exact label)",
            ),
            (
                "test accuracy, same network",
                "90.7 %",
                f"{sp['test_exact_label']:.1%} exact label, {sp['test_optimal_aware']:.1%} optimal-aware",
            ),
            (
                "test accuracy, our default 128×128 network",
                "–",
                f"{sd['test_exact_label']:.1%} exact label, {sd['test_optimal_aware']:.1%} optimal-aware",
            ),
            (
                "surrogate closed loop vs exact MPC (Σ‖e‖² ratio)",
                "figure only",
                f"{sd['closed_loop_ratio']:.3f} (ours), {sp['closed_loop_ratio']:.3f} (3×1200)",
            ),
            (
                "DQN emulates (Fig. 3a)",
                "figure only",
                f"Σ‖e‖² {dq['cost']:.4f} = {dq['ratio']:.3f}× the reward-matched MPC "
                f"({list(dq['yardsticks'].values())[0]:.4f}); paper-weights MPC "
                f"{list(dq['yardsticks'].values())[1]:.4f}",
            ),
            (
                "DQN with one channel dropped per step (Fig. 3b)",
                "degraded, still emulates",
                f"{dq['dropout_ratio']:.2f}× its no-dropout cost, {dq['dropout_feasible']:.0%} feasible",
            ),
            (
                "surrogate transferred to H_o = [[-2,1],[-1,0]] (Fig. 4a)",
                "can be transferred",
                f"optimal-aware accuracy {ts['target_accuracy']:.1%} on the target vs "
                f"{ts['source_accuracy']:.1%} on the source; cost ratio {ts['cost_ratio']:.4f}",
            ),
            (
                "DQN transferred to the same system (Fig. 4b)",
                "can be transferred",
                f"cost ratio {td['cost_ratio']:.4f}",
            ),
            (
                "DQN mapped to H_o = [[-0.5,0],[-1,-2.5]] (Fig. 5b)",
                "emulates",
                f"Σ‖e‖² {sk['cost']:.4f} vs reward-matched MPC {list(sk['yardsticks'].values())[0]:.4f}; "
                "not a similarity (eigenvalues −0.5, −2.5 vs −1, −1): a heuristic",
            ),
            (
                f"{ft['episodes']} episodes from transferred vs random weights (Fig. 6; paper: 20)",
                "transferred is better",
                f"{t['mean']:.4f} ± {t['std']:.4f} vs {r['mean']:.4f} ± {r['std']:.4f} "
                f"({ft['seeds']} seeds); "
                + ("transferred lower" if ft["transferred_lower"] else "transferred NOT lower"),
            ),
        ]
        lines = [
            "# Reproduction of *Emulation Learning for Neuromimetic Systems*",
            "",
            ("**`--quick` run: tiny sizes, the numbers below mean nothing.**\n\n" if numbers["quick"] else "")
            + f"`{self.about['command']}` in {numbers['seconds'] / 60:.1f} min on this machine "
            f"({self.about['machine'].get('cpu', 'cpu unknown')}, mpcq {self.about['package_version']}, "
            f"{self.about['created']}), seed 0 throughout "
            "(fine-tuning: seeds 0–4). Accuracy: *exact label* is the paper's metric (the label equals "
            "the MPC's canonical optimal move); *optimal-aware* also counts a move whose best cost ties "
            "the optimum (several moves are often optimal).",
            "",
            "| quantity | paper | this run |",
            "|---|---|---|",
            *(f"| {a} | {b} | {c} |" for a, b, c in rows),
        ]
        return "\n".join(lines)
