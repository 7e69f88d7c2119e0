"""npc-drive: the exact MPC against its peers on closed-loop instances, and the drive's figures.

    python benchmarks/npc_drive.py             # the recorded run (about 10 minutes)
    python benchmarks/npc_drive.py --quick     # a smoke run

1. The drive's closed loop with the exact MPC at N = 1, 3, 5 (one settling period, two measured):
   stator-current THD, device switching frequency, solve-time median / p99 / max, statuses.
2. Closed-loop instances: the states and previous patterns the exact N = 5 loop visits over one
   measured period (every k-th step), solved at N = 1, 3, 5, 10 by ``exact``, gurobipy (model
   reused), cvxpy + SCIP, ``osqp-bnb`` and DAQP's branch and bound (``highs`` is left out: its
   linearised MILP needs seconds per solve at N = 10); medians and p99 of single solves on one
   thread (each solve limited to ``--budget`` seconds), each peer's optimal costs checked against
   exact's.
3. Beside them, as context and not as a ratio (another machine, and its own formulation with a
   filtered switching-frequency state and an ADP tail cost): the Gurobi and miOSQP times the miOSQP
   paper recorded for this drive (``results/power_converter_timings.csv`` of osqp/miosqp).
4. The learned pipeline on the drive at N = 5, as a user runs it (``SURROGATE`` below holds the
   options): ``mpcq generate --scenario npc-drive --horizon 5 --n 80000 --steps 800``, the test split
   ``--split test --n 2000 --steps 100``, ``mpcq train-surrogate --scenario npc-drive --horizon 5
   --hidden 256,256 --epochs 60`` (features ``x_qs, u_prev``; the 27 patterns are the labels, the
   step limits from ``u_prev`` mask them); its test-split accuracy and regret, and its closed loop
   against the exact MPC's: THD and switching frequency (targets: THD within 5 % relative at a
   switching frequency within 5 %), decision times.

Writes ``benchmarks/results/npc_drive.{json,md}`` and the N = 5 closed-loop figure ``npc_drive.png``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import mpcq  # noqa: E402
import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.paths import dataset_path, surrogate_path  # noqa: E402
from mpcq.apps.pipeline import score_test_split  # noqa: E402
from mpcq.common.errors import MpcqInputError  # noqa: E402
from mpcq.core.optimality import agrees  # noqa: E402
from mpcq.evaluate.drives import simulate_drive  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

from mpcq.apps.bench.timing import time_each  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-npc-drive/1"
PEERS = ("exact", "gurobi", "scip", "osqp-bnb", "daqp")
#: osqp/miosqp results/power_converter_timings.csv (seconds; its machine, its formulation)
MIOSQP_RECORDED = {
    1: {"gurobi_avg": 0.000585, "gurobi_max": 0.002142, "miosqp_avg": 0.000169, "miosqp_max": 0.001538},
    2: {"gurobi_avg": 0.000773, "gurobi_max": 0.002134, "miosqp_avg": 0.000237, "miosqp_max": 0.002070},
    3: {"gurobi_avg": 0.000960, "gurobi_max": 0.003071, "miosqp_avg": 0.000303, "miosqp_max": 0.002709},
    4: {"gurobi_avg": 0.001182, "gurobi_max": 0.003644, "miosqp_avg": 0.000365, "miosqp_max": 0.001940},
    5: {"gurobi_avg": 0.001691, "gurobi_max": 0.006179, "miosqp_avg": 0.000550, "miosqp_max": 0.003062},
}


#: the learned pipeline's options (what ``mpcq generate`` / ``train-surrogate`` are given)
SURROGATE = {
    "horizon": 5,
    "train": {"n": 80_000, "steps": 800},
    "test": {"n": 2_000, "steps": 100},
    "hidden": (256, 256),
    "epochs": 60,
    # the drive's switching count varies by about 10 % from one period to the next while the loop
    # settles (measured: 68 and 76 switchings in two periods of the exact N = 5 loop), so the
    # comparison runs both controllers over ten periods
    "periods": 10,
}


def surrogate_loop(quick: bool) -> dict:
    """Generate, train and score the N = 5 surrogate of the drive, and run its closed loop beside
    the exact MPC's over the same periods."""
    N = SURROGATE["horizon"]
    train_opts = {"n": 4000, "steps": 400} if quick else SURROGATE["train"]
    test_opts = {"n": 400, "steps": 100} if quick else SURROGATE["test"]
    suffix = "-quick" if quick else ""
    train = dataset_path("npc-drive", N, "train").with_name(f"npc-drive-N{N}-train{suffix}.parquet")
    test = dataset_path("npc-drive", N, "test").with_name(f"npc-drive-N{N}-test{suffix}.parquet")
    start = time.perf_counter()
    ds.generate(ds.GenerationConfig(scenario="npc-drive", horizon=N, **train_opts), train, workers=1)
    ds.generate(ds.test_split_config("npc-drive", N, **test_opts), test, workers=1)
    generation_s = time.perf_counter() - start
    config = TrainConfig(hidden=SURROGATE["hidden"], epochs=4 if quick else SURROGATE["epochs"])
    policy, history = train_surrogate(train, config)
    policy.save(surrogate_path("npc-drive", N, "default").with_name(f"npc-drive-N{N}-default{suffix}"))
    test_scores = score_test_split(policy, test)
    periods = 1 if quick else SURROGATE["periods"]
    exact_loop = simulate_drive(N, periods=periods, settle_periods=1).summary()
    loop = simulate_drive(N, periods=periods, settle_periods=1, policy=policy).summary()
    thd_rel = loop["thd_percent"] / exact_loop["thd_percent"] - 1.0
    freq_rel = loop["switching_frequency_hz"] / exact_loop["switching_frequency_hz"] - 1.0
    return {
        "horizon": N,
        "train": {**train_opts, "rows": ds.info(train)["rows"], "generation_s": generation_s},
        "test": {**test_opts, **test_scores},
        "training": {
            "hidden": list(config.hidden),
            "epochs_run": len(history.loss),
            "best_epoch": history.best_epoch,
            "seconds": history.seconds,
            "val_accuracy": max(history.val_accuracy),
        },
        "features": policy.features,
        "closed_loop": loop,
        "exact_closed_loop": exact_loop,
        "thd_relative_to_exact": thd_rel,
        "switching_frequency_relative_to_exact": freq_rel,
        "targets_met": bool(abs(thd_rel) <= 0.05 and abs(freq_rel) <= 0.05),
    }


def measure(solver: str, N: int, states: np.ndarray, prevs: np.ndarray, budget: float) -> dict:
    """Single solves of the instances in order until the budget is spent."""
    try:
        mpc = mpcq.MPC("npc-drive", N, solver=solver, time_limit=budget)
    except MpcqInputError as err:
        return {"error": str(err)}
    reference = np.zeros((N + 1, 2))
    timing, sols = time_each(  # one untimed solve first: compile, build
        lambda i: mpc.solve(states[i], None, reference=reference, u_prev=prevs[i]), len(states),
        budget_s=budget, warmup=1,
    )  # fmt: skip
    counts: dict[str, int] = {}
    for sol in sols:
        counts[sol.status] = counts.get(sol.status, 0) + 1
    return {
        "measured": len(timing.seconds),
        "median_us": timing.median_us,
        "p99_us": timing.p99_us,
        "max_us": timing.max_us,
        "statuses": counts,
        "costs": [sol.cost for sol in sols],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--budget", type=float, default=20.0, help="seconds per solver and horizon")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    loops = {}
    loop_horizons = (1, 3) if args.quick else (1, 3, 5)
    periods = 1 if args.quick else 2
    for N in loop_horizons:
        print(f"closed loop N={N}", flush=True)
        result = simulate_drive(N, periods=periods, settle_periods=1)
        loops[N] = result.summary()
        if max(loop_horizons) == N:
            result.plot(args.out / "npc_drive.png")
            visited = result
    every = 40 if args.quick else 4
    window = slice(visited.settle_steps, visited.settle_steps + visited.spec.steps_per_period, every)
    states = visited.X[window]
    prevs = np.vstack([np.zeros((1, 3)), visited.U[:-1]])[window].astype(np.int8)
    horizons = (1, 3) if args.quick else (1, 3, 5, 10)
    peers = {}
    for N in horizons:
        peers[N] = {}
        for solver in PEERS:
            print(f"N={N} {solver}", flush=True)
            peers[N][solver] = measure(solver, N, states, prevs, args.budget)
        exact = np.array(peers[N]["exact"]["costs"])
        for entry in peers[N].values():
            if "costs" not in entry:
                continue
            costs = np.array(entry.pop("costs"))
            k = len(costs)
            entry["same_optimal_cost"] = float(np.mean(agrees(costs, exact[:k])))
            entry["ratio_to_exact"] = entry["median_us"] / peers[N]["exact"]["median_us"]
    print("surrogate of the N = 5 MPC", flush=True)
    learned = surrogate_loop(args.quick)
    report = {
        **provenance(SCHEMA, "npc_drive.py"),
        "instances": len(states),
        "closed_loop": {str(N): s for N, s in loops.items()},
        "peers": {str(N): v for N, v in peers.items()},
        "miosqp_recorded_s": {str(N): v for N, v in MIOSQP_RECORDED.items()},
        "surrogate": learned,
    }
    publish(report, args.out, "npc_drive", render)


def _cell(entry: dict) -> str:
    if "error" in entry:
        return "not supported" if "paper's problem shape" in entry["error"] else entry["error"]
    text = f"{entry['median_us']:.0f} / {entry['p99_us']:.0f} µs"
    if entry["ratio_to_exact"] != 1.0:
        text += f" ({entry['ratio_to_exact']:.1f}×)"
    if entry["same_optimal_cost"] < 1.0:
        text += f", same cost {entry['same_optimal_cost']:.0%}"
    if entry["statuses"].get("optimal", 0) != entry["measured"]:
        text += f", statuses {entry['statuses']}"
    return text


def render(report: dict) -> str:
    """The Markdown of ``npc_drive.json``."""
    m = report["machine"]
    lines = [
        "# npc-drive: three-level NPC inverter with an induction machine",
        "",
        f"Command: `{report['command']}` · {report['created']} · {m['cpu']}, {m['cores']} cores, one thread.",
        "",
        "Closed loop of the exact MPC (one settling period, then the measured ones; 800 steps of 25 µs "
        "per 50 Hz period):",
        "",
        "| N | THD | switching frequency per device | solve median | p99 | max | statuses |",
        "|---|---|---|---|---|---|---|",
    ]
    for N, s in report["closed_loop"].items():
        lines.append(
            f"| {N} | {s['thd_percent']:.2f} % | {s['switching_frequency_hz']:.0f} Hz | "
            f"{s['solve_time_median_s'] * 1e6:.0f} µs | {s['solve_time_p99_s'] * 1e6:.0f} µs | "
            f"{s['solve_time_max_s'] * 1e6:.0f} µs | {s['statuses']} |"
        )
    horizons = list(report["peers"])
    lines += [
        "",
        f"Per solve on {report['instances']} closed-loop instances (states and previous patterns of the "
        "N = 5 loop): median / p99 (ratio of medians to exact; every peer's optimal costs equal "
        "exact's unless said):",
        "",
        "| solver | " + " | ".join(f"N={N}" for N in horizons) + " |",
        "|---|" + "---|" * len(horizons),
    ]
    for solver in PEERS:
        cells = [_cell(report["peers"][N][solver]) for N in horizons]
        lines.append(f"| {solver} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Context, not a ratio (the miOSQP paper's machine and formulation, mean / max per solve):",
        "",
        "| N | Gurobi | miOSQP |",
        "|---|---|---|",
    ]
    for N, r in report["miosqp_recorded_s"].items():
        lines.append(
            f"| {N} | {r['gurobi_avg'] * 1e6:.0f} / {r['gurobi_max'] * 1e6:.0f} µs | "
            f"{r['miosqp_avg'] * 1e6:.0f} / {r['miosqp_max'] * 1e6:.0f} µs |"
        )
    learned = report.get("surrogate")
    if learned:
        loop, test, train = learned["closed_loop"], learned["test"], learned["train"]
        exact = learned["exact_closed_loop"]
        lines += [
            "",
            f"Surrogate of the N = {learned['horizon']} MPC (features {', '.join(learned['features'])}; "
            f"{train['rows']} training rows from {train['steps']}-step trajectories, generated in "
            f"{train['generation_s']:.0f} s; hidden {learned['training']['hidden']}, "
            f"{learned['training']['epochs_run']} epochs in {learned['training']['seconds']:.0f} s): "
            f"test split ({test['rows']} rows) optimal-aware accuracy {test['optimal_aware_accuracy']:.2%}, "
            f"mean regret {test['mean_regret']:.2e}. Closed loop against the exact MPC's over "
            f"{loop['periods']} fundamental periods (after one settling period):",
            "",
            "| controller | THD | switching frequency per device | decision median | p99 |",
            "|---|---|---|---|---|",
            f"| exact MPC | {exact['thd_percent']:.2f} % | {exact['switching_frequency_hz']:.0f} Hz | "
            f"{exact['solve_time_median_s'] * 1e6:.0f} µs | {exact['solve_time_p99_s'] * 1e6:.0f} µs |",
            f"| surrogate | {loop['thd_percent']:.2f} % ({learned['thd_relative_to_exact']:+.1%}) | "
            f"{loop['switching_frequency_hz']:.0f} Hz "
            f"({learned['switching_frequency_relative_to_exact']:+.1%}) | "
            f"{loop['solve_time_median_s'] * 1e6:.0f} µs | {loop['solve_time_p99_s'] * 1e6:.0f} µs |",
            "",
            "Targets (THD within 5 % relative at a switching frequency within 5 %): "
            + ("met." if learned["targets_met"] else "not met."),
        ]
    lines += ["", "![npc-drive closed loop](npc_drive.png)", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
