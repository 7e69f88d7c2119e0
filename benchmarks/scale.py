"""Exact solving at scale (issue 14): long horizons on ``paper``, many channels on ``overcomplete-m*``.

    python benchmarks/scale.py             # the recorded run (about 15 minutes)
    python benchmarks/scale.py --quick     # a smoke run (about a minute)
    python benchmarks/scale.py --render-only   # scale.md and scale.png from scale.json

Instances (seeded): ``x_ref`` uniform in the unit disk (unit ball for n = 4), ``x_qs = x_ref +
N(0, 0.05²)``, no channel mask; every solver sees the same instances in the same order. ``exact``
solves all of them; a peer gets a per-solve time limit and a wall-clock budget per configuration
and is measured on the first instances that fit (its count is recorded). gurobipy keeps one model
per horizon (``mpcq.solvers.peers``: built once, re-solved). Costs are compared on the instances
where both solvers proved optimality. On ``paper`` the former alphabet search (the lattice program
switched off) is measured too, under a budget, as the baseline the lattice program replaces; on the
overcomplete family, sphere decoding (``solver="sphere"``) is the baseline ``box-bnb`` replaces.
Everything runs in this one process with one thread per library.

Results: ``benchmarks/results/scale.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
from mpcq.bench import machine  # noqa: E402
from mpcq.scenario import Scenario  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-scale/1"
PAPER_HORIZONS = (1, 3, 5, 8, 10, 12, 15, 20)
CHANNELS = (32, 64, 128)
OVER_HORIZONS = (1, 3, 5)


def instances(sc: Scenario, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``x_ref`` uniform in the unit ball, ``x_qs = x_ref + N(0, 0.05²)`` (seeded)."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(count, sc.n))
    radius = rng.random(count) ** (1 / sc.n)
    x_ref = direction / np.linalg.norm(direction, axis=1, keepdims=True) * radius[:, None]
    return x_ref + rng.normal(scale=0.05, size=(count, sc.n)), x_ref


def run(mpc, X, Xr, budget: float) -> dict:
    """Solve in order until ``budget`` seconds are spent (at least one instance)."""
    mpc.solve(X[0], Xr[0])  # compile / build the model
    times, costs, statuses, nodes = [], [], [], []
    start = time.perf_counter()
    for i in range(len(X)):
        sol = mpc.solve(X[i], Xr[i])
        times.append(sol.solve_time)
        costs.append(sol.cost)
        statuses.append(sol.status)
        nodes.append(sol.nodes)
        if time.perf_counter() - start > budget:
            break
    return dict(times=times, costs=costs, statuses=statuses, nodes=nodes, method=mpc.method)


def summary(res: dict, ref: dict | None = None) -> dict:
    t = np.array(res["times"]) * 1e3
    ok = np.array([s == "optimal" for s in res["statuses"]])
    out = dict(
        method=res["method"],
        instances=len(t),
        median_ms=float(np.median(t)),
        p95_ms=float(np.percentile(t, 95)),
        max_ms=float(t.max()),
        proven_optimal=float(ok.mean()),
        time_limits=int(sum(s == "time_limit" for s in res["statuses"])),
        nodes_median=float(np.median(res["nodes"])),
    )
    if ref is not None:
        k = len(t)
        a, b = np.array(res["costs"]), np.array(ref["costs"][:k])
        both = ok & np.array([s == "optimal" for s in ref["statuses"][:k]])
        tol = 1e-8 * (1 + np.abs(b))
        out["compared"] = int(both.sum())
        out["cost_disagreements"] = int((np.abs(a - b) > tol)[both].sum())
        # where the peer stopped early: is its sequence ever better than exact's proven one?
        out["peer_better_than_exact"] = int((a < b - tol).sum())
        out["exact_median_ms_same_instances"] = float(np.median(np.array(ref["times"][:k]) * 1e3))
    return out


def paper_block(args, log) -> dict:
    sc = mpcq.load_scenario("paper")
    out = {}
    for N in args.paper_horizons:
        count = args.count_small if N <= 10 else args.count_large
        X, Xr = instances(sc, count, seed=N)
        log(f"paper N={N}: exact on {count}")
        exact = run(mpcq.MPC(sc, N, time_limit=args.exact_limit), X, Xr, np.inf)
        entry = {"exact": summary(exact)}
        search = mpcq.MPC(sc, N, time_limit=args.peer_limit, lattice=False)  # the search alone
        log("  alphabet search (before)")
        entry["alphabet-search"] = summary(run(search, X, Xr, args.budget), exact)
        entry["alphabet-search"]["method"] = "alphabet-bnb (search, lattice off)"
        log("  gurobi")
        try:
            gurobi = mpcq.MPC(sc, N, solver="gurobi", time_limit=args.peer_limit)
            entry["gurobi"] = summary(run(gurobi, X, Xr, args.budget), exact)
        except Exception as err:  # not installed / no licence: reported, not fatal
            entry["gurobi"] = dict(error=f"{type(err).__name__}: {err}")
        out[str(N)] = entry
    return out


def overcomplete_block(args, log) -> dict:
    out = {}
    for m in args.channels:
        sc = mpcq.load_scenario(f"overcomplete-m{m}")
        for N in args.over_horizons:
            X, Xr = instances(sc, args.count_over, seed=1000 + m + N)
            log(f"overcomplete-m{m} N={N}: exact on {args.count_over}")
            exact = run(mpcq.MPC(sc, N, time_limit=args.exact_limit), X, Xr, np.inf)
            entry = {"exact": summary(exact)}
            for peer in ("gurobi", "scip", "sphere"):
                log(f"  {peer}")
                try:
                    mpc = mpcq.MPC(sc, N, solver=peer, time_limit=args.peer_limit)
                    entry[peer] = summary(
                        run(mpc, X[: args.count_peer], Xr[: args.count_peer], args.budget), exact
                    )
                except Exception as err:
                    entry[peer] = dict(error=f"{type(err).__name__}: {err}")
            out[f"m{m}-N{N}"] = dict(m=m, N=N, **entry)
    return out


def _cell(entry: dict, key: str = "median_ms") -> str:
    if "error" in entry:
        return "error"
    value = entry[key]
    text = f"{value:.3g}" if value < 100 else f"{value:.0f}"
    return text


def _row(name: str, e: dict) -> str:
    if "error" in e:
        return f"| {name} | {e['error']} | | | | | |"
    agree = "" if "compared" not in e else f"{e['compared'] - e['cost_disagreements']}/{e['compared']}"
    return (
        f"| {name} | {e['instances']} | {_cell(e)} | {_cell(e, 'p95_ms')} | {_cell(e, 'max_ms')} | "
        f"{e['proven_optimal']:.0%} ({e['time_limits']} limits) | {agree} |"
    )


HEADER = "| solver | n | median ms | p95 ms | max ms | proven optimal | agree |"


def render_md(report: dict) -> str:
    a = report["arguments"]
    lines = [
        "# Exact solving at scale",
        "",
        f"Command: `{report['command']}` ({report['date']}); machine: {report['machine'].get('cpu', '?')}, "
        f"{report['machine'].get('cores', '?')} cores (shared).",
        "",
        "Instances: x_ref uniform in the unit disk/ball, x_qs = x_ref + N(0, 0.05²), no mask, seeded. "
        f"exact: every instance, time limit {a['exact_limit']} s per solve. Peers: time limit "
        f"{a['peer_limit']} s per solve and a {a['budget']} s budget per configuration (first instances "
        "that fit: see 'n'). 'agree' = equal cost (1e-8 relative) where both proved optimality.",
        "",
        "## `paper`: exact (lattice dynamic program) vs the alphabet search it replaces vs gurobipy",
        "",
    ]
    for N, entry in report["paper"].items():
        lines += [f"**N = {N}**", "", HEADER, "|---|---|---|---|---|---|---|"]
        lines += [_row(name, e) for name, e in entry.items()]
        lines.append("")
    lines += ["## overcomplete family: exact (box-bnb) vs gurobipy vs cvxpy+SCIP vs sphere decoding", ""]
    for entry in report["overcomplete"].values():
        lines += [
            f"**overcomplete-m{entry['m']}, N = {entry['N']}**",
            "",
            HEADER,
            "|---|---|---|---|---|---|---|",
        ]
        lines += [_row(name, e) for name, e in entry.items() if isinstance(e, dict)]
        lines.append("")
    lines += ["## Targets (issue 14)", ""] + [f"* {t}" for t in targets(report)]
    return "\n".join(lines) + "\n"


def targets(report: dict) -> list[str]:
    """The issue's targets, each with the measured figure and met / not met."""
    out = []
    paper = report["paper"]

    def check(text, value, limit):
        out.append(
            f"{text}: {value:.3g} ms (target <= {limit:g} ms) — {'met' if value <= limit else 'NOT met'}"
        )

    if "10" in paper:
        check("paper N = 10 p95", paper["10"]["exact"]["p95_ms"], 2)
    if "15" in paper:
        check("paper N = 15 p95", paper["15"]["exact"]["p95_ms"], 100)
    if "20" in paper:
        check("paper N = 20 median", paper["20"]["exact"]["median_ms"], 1000)
    over = report["overcomplete"]
    if "m64-N3" in over:
        check("overcomplete-m64 N = 3 median", over["m64-N3"]["exact"]["median_ms"], 5)
        e = over["m64-N3"]["exact"]
        out.append(f"overcomplete-m64 N = 3 time limits hit: {e['time_limits']} of {e['instances']}")
    if "m128-N3" in over:
        check("overcomplete-m128 N = 3 median", over["m128-N3"]["exact"]["median_ms"], 50)
    proven = all(
        e["exact"]["proven_optimal"] == 1.0
        for block in ("paper", "overcomplete")
        for e in report[block].values()
    )
    out.append(f"every exact solve proven optimal: {proven}")
    bad = sum(
        e[p].get("cost_disagreements", 0) + e[p].get("peer_better_than_exact", 0)
        for block in ("paper", "overcomplete")
        for e in report[block].values()
        for p in e
        if isinstance(e[p], dict) and p != "exact"
    )
    out.append(f"cost disagreements with a proven peer, or a peer better than exact: {bad}")
    return out


def render_png(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from mpcq.io import atomic_path

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    paper = report["paper"]
    Ns = [int(N) for N in paper]
    for name, style in (("exact", "o-"), ("alphabet-search", "s--"), ("gurobi", "^:")):
        pts = [(int(N), e[name]) for N, e in paper.items() if name in e and "error" not in e[name]]
        if pts:
            ax1.plot([p[0] for p in pts], [p[1]["median_ms"] for p in pts], style, label=f"{name} median")
            if name == "exact":
                ax1.plot(
                    [p[0] for p in pts], [p[1]["p95_ms"] for p in pts], "o-", alpha=0.4, label="exact p95"
                )
    ax1.set(yscale="log", xlabel="horizon N", ylabel="ms per solve", title="paper: latency vs N", xticks=Ns)
    ax1.legend(fontsize=8)
    over = report["overcomplete"]
    for N, colour in zip(report["arguments"]["over_horizons"], ("C0", "C1", "C2"), strict=False):
        for name, style in (("exact", "o-"), ("gurobi", "^:"), ("scip", "x--")):
            pts = [
                (e["m"], e[name])
                for e in over.values()
                if e["N"] == N and "error" not in e.get(name, {"error": 1})
            ]
            if pts:
                ax2.plot([p[0] for p in pts], [p[1]["median_ms"] for p in pts], style, color=colour,
                         label=f"{name} N={N}")  # fmt: skip
    ax2.set(xscale="log", yscale="log", xlabel="channels m", ylabel="median ms per solve",
            title="overcomplete-m*: latency vs m (peers capped at their limit)")  # fmt: skip
    ax2.set_xticks(report["arguments"]["channels"], [str(m) for m in report["arguments"]["channels"]])
    ax2.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax2.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few instances, short budgets")
    parser.add_argument("--render-only", action="store_true", help="re-render md/png from the json")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    from mpcq.io import atomic_path, read_report, write_json

    jpath = args.out / "scale.json"
    if args.render_only:
        report = read_report(jpath, SCHEMA, "scale benchmark")
    else:
        settings = dict(
            paper_horizons=list(PAPER_HORIZONS), channels=list(CHANNELS), over_horizons=list(OVER_HORIZONS),
            count_small=200, count_large=60, count_over=40, count_peer=5, exact_limit=60.0, peer_limit=10.0,
            budget=30.0,
        )  # fmt: skip
        if args.quick:
            settings.update(paper_horizons=[3, 10], channels=[32], over_horizons=[1, 3], count_small=20)
            settings.update(count_large=10, count_over=5, count_peer=2, peer_limit=2.0, budget=3.0)
        ns = argparse.Namespace(**settings)
        started = time.perf_counter()

        def log(text):
            print(f"[{time.perf_counter() - started:7.1f} s] {text}", flush=True)

        report = dict(
            schema=SCHEMA,
            command=" ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
            date=datetime.now(UTC).isoformat(timespec="seconds"),
            machine=machine(),
            arguments=settings,
            quick=bool(args.quick),
        )
        report["paper"] = paper_block(ns, log)
        report["overcomplete"] = overcomplete_block(ns, log)
        report["wall_s"] = time.perf_counter() - started
        write_json(jpath, report)
    with atomic_path(args.out / "scale.md") as tmp:
        tmp.write_text(render_md(report))
    render_png(report, args.out / "scale.png")
    print(render_md(report))


if __name__ == "__main__":
    main()
