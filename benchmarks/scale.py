"""Exact solving at scale (issue 14): long horizons on ``paper``, many channels on ``overcomplete-m*``.

    python benchmarks/scale.py             # the recorded run (about 15 minutes)
    python benchmarks/scale.py --quick     # a smoke run (about a minute)
    python benchmarks/scale.py --render-only   # scale.md and scale.png from scale.json
    python benchmarks/scale.py --learned   # only the learned section (about a minute), into scale.json

Instances (seeded): ``x_ref`` uniform in the unit disk (unit ball for n = 4), ``x_qs = x_ref +
N(0, 0.05²)``, no channel mask; every solver sees the same instances in the same order. ``exact``
solves all of them; a peer gets a per-solve time limit and a wall-clock budget per configuration
and is measured on the first instances that fit (its count is recorded). gurobipy keeps one model
per horizon (``mpcq.solvers.peers``: built once, re-solved). Costs are compared on the instances
where both solvers proved optimality. On ``paper`` the former alphabet search (the lattice program
switched off) is measured too, under a budget, as the baseline the lattice program replaces; on the
overcomplete family, sphere decoding (``solver="sphere"``) is the baseline ``box-bnb`` replaces.
Everything runs in this one process with one thread per library.

The learned section (``--learned``, issue 14's learned targets) on ``overcomplete-m64``, N = 3:
``mpcq generate --n 10000`` (the train split's defaults, in-process), ``train-surrogate`` defaults
(per-channel level heads, :mod:`mpcq.heads`; one torch thread), then the closed loop of the policy
and of the exact MPC from 8 seeded unit-sphere starts × 40 steps (Σ‖e‖², no dropout), and again from
starts at radius 2 (twice as far out as the training starts: the support warning's case). Decision
latency: ``act_pattern`` against ``MPC.solve`` on the exact closed loop's states. ``guided`` (the
policy's rollout as incumbent, :mod:`mpcq.solvers.guided`) against unguided ``exact`` (box-bnb) on
the same states: time, nodes, statuses and costs.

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


def closed_loop(policy, sc: Scenario, starts: np.ndarray, steps: int) -> tuple[float, list]:
    """Σ‖e‖² over closed-loop runs from ``starts`` and the (x_qs, x_ref) pairs decided on."""
    from mpcq.heads import run_pattern_policy

    total, states = 0.0, []
    for x0 in starts:
        refs, qs, _ = run_pattern_policy(policy, x0, steps, sc)
        total += float(np.sum((refs - qs)[1:] ** 2))
        states += list(zip(qs[:-1], refs[:-1], strict=True))
    return total, states


def learned_block(args, log) -> dict:
    """The learned targets of issue 14 on overcomplete-m64, N = 3 (see the module docs)."""
    import tempfile
    import warnings

    from mpcq import dataset as ds
    from mpcq.policy import OutOfSupportWarning, load_policy
    from mpcq.surrogate import TrainConfig, train_surrogate

    name, N = "overcomplete-m64", 3
    sc = mpcq.load_scenario(name)
    out: dict = {"scenario": name, "N": N}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "train.parquet"
        t0 = time.perf_counter()
        gen = ds.generate(ds.train_split_config(name, N, n=args.learned_rows), data)
        out["generation"] = {"rows": gen.rows, "seconds": time.perf_counter() - t0, "workers": "in-process"}
        log(f"generated {gen.rows} rows in {out['generation']['seconds']:.1f} s")
        policy, history = train_surrogate(data, TrainConfig(threads=1, epochs=args.learned_epochs))
        policy.save(Path(tmp) / "model")
        policy = load_policy(Path(tmp) / "model", sc)
        m = policy.meta["metrics"]
        out["training"] = {
            "seconds": history.seconds,
            "epochs_run": len(history.loss),
            "val_accuracy_per_channel": m["val_accuracy"],
            "val_pattern_match": m["val_pattern_match"],
            "hidden": policy.hidden,
            "features": policy.features,
        }
        log(f"trained in {history.seconds:.1f} s: val {m['val_accuracy']:.2%} per channel")
    exact = mpcq.MPC(sc, N)
    rng = np.random.default_rng(args.learned_seed)
    starts = rng.normal(size=(8, sc.n))
    starts /= np.linalg.norm(starts, axis=1, keepdims=True)
    for radius, key in ((1.0, "closed_loop"), (2.0, "closed_loop_radius2")):
        before = policy.out_of_support
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OutOfSupportWarning)
            cost_policy, _ = closed_loop(policy, sc, radius * starts, 40)
        cost_exact, states = closed_loop(exact, sc, radius * starts, 40)
        out[key] = {
            "starts": 8, "steps": 40, "radius": radius, "policy_cost": cost_policy, "exact_cost": cost_exact,
            "ratio": cost_policy / cost_exact, "out_of_support_decisions": policy.out_of_support - before,
        }  # fmt: skip
        if radius == 1.0:
            unit_states = states
        log(f"closed loop r={radius}: policy {cost_policy:.4f} exact {cost_exact:.4f}")
    X = np.array([s[0] for s in unit_states])
    Xr = np.array([s[1] for s in unit_states])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutOfSupportWarning)
        policy.act_pattern(X[0], Xr[0])
        t_pol = []
        for x, xr in zip(X, Xr, strict=True):
            t = time.perf_counter()
            policy.act_pattern(x, xr)
            t_pol.append(time.perf_counter() - t)
        guided = mpcq.MPC(sc, N, solver="guided", guide=policy)
        ref, res = run(exact, X, Xr, 1e9), run(guided, X, Xr, 1e9)
        ref, res = run(exact, X, Xr, 1e9), run(guided, X, Xr, 1e9)  # second pass: warm caches for both
    out["latency"] = {
        "policy_median_us": float(np.median(t_pol) * 1e6),
        "policy_p95_us": float(np.percentile(t_pol, 95) * 1e6),
        "exact_median_us": float(np.median(ref["times"]) * 1e6),
        "speedup_median": float(np.median(ref["times"]) / np.median(t_pol)),
    }
    stats = guided._solver.stats
    out["guided"] = {
        "unguided": summary(ref),
        "guided": summary(res, ref),
        "unguided_mean_nodes": float(np.mean(ref["nodes"])),
        "guided_mean_nodes": float(np.mean(res["nodes"])),
        "speedup_median": float(np.median(ref["times"]) / np.median(res["times"])),
        "speedup_total": float(np.sum(ref["times"]) / np.sum(res["times"])),
        "same_statuses": ref["statuses"] == res["statuses"],
        "proposal_optimal_rate": stats["proposal_optimal"] / max(stats["proposed"], 1),
        "first_move_equal_rate": stats["first_optimal"] / max(stats["proposed"], 1),
        "deferred": stats["deferred"],
        "solves": stats["solves"],
    }
    far = mpcq.MPC(sc, N, solver="guided", guide=policy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutOfSupportWarning)
        for x0 in 2.0 * starts:
            far.solve(x0, x0)
    out["guided"]["deferred_at_radius2_starts"] = far._solver.stats["deferred"]
    return out


def render_learned(e: dict) -> list[str]:
    g, lat, cl, far = e["guided"], e["latency"], e["closed_loop"], e["closed_loop_radius2"]
    t = e["training"]
    return [
        f"## Learned policy past the alphabet: {e['scenario']}, N = {e['N']}",
        "",
        f"Dataset: `mpcq generate --n {e['generation']['rows']}` defaults, "
        f"{e['generation']['seconds']:.1f} s ({e['generation']['workers']}). Policy: per-channel level "
        f"heads {t['hidden']} on {t['features']}, {t['epochs_run']} epochs in {t['seconds']:.0f} s; "
        f"validation {t['val_accuracy_per_channel']:.2%} of channels right, "
        f"{t['val_pattern_match']:.2%} of whole patterns.",
        "",
        "| | policy Σ‖e‖² | exact MPC Σ‖e‖² | ratio | out-of-support decisions |",
        "|---|---|---|---|---|",
        f"| 8 unit-sphere starts × 40 steps | {cl['policy_cost']:.4f} | {cl['exact_cost']:.4f} | "
        f"{cl['ratio']:.3f} | {cl['out_of_support_decisions']} |",
        f"| same starts at radius 2 | {far['policy_cost']:.4f} | {far['exact_cost']:.4f} | "
        f"{far['ratio']:.3f} | {far['out_of_support_decisions']} |",
        "",
        f"Decision latency (on the exact loop's {g['unguided']['instances']} states): policy "
        f"{lat['policy_median_us']:.1f} µs median (p95 {lat['policy_p95_us']:.1f}), exact "
        f"{lat['exact_median_us']:.0f} µs median: {lat['speedup_median']:.1f}x.",
        "",
        "| same states | median ms | p95 ms | mean nodes | proven optimal |",
        "|---|---|---|---|---|",
        f"| exact (box-bnb) | {g['unguided']['median_ms']:.3f} | {g['unguided']['p95_ms']:.3f} | "
        f"{g['unguided_mean_nodes']:.1f} | {g['unguided']['proven_optimal']:.0%} |",
        f"| guided | {g['guided']['median_ms']:.3f} | {g['guided']['p95_ms']:.3f} | "
        f"{g['guided_mean_nodes']:.1f} | {g['guided']['proven_optimal']:.0%} |",
        "",
        f"guided / unguided speed-up: {g['speedup_median']:.2f}x median, {g['speedup_total']:.2f}x "
        f"total; same statuses: {g['same_statuses']}; cost disagreements: "
        f"{g['guided'].get('cost_disagreements', 0)}. "
        f"The policy's rollout was already optimal in {g['proposal_optimal_rate']:.1%} of the solves "
        f"(first move equal to the exact one: {g['first_move_equal_rate']:.1%}); from the radius-2 starts "
        f"guided deferred to the exact search in {g['deferred_at_radius2_starts']} of 8 solves.",
        "",
    ]


def learned_targets(e: dict) -> list[str]:
    g, lat, cl = e["guided"], e["latency"], e["closed_loop"]

    def verdict(ok):
        return "met" if ok else "NOT met"

    us, speedup = lat["policy_median_us"], lat["speedup_median"]
    return [
        f"learned closed loop within 3 % of exact: ratio {cl['ratio']:.3f} — {verdict(cl['ratio'] <= 1.03)}",
        f"learned decision <= 100 µs: {us:.1f} µs — {verdict(us <= 100)}",
        f"learned >= 10x faster than exact: {speedup:.1f}x — {verdict(speedup >= 10)}",
        f"guided >= 3x faster than unguided, same proofs: {g['speedup_median']:.2f}x, same statuses "
        f"{g['same_statuses']} — {verdict(g['speedup_median'] >= 3 and g['same_statuses'])}",
        f"generation of 10 000 rows <= 5 min: {e['generation']['seconds']:.1f} s — "
        f"{verdict(e['generation']['seconds'] <= 300)}",
    ]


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
    if "learned" in report:
        lines += render_learned(report["learned"])
    lines += ["## Targets (issue 14)", ""] + [f"* {t}" for t in targets(report)]
    if "learned" in report:
        lines += [f"* {t}" for t in learned_targets(report["learned"])]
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
    parser.add_argument("--learned", action="store_true", help="run only the learned section, merged in")
    parser.add_argument("--learned-rows", type=int, default=10_000)
    parser.add_argument("--learned-epochs", type=int, default=None, help="default: the architecture's")
    parser.add_argument("--learned-seed", type=int, default=0, help="seed of the unit-sphere starts")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    from mpcq.io import atomic_path, read_report, write_json

    jpath = args.out / "scale.json"
    if args.render_only:
        report = read_report(jpath, SCHEMA, "scale benchmark")
    elif args.learned:
        report = read_report(jpath, SCHEMA, "scale benchmark")
        started = time.perf_counter()
        report["learned"] = learned_block(
            args, lambda text: print(f"[{time.perf_counter() - started:7.1f} s] {text}", flush=True)
        )
        report["learned"]["command"] = " ".join(["python", Path(sys.argv[0]).as_posix(), *sys.argv[1:]])
        report["learned"]["date"] = datetime.now(UTC).isoformat(timespec="seconds")
        write_json(jpath, report)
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
