"""Exact MPC solvers side by side: median/p95 per solve for every solver and horizon, in one run.

    python benchmarks/exact_solvers.py                 # the recorded run (about 10 minutes)
    python benchmarks/exact_solvers.py --quick         # a smoke run (about a minute)

Instances (seeded): the reference state uniform in the unit disk, the quantised state one grid
step away at most (error uniform in [-h, h]^n, the size closed-loop errors have), no channel mask.
Every solver sees the same instances, in the same order; a slow solver gets a time budget per
horizon, is measured on as many instances as fit, and is compared with ``exact`` on exactly those
instances. A solver that cannot finish one instance within the budget is reported "over budget".
Each solver runs in its own worker process pinned to one thread, killed when over budget.

Also measured: ``exact`` in closed loop with the receding-horizon warm start, ``MPC.solve_batch``
throughput, the n = 3, m = 16 scenario (sphere decoding; no alphabet), and the numba first-call
compile time (fresh cache) and cache-load time. Results: ``benchmarks/results/exact_solvers.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.bench.runner import measure_solver  # noqa: E402
from mpcq.apps.bench.timing import Timing  # noqa: E402
from mpcq.common.io import read_report  # noqa: E402
from mpcq.core.optimality import agrees  # noqa: E402
from mpcq.core.scenario import Scenario  # noqa: E402
from mpcq.core.scenarios.overcomplete import ternary16  # noqa: E402
from mpcq.loop.protocol import unit_circle_points  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-exact-solvers/1"
HORIZONS = (1, 2, 3, 5, 8, 10)
PEERS = ("sphere", "enumerate", "osqp-bnb", "daqp", "gurobi", "scip", "highs")


def instances(sc: Scenario, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    radius = np.sqrt(rng.random(count))
    if sc.n == 2:
        angle = rng.uniform(0, 2 * np.pi, count)
        x_ref = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    else:
        direction = rng.normal(size=(count, sc.n))
        x_ref = direction / np.linalg.norm(direction, axis=1, keepdims=True) * radius[:, None]
    return x_ref + rng.uniform(-sc.h, sc.h, size=(count, sc.n)), x_ref


def measure(scenario: Scenario, solver: str, horizon: int, X, Xr, budget: float) -> dict:
    """One solver on the instances in a killable one-thread worker (mpcq.apps.bench's measurement)."""
    return measure_solver(scenario, solver, horizon, X, Xr, None, budget)


def _summary(result, reference_costs, reference_times):
    times = np.array(result["times"])
    count = len(times)
    costs = np.array(result["costs"])
    ok = np.array([s == "optimal" for s in result["statuses"]])
    ref = np.asarray(reference_costs[:count])
    agree = agrees(costs, ref)
    return dict(
        instances=count,
        median_us=float(np.median(times) * 1e6),
        p95_us=float(np.percentile(times, 95) * 1e6),
        nodes_median=float(np.median(result["nodes"])),
        not_optimal=int((~ok).sum()),
        disagree_with_exact=int((~agree & ok).sum()),
        exact_median_us_same_instances=float(np.median(reference_times[:count]) * 1e6),
        method=result.get("method"),
    )


def compare(sc: Scenario, horizon: int, peers, X, Xr, budget: float, log) -> dict:
    """``exact`` (budget x10) and each peer on the same instances, summarised with ratios."""
    log("  exact")
    exact = measure(sc, "exact", horizon, X, Xr, 10 * budget)
    if "error" in exact:
        raise SystemExit(f"exact failed at N={horizon}: {exact['error']}")
    entry = {"exact": _summary(exact, exact["costs"], exact["times"])}
    for peer in peers:
        log(f"  {peer}")
        res = measure(sc, peer, horizon, X, Xr, budget)
        if "error" in res:
            entry[peer] = dict(error=res["error"])
            continue
        entry[peer] = _summary(res, exact["costs"], exact["times"])
        entry[peer]["ratio_to_exact"] = (
            entry[peer]["median_us"] / entry[peer]["exact_median_us_same_instances"]
        )
    return entry


def compile_times() -> dict:
    """Seconds for the first solve in a fresh process: with an empty numba cache, then cached."""
    code = (
        "import time; t = time.perf_counter(); import mpcq; "
        "mpcq.MPC('paper', 3).solve([0.9, 0.0], [1.0, 0.0]); "
        "mpcq.MPC('paper', 3, solver='sphere').solve([0.9, 0.0], [1.0, 0.0]); "
        "print(time.perf_counter() - t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("first_call_fresh_cache_s", "first_call_cached_s"):
            res = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            out[label] = float(res.stdout.strip().splitlines()[-1])
    return out


def closed_loop(horizon: int, steps: int, starts: int) -> dict:
    """``exact`` along closed-loop trajectories from unit-circle points: the closed-loop engine's
    decisions (the MPC with its shifted previous solution as the warm start), each timed."""
    sc = mpcq.load_scenario("paper")
    mpc = mpcq.MPC(sc, horizon)
    mpc.solve([0.9, 0.0], [1.0, 0.0])
    runs = [mpcq.simulate(sc, mpc, x0, steps, timed=True) for x0 in unit_circle_points(starts)]
    timing = Timing(np.concatenate([run.decision_times for run in runs]))
    return dict(horizon=horizon, solves=len(timing.seconds), median_us=timing.median_us, p95_us=timing.p95_us)


def batch_throughput(horizon: int, count: int) -> dict:
    sc = mpcq.load_scenario("paper")
    X, Xr = instances(sc, count, seed=99)
    mpc = mpcq.MPC(sc, horizon)
    mpc.solve_batch(X[:10], Xr[:10])
    best = np.inf
    for _ in range(3):
        res = mpc.solve_batch(X, Xr)
        best = min(best, res.solve_time)
    return dict(horizon=horizon, instances=count, solves_per_s=float(count / best))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=1000)
    parser.add_argument("--budget", type=float, default=20.0, help="seconds per solver and horizon")
    parser.add_argument("--horizons", default=",".join(map(str, HORIZONS)))
    parser.add_argument("--quick", action="store_true", help="200 instances, 3 s budgets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw the Markdown from the JSON.")
    args = parser.parse_args()
    if args.render_only:
        report = read_report(args.out / "exact_solvers.json", SCHEMA, "exact-solvers report")
        publish(report, args.out, "exact_solvers", render_markdown, json=False)
        return
    if args.quick:
        args.instances, args.budget = 200, 3.0
    horizons = [int(h) for h in args.horizons.split(",")]
    sc = mpcq.load_scenario("paper")
    report = provenance(SCHEMA, "exact_solvers.py") | dict(
        instances=args.instances,
        budget_s=args.budget,
        seed=args.seed,
        distribution="x_ref uniform in the unit disk, x_qs = x_ref + U[-h, h]^n, no mask",
        horizons={},
    )
    for N in horizons:
        X, Xr = instances(sc, args.instances, seed=args.seed + N)
        print(f"N = {N}", flush=True)
        report["horizons"][N] = compare(sc, N, PEERS, X, Xr, args.budget, print)

    print("m = 16", flush=True)
    big = ternary16()
    X, Xr = instances(big, args.instances, seed=args.seed + 16)
    entry = compare(big, 3, ("osqp-bnb", "gurobi", "scip", "daqp"), X, Xr, args.budget, print)
    report["m16_horizon3"] = entry
    print("closed loop, batch, compile", flush=True)
    report["closed_loop_warm_start"] = [closed_loop(N, 100, 8 if not args.quick else 2) for N in (3, 10)]
    report["solve_batch"] = batch_throughput(3, 20000 if not args.quick else 5000)
    report["compile"] = compile_times()
    publish(report, args.out, "exact_solvers", render_markdown)


def _cell(e: dict) -> str:
    if "error" in e:
        return "over budget" if e["error"] == "over budget" else "n/a"
    if e["not_optimal"]:  # a solve hit the budget as its time limit: no fair median
        return f"over budget ({e['not_optimal']} of {e['instances']} hit the limit)"
    text = f"{e['median_us']:.1f}" if e["median_us"] < 1e4 else f"{e['median_us'] / 1e3:.0f} ms"
    if "ratio_to_exact" in e:
        text += (
            f" ({e['ratio_to_exact']:.0f}×)"
            if e["ratio_to_exact"] >= 10
            else f" ({e['ratio_to_exact']:.1f}×)"
        )
    if e["instances"] < 1000:
        text += f" [{e['instances']}]"
    return text


def render_markdown(report: dict) -> str:
    m = report["machine"]
    header = [
        "| solver | " + " | ".join(f"N={N}" for N in report["horizons"]) + " |",
        "|---|" + "---|" * len(report["horizons"]),
    ]
    lines = [
        "# Exact solvers, paper scenario",
        "",
        f"Command: `{report['command']}` · {report['created']}",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, one thread per solver.",
        f"Instances: {report['distribution']}; {report['instances']} per horizon, seeded "
        f"({report['seed']}); budget {report['budget_s']} s per slow solver and horizon "
        "([k] = measured on the first k instances only; the ratio is against exact's median on those).",
        "",
        "Median µs per solve (ratio of the peer's median to exact's):",
        "",
        *header,
    ]
    for name in ("exact", *PEERS):
        cells = [_cell(entry.get(name, {"error": "-"})) for entry in report["horizons"].values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "p95 µs per solve and median nodes:",
        "",
        *header,
    ]
    for name in ("exact", *PEERS):
        cells = []
        for entry in report["horizons"].values():
            e = entry.get(name, {"error": "-"})
            if "error" in e or e["not_optimal"]:
                cells.append("–")
            else:
                cells.append(f"{e['p95_us']:.0f} / {e['nodes_median']:.0f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    bad = [
        (N, name, e["disagree_with_exact"])
        for N, entry in report["horizons"].items()
        for name, e in entry.items()
        if "error" not in e and e["disagree_with_exact"]
    ]
    lines += [
        "",
        "Solves that ended optimal but whose cost differs from exact's by more than 1e-8 "
        f"relative: {bad if bad else 'none'}. ('n/a': enumerate refuses above 4 million "
        "sequences, or a peer is not installed.)",
        "",
    ]
    big = report["m16_horizon3"]
    lines += [
        "## n = 3, m = 16, N = 3 (3^16 patterns: no alphabet; exact uses sphere decoding)",
        "",
        "| solver | median µs | p95 µs | instances | ratio to exact |",
        "|---|---|---|---|---|",
    ]
    for name, e in big.items():
        if "error" in e:
            lines.append(f"| {name} | {e['error']} | | | |")
        elif e["not_optimal"]:
            lines.append(
                f"| {name} | over budget ({e['not_optimal']} of {e['instances']} hit the limit) | | | |"
            )
        else:
            lines.append(
                f"| {name} | {e['median_us']:.0f} | {e['p95_us']:.0f} | {e['instances']} | "
                f"{e.get('ratio_to_exact', 1.0):.1f} |"
            )
    lines += ["", "## Closed loop, batch and compile time", ""]
    for cl in report["closed_loop_warm_start"]:
        lines.append(
            f"* exact along closed-loop trajectories with the shifted previous solution as warm "
            f"start, N = {cl['horizon']}: median {cl['median_us']:.1f} µs, p95 {cl['p95_us']:.0f} µs "
            f"over {cl['solves']} solves."
        )
    b = report["solve_batch"]
    lines.append(
        f"* `MPC.solve_batch`, N = {b['horizon']}: {b['solves_per_s']:,.0f} solves/s "
        f"({b['instances']} instances, best of 3)."
    )
    c = report["compile"]
    lines.append(
        f"* First solve in a fresh process (imports + numba compile of both kernels, empty cache): "
        f"{c['first_call_fresh_cache_s']:.1f} s; with the on-disk cache: {c['first_call_cached_s']:.1f} s."
    )
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
