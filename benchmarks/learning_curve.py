"""What the N = 5 channel policy needs: closed-loop cost against training rows, and what the rows cost.

    python benchmarks/learning_curve.py            # about 15 minutes on the 2-core machine
    python benchmarks/learning_curve.py --quick    # a smoke run (small sets, one seed; not recorded)

On ``overcomplete-m64`` at N = 5 (issue 24): ``mpcq generate``'s training split at ``--rows`` sizes
(the largest on a Dask ``LocalCluster``, one worker per core, each chunk a task writing its own part
file; the others in-process), the rows per second of each; then ``train-surrogate`` defaults for
``--seeds`` seeds on each set, each policy (decoded by the N = 5 default, ``drops``) in the exact
MPC's closed loop (8 unit-sphere starts × 40 steps): Σ‖e‖² over the exact MPC's, median and worst
over seeds, beside the search of the same moves with no network on the same loop (both planned in
closed loop).

Writes ``benchmarks/results/learning_curve.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.common.io import read_report  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.learn.heads import default_decode  # noqa: E402
from mpcq.learn.level_search import LevelSearchPolicy  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402
from mpcq.loop.protocol import SPHERE_TEST_PROTOCOL  # noqa: E402
from mpcq.loop.rollout import total_cost  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-learning-curve/2"
HORIZON = 5
#: the policies' decode (a new checkpoint's default at the horizon) and the no-network search's moves
DECODE = default_decode(HORIZON)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def generation(scenario: str, rows: int, path: Path, scheduler: str | None) -> dict:
    """One training set of ``rows`` rows, in-process or on Dask, and what it cost."""
    config = ds.train_split_config(scenario, HORIZON, n=rows)
    report = ds.generate(config, path, workers=1 if scheduler is None else None, scheduler=scheduler)
    where = "in-process (1 core)" if scheduler is None else f"Dask LocalCluster ({os.cpu_count()} workers)"
    log(f"{report.rows} rows {where}: {report.seconds:.0f} s, {report.rows / report.seconds:.0f} rows/s")
    return {
        "rows": report.rows,
        "seconds": report.seconds,
        "rows_per_s": report.rows / report.seconds,
        "where": where,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="overcomplete-m64")
    parser.add_argument(
        "--rows", default="1250,2500,5000,10000", help="Training-set sizes (the largest on Dask)."
    )
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="300 and 600 rows, one seed, not recorded.")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw from the JSON.")
    args = parser.parse_args()
    if args.quick:
        args.rows, args.seeds = "300,600", 1
    if args.render_only:
        report = read_report(args.out / "learning_curve.json", SCHEMA, "learning-curve report")
    else:
        report = measure(args)
    measured = not args.render_only
    publish(report, args.out, "learning_curve", render, figure, record=not args.quick, json=measured)


def measure(args) -> dict:
    sc = mpcq.load_scenario(args.scenario)
    sizes = sorted(int(r) for r in args.rows.split(","))
    log(f"{sc.name}: the exact MPC's closed loop at N = {HORIZON}")
    exact_cost = total_cost(SPHERE_TEST_PROTOCOL.run(mpcq.MPC(sc, HORIZON), sc))
    search = total_cost(SPHERE_TEST_PROTOCOL.run(LevelSearchPolicy(sc, HORIZON, DECODE), sc)) / exact_cost
    points = []
    with tempfile.TemporaryDirectory() as tmp:
        for rows in sizes:
            data = Path(tmp) / f"rows-{rows}.parquet"
            gen = generation(
                args.scenario, rows, data, "local" if rows == sizes[-1] and len(sizes) > 1 else None
            )
            seeds = []
            for seed in range(args.seeds):
                policy, history = train_surrogate(data, TrainConfig(seed=seed, threads=1))
                ratio = total_cost(SPHERE_TEST_PROTOCOL.run(policy, sc)) / exact_cost
                seeds.append(
                    {
                        "seed": seed,
                        "ratio": ratio,
                        "decode": policy.decode,
                        "train_s": history.seconds,
                        "epochs": len(history.loss),
                        "val_pattern_match": policy.meta["metrics"]["val_pattern_match"],
                    }
                )
                log(f"{rows} rows, seed {seed}: closed loop {ratio:.3f} ({policy.decode})")
            points.append({"generation": gen, "seeds": seeds})
    return provenance(SCHEMA, "learning_curve.py") | {
        "scenario": sc.name,
        "horizon": HORIZON,
        "exact_cost": exact_cost,
        "decode": DECODE,
        "no_network_ratio": search,
        "points": points,
    }


def render(report: dict) -> str:
    lines = [
        f"# Learning curve: {report['scenario']}, N = {report['horizon']}",
        "",
        f"`{report['command']}` · {report['created']} · {report['machine']['cpu']}, "
        f"{report['machine']['cores']} cores (shared) · mpcq {report['package_version']}",
        "",
        "Training sets from `mpcq generate`'s training split (labels: the exact MPC at N = 5); "
        f"`train-surrogate` defaults per seed (one torch thread), decoded by `{report['decode']}` (the "
        "default); closed loop: 8 unit-sphere starts × 40 steps, Σ‖e‖² over the exact MPC's "
        f"({report['exact_cost']:.4f}) in the same run, each search seeded by the previous plan "
        "shifted (`PlanController`). The same search with no network, planned alike: "
        f"{report['no_network_ratio']:.3f}.",
        "",
        "| rows | generated on | seconds | rows / s | closed loop / exact: median over seeds | worst | "
        "val whole patterns (median) | train s (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for point in report["points"]:
        g, seeds = point["generation"], point["seeds"]
        ratios = [s["ratio"] for s in seeds]
        lines.append(
            f"| {g['rows']} | {g['where']} | {g['seconds']:.0f} | {g['rows_per_s']:.0f} | "
            f"{np.median(ratios):.3f} | {max(ratios):.3f} | "
            f"{np.median([s['val_pattern_match'] for s in seeds]):.1%} | "
            f"{np.median([s['train_s'] for s in seeds]):.0f} |"
        )
    lines += [
        "",
        f"{len(report['points'][0]['seeds'])} seeds per size. Generation seconds are wall time with "
        "start-up (the Dask cluster's included); rows per second on a shared 2-core machine.",
    ]
    return "\n".join(lines) + "\n"


def figure(report: dict, path: Path) -> None:
    fig, ax = pyplot().subplots(figsize=(6, 4))
    rows = [p["generation"]["rows"] for p in report["points"]]
    for p, r in zip(report["points"], rows, strict=True):
        ax.scatter(np.full(len(p["seeds"]), r), [s["ratio"] for s in p["seeds"]], color="tab:blue", zorder=3)
    ax.plot(
        rows,
        [np.median([s["ratio"] for s in p["seeds"]]) for p in report["points"]],
        label=f"network + {report['decode']}",
    )
    ax.axhline(
        report["no_network_ratio"], ls="--", color="grey", label=f"no network, {report['decode']} (planned)"
    )
    ax.axhline(1.0, color="black", lw=0.8)
    ax.axhline(1.05, color="tab:red", lw=0.8, label="target 1.05")
    ax.set_xscale("log")
    ax.set_xlabel("training rows")
    ax.set_ylabel(f"closed loop Σ‖e‖² / exact MPC (N = {report['horizon']})")
    ax.set_title(report["scenario"])
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


if __name__ == "__main__":
    main()
