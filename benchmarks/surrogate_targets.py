"""The surrogate protocol of the paper, with the defaults users run, over several training seeds.

    python benchmarks/surrogate_targets.py            # about 5 minutes
    python benchmarks/surrogate_targets.py --seeds 2 --skip-paper   # quicker

1. ``mpcq generate --n 10000`` (timed as a user runs it: a fresh process, wall clock, 3 runs after a
   first one, which in a fresh checkout compiles the kernels), the
   test split ``mpcq generate --split test`` (840 rows, unit-circle starts) and an off-path test set
   (the same starts, ``--perturb 0.02``), all in a scratch folder.
2. ``train-surrogate`` defaults for each seed, and ``--arch paper`` (3 × 1200, 20 epochs) once.
3. For each model: optimal-aware and exact-label accuracy, mean/max regret on the test split and on
   the off-path rows, closed loop from the 12 test starts (70 steps) against the exact MPC, with and
   without one channel dropped per step, training time and single/batched decision latency.

Writes ``benchmarks/results/surrogate_targets.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpcq.apps.bench.recording import provenance, publish
from mpcq.apps.bench.timing import policy_latency
from mpcq.common.io import read_report
from mpcq.data.store import load_dataset, vectors
from mpcq.evaluate.closed_loop import ClosedLoopReport, closed_loop_report
from mpcq.evaluate.decisions import decision_quality
from mpcq.learn.surrogate import TrainConfig, train_surrogate

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-surrogate-targets/1"


def timed_generate(folder: Path, args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "mpcq", "generate", *args], cwd=folder, check=True, capture_output=True
    )
    return time.perf_counter() - start


def evaluate(policy, test: Path, offpath: Path) -> dict:
    sc = policy.scenario
    out = {}
    for key, path in (("test", test), ("off_path", offpath)):
        table, _ = load_dataset(path, scenario=sc, horizon=policy.horizon)
        rows = np.ones(table.num_rows, bool)
        if "perturbed" in table.column_names:
            rows = table.column("perturbed").to_numpy()
        q = decision_quality(
            policy,
            sc,
            policy.horizon,
            vectors(table, "x_qs")[rows],
            vectors(table, "x_ref")[rows],
            table.column("label").to_numpy()[rows],
        )
        out[key] = q.summary()
    out["closed_loop"] = closed_loop_report(policy).to_dict()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--skip-paper", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw the Markdown from the JSON.")
    args = parser.parse_args()
    if args.render_only:
        report = read_report(args.out / "surrogate_targets.json", SCHEMA, "surrogate-targets report")
        publish(report, args.out, "surrogate_targets", render, json=False)
        return
    scratch = Path(tempfile.mkdtemp(prefix="mpcq-surrogate-"))
    # the first run of a fresh checkout compiles the kernels into numba's cache (a minute here):
    # recorded apart, so that the three timed runs are what every later run takes
    first = timed_generate(scratch, ["--n", "10000", "--out", "datasets/first.parquet"])
    gen_times = []
    for i in range(3):
        target = f"datasets/run{i}.parquet"
        gen_times.append(timed_generate(scratch, ["--n", "10000", "--out", target]))
    train = scratch / "datasets" / "run0.parquet"
    timed_generate(scratch, ["--split", "test"])
    timed_generate(scratch, ["--split", "test", "--perturb", "0.02", "--out", "datasets/offpath.parquet"])
    test = scratch / "datasets" / "paper-N3-test.parquet"
    offpath = scratch / "datasets" / "offpath.parquet"
    report = provenance(SCHEMA, "surrogate_targets.py") | {
        "first_generate_10000_wall_s": first,
        "generate_10000_wall_s": gen_times,
        "models": [],
    }
    runs = [("default", seed) for seed in range(args.seeds)]
    if not args.skip_paper:
        runs.append(("paper", 0))
    for arch, seed in runs:
        print(f"training {arch} seed {seed}", flush=True)
        policy, history = train_surrogate(train, TrainConfig(arch=arch, seed=seed))
        entry = {
            "arch": arch,
            "seed": seed,
            "train_seconds": history.seconds,
            "epochs_run": len(history.loss),
            "val_accuracy": max(history.val_accuracy),
            "latency": policy_latency(policy),
            **evaluate(policy, test, offpath),
        }
        report["models"].append(entry)
        print(json.dumps({k: entry[k] for k in ("arch", "seed", "train_seconds")}), flush=True)
    publish(report, args.out, "surrogate_targets", render)


def render(report: dict) -> str:
    """The Markdown of ``surrogate_targets.json`` (``--render-only`` redraws it from the file)."""
    g = report["generate_10000_wall_s"]
    lines = [
        "# Surrogate targets, paper scenario, N = 3",
        "",
        f"Command: `{report['command']}` · {report['created']} · {report['machine']['cores']} cores.",
        "",
        f"`mpcq generate --n 10000` wall time, fresh process, 3 runs: "
        f"{', '.join(f'{t:.2f}' for t in g)} s (median {np.median(g):.2f} s)"
        + (
            f", after a first run of {report['first_generate_10000_wall_s']:.1f} s (in a fresh checkout "
            "it compiles the kernels into numba's cache; every later run loads them)."
            if "first_generate_10000_wall_s" in report
            else "."
        ),
        "",
        "Training data: `mpcq generate --n 10000` (defaults: 200 trajectories from the unit disk, "
        "half the rows off-path with noise scales in [0.02, 0.08]). Test: `mpcq generate --split test` "
        "(840 rows from 12 unit-circle starts). Off-path: the perturbed rows of "
        "`--split test --perturb 0.02`.",
        "",
        "| model | seed | train s | test optimal-aware | test exact-label | mean regret | "
        "max regret | off-path optimal-aware | closed loop / MPC | dropout: closed loop / MPC, "
        "feasible | µs/decision | decisions/s batched |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in report["models"]:
        t, o = m["test"], m["off_path"]
        loop = ClosedLoopReport.from_dict(m["closed_loop"])
        c0, c1 = loop.nominal, loop.at(1)
        lines.append(
            f"| {m['arch']} | {m['seed']} | {m['train_seconds']:.1f} | {t['optimal_aware_accuracy']:.2%} | "
            f"{t['exact_label_accuracy']:.2%} | {t['mean_regret']:.4%} | {t['max_regret']:.2%} | "
            f"{o['optimal_aware_accuracy']:.2%} | {c0.ratio:.4f} | "
            f"{c1.ratio:.3f}, {c1.feasible:.0%} | "
            f"{m['latency']['single_median_us']:.1f} | {m['latency']['batch_per_s']:,.0f} |"
        )
    default = [m for m in report["models"] if m["arch"] == "default"]
    if default:
        acc = [m["test"]["optimal_aware_accuracy"] for m in default]
        off = [m["off_path"]["optimal_aware_accuracy"] for m in default]
        ratio = [ClosedLoopReport.from_dict(m["closed_loop"]).nominal.ratio for m in default]
        lines += [
            "",
            f"Default model over {len(default)} seeds: test optimal-aware accuracy "
            f"{np.mean(acc):.2%} ± {np.std(acc):.2%} (min {min(acc):.2%}), off-path "
            f"{np.mean(off):.2%} (min {min(off):.2%}), closed-loop cost ratio {np.mean(ratio):.4f} "
            f"(max {max(ratio):.4f}). Paper: 90.7 % test accuracy.",
        ]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
