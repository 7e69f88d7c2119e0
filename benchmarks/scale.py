"""Exact solving at scale (issue 14): long horizons on ``paper``, many channels on ``overcomplete-m*``.

    python benchmarks/scale.py             # the recorded run (about 15 minutes)
    python benchmarks/scale.py --quick     # a smoke run (about a minute)
    python benchmarks/scale.py --render-only   # scale.md and scale.png from scale.json
    python benchmarks/scale.py --learned   # only the learned section (about 3 minutes), into scale.json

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
(per-channel level heads with the checkpoint's default ``decode="search"``, :mod:`mpcq.learn.heads`; one
torch thread), then the closed loop of the policy, of its heads alone (``decode="argmax"``) and of
the exact MPC from 8 seeded unit-sphere starts × 40 steps (Σ‖e‖², no dropout), and again from
starts at radius 2 (twice as far out as the training starts: the support warning's case). Decision
latency: ``act_pattern`` against ``MPC.solve`` on the exact closed loop's states. ``guided`` (the
policy's searched sequence as incumbent, :mod:`mpcq.solvers.guided`) against unguided ``exact``
(box-bnb) on the same states: time, nodes, statuses and costs; and the same at N = 5 with an N = 5
policy of its own (``--no-learned-n5`` leaves it out: it adds about two minutes).

Results: ``benchmarks/results/scale.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

import mpcq  # noqa: E402
import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import now, provenance, publish  # noqa: E402
from mpcq.apps.bench.timing import time_each  # noqa: E402
from mpcq.common.errors import OutOfSupportWarning  # noqa: E402
from mpcq.common.io import read_report, write_json  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.core.optimality import agrees, tie_tolerance  # noqa: E402
from mpcq.core.scenario import Scenario  # noqa: E402
from mpcq.learn.checkpoint import load_policy  # noqa: E402
from mpcq.learn.level_search import LevelSearchPolicy  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402
from mpcq.solvers.base import Deadline  # noqa: E402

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
    """Solve in order until ``budget`` seconds are spent (at least one instance), each timed by the
    harness (after one untimed solve that compiles and builds the model)."""
    timing, sols = time_each(lambda i: mpc.solve(X[i], Xr[i]), len(X), budget_s=budget, warmup=1)
    return dict(
        times=timing.seconds.tolist(),
        costs=[sol.cost for sol in sols],
        statuses=[sol.status for sol in sols],
        nodes=[sol.nodes for sol in sols],
        method=mpc.method,
    )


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
        out["compared"] = int(both.sum())
        out["cost_disagreements"] = int((~agrees(a, b))[both].sum())
        # where the peer stopped early: is its sequence ever better than exact's proven one?
        out["peer_better_than_exact"] = int((a < b - tie_tolerance(b)).sum())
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
    total, states = 0.0, []
    for x0 in starts:
        run = mpcq.simulate(sc, policy, x0, steps)
        total += run.tracking_cost
        states += list(zip(run.x_qs[:-1], run.x_ref[:-1], strict=True))
    return total, states


def _trained_policy(name: str, N: int, args, log, tmp: Path) -> tuple:
    """``mpcq generate`` + ``train-surrogate`` defaults in-process: (policy, generation, training)."""
    data = tmp / f"train-N{N}.parquet"
    t0 = time.perf_counter()
    gen = ds.generate(ds.train_split_config(name, N, n=args.learned_rows), data)
    generation = {"rows": gen.rows, "seconds": time.perf_counter() - t0, "workers": "in-process"}
    log(f"N = {N}: generated {gen.rows} rows in {generation['seconds']:.1f} s")
    policy, history = train_surrogate(data, TrainConfig(threads=1, epochs=args.learned_epochs))
    policy.save(tmp / f"model-N{N}")
    policy = load_policy(tmp / f"model-N{N}", name)
    m = policy.meta["metrics"]
    training = {
        "seconds": history.seconds,
        "epochs_run": len(history.loss),
        "val_accuracy_per_channel": m["val_accuracy"],
        "val_pattern_match": m["val_pattern_match"],
        "hidden": policy.hidden,
        "features": policy.features,
        "decode": policy.decode,
    }
    log(f"N = {N}: trained in {history.seconds:.1f} s: val {m['val_accuracy']:.2%} per channel")
    return policy, generation, training


def _guided_block(policy, sc: Scenario, N: int, X: np.ndarray, Xr: np.ndarray) -> tuple[dict, dict]:
    """``guided`` against unguided ``exact`` on the same states: (the guided entry, the unguided run)."""
    exact = mpcq.MPC(sc, N)
    guided = mpcq.MPC(sc, N, solver="guided", guide=policy)
    ref, res = run(exact, X, Xr, 1e9), run(guided, X, Xr, 1e9)
    ref, res = run(exact, X, Xr, 1e9), run(guided, X, Xr, 1e9)  # second pass: warm caches for both
    stats = guided._solver.stats
    ceiling = _proposal_ceiling(exact._solver, X, Xr)
    entry = {
        **ceiling,
        "N": N,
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
    return entry, ref


def _proposal_ceiling(solver, X: np.ndarray, Xr: np.ndarray) -> dict:
    """What any proposal can save box-bnb on these states: its solve warm-started with the proven
    optimum itself (the best incumbent there is, from the start), and the time of its root alone
    (a zero time limit with one-node slices stops the search after the root)."""

    optima = [solver.solve(x, xr, None, Deadline(None)).u for x, xr in zip(X, Xr, strict=True)]
    for _ in range(2):  # the second pass is recorded, as for the solvers
        oracle, sols = time_each(lambda i: solver.solve(X[i], Xr[i], None, Deadline(None), optima[i]), len(X))
        solver.SLICE = 1
        root, _ = time_each(lambda i: solver.solve(X[i], Xr[i], None, Deadline(0.0)), len(X))
        del solver.SLICE  # back to the class's slices
    return {
        "oracle_median_ms": oracle.median_us / 1e3,
        "oracle_mean_nodes": float(np.mean([sol.nodes for sol in sols])),
        "root_median_ms": root.median_us / 1e3,
    }


def learned_block(args, log) -> dict:
    """The learned targets of issue 14 on overcomplete-m64, N = 3, and guided at N = 5 (see the
    module docs)."""
    name, N = "overcomplete-m64", 3
    sc = mpcq.load_scenario(name)
    out: dict = {"scenario": name, "N": N}
    with tempfile.TemporaryDirectory() as tmp:
        policy, out["generation"], out["training"] = _trained_policy(name, N, args, log, Path(tmp))
        policy5 = None
        if args.learned_n5:
            policy5, gen5, train5 = _trained_policy(name, 5, args, log, Path(tmp))
    exact = mpcq.MPC(sc, N)
    rng = np.random.default_rng(args.learned_seed)
    starts = rng.normal(size=(8, sc.n))
    starts /= np.linalg.norm(starts, axis=1, keepdims=True)
    decode = policy.decode
    for radius, key in ((1.0, "closed_loop"), (2.0, "closed_loop_radius2")):
        before = policy.out_of_support
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OutOfSupportWarning)
            cost_policy, _ = closed_loop(policy, sc, radius * starts, 40)
            outside = policy.out_of_support - before
            policy.decode = "argmax"  # the heads alone, for comparison
            cost_argmax, _ = closed_loop(policy, sc, radius * starts, 40)
            policy.decode = decode
            zero_start = LevelSearchPolicy(sc, policy.horizon, policy.decode)
            cost_zero, _ = closed_loop(zero_start, sc, radius * starts, 40)
        cost_exact, states = closed_loop(exact, sc, radius * starts, 40)
        out[key] = {
            "starts": 8, "steps": 40, "radius": radius, "policy_cost": cost_policy, "exact_cost": cost_exact,
            "ratio": cost_policy / cost_exact, "out_of_support_decisions": outside,
            "decode": decode, "argmax_cost": cost_argmax, "argmax_ratio": cost_argmax / cost_exact,
            "zero_start_cost": cost_zero, "zero_start_ratio": cost_zero / cost_exact,
        }  # fmt: skip
        if radius == 1.0:
            unit_states = states
        log(
            f"closed loop r={radius}: policy {cost_policy:.4f}, argmax {cost_argmax:.4f}, "
            f"exact {cost_exact:.4f}"
        )
    X = np.array([s[0] for s in unit_states])
    Xr = np.array([s[1] for s in unit_states])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutOfSupportWarning)
        decisions, _ = time_each(lambda i: policy.act_pattern(X[i], Xr[i]), len(X), warmup=1)
        t_pol = decisions.seconds
        out["guided"], ref = _guided_block(policy, sc, N, X, Xr)
        if policy5 is not None:
            # the N = 5 policy guides the N = 5 search on the states of the N = 5 exact loop
            _, states5 = closed_loop(mpcq.MPC(sc, 5), sc, starts, 40)
            X5, Xr5 = np.array([s[0] for s in states5]), np.array([s[1] for s in states5])
            out["guided_N5"], _ = _guided_block(policy5, sc, 5, X5, Xr5)
            out["guided_N5"].update(generation=gen5, training=train5)
            log(f"guided N = 5: {out['guided_N5']['speedup_median']:.2f}x")
    out["latency"] = {
        "policy_median_us": float(np.median(t_pol) * 1e6),
        "policy_p95_us": float(np.percentile(t_pol, 95) * 1e6),
        "exact_median_us": float(np.median(ref["times"]) * 1e6),
        "speedup_median": float(np.median(ref["times"]) / np.median(t_pol)),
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
    t, nan = e["training"], float("nan")
    return [
        f"## Learned policy past the alphabet: {e['scenario']}, N = {e['N']}",
        "",
        f"Dataset: `mpcq generate --n {e['generation']['rows']}` defaults, "
        f"{e['generation']['seconds']:.1f} s ({e['generation']['workers']}). Policy: per-channel level "
        f"heads {t['hidden']} on {t['features']}, {t['epochs_run']} epochs in {t['seconds']:.0f} s; "
        f"validation {t['val_accuracy_per_channel']:.2%} of channels right, "
        f"{t['val_pattern_match']:.2%} of whole patterns. Decode: `{t.get('decode', 'argmax')}` "
        "(`search`: a single-level search on the MPC's cost J over the whole sequence from the heads' "
        "pattern, mpcq.learn.heads; `argmax`: the heads alone).",
        "",
        "| | policy Σ‖e‖² | ratio | heads alone (argmax) Σ‖e‖² | ratio | search from u = 0 (no network) "
        "Σ‖e‖² | ratio | exact MPC Σ‖e‖² | out-of-support decisions |",
        "|---|---|---|---|---|---|---|---|---|",
        *(
            f"| {label} | {c['policy_cost']:.4f} | {c['ratio']:.3f} | {c.get('argmax_cost', nan):.4f} | "
            f"{c.get('argmax_ratio', nan):.3f} | {c.get('zero_start_cost', nan):.4f} | "
            f"{c.get('zero_start_ratio', nan):.3f} | {c['exact_cost']:.4f} | "
            f"{c['out_of_support_decisions']} |"
            for label, c in (("8 unit-sphere starts × 40 steps", cl), ("same starts at radius 2", far))
        ),
        "",
        f"Decision latency (on the exact loop's {g['unguided']['instances']} states): policy "
        f"{lat['policy_median_us']:.1f} µs median (p95 {lat['policy_p95_us']:.1f}), exact "
        f"{lat['exact_median_us']:.0f} µs median: {lat['speedup_median']:.1f}x.",
        "",
        *_guided_table(g, "same states"),
        "",
        f"guided / unguided speed-up: {g['speedup_median']:.2f}x median, {g['speedup_total']:.2f}x "
        f"total; same statuses: {g['same_statuses']}; cost disagreements: "
        f"{g['guided'].get('cost_disagreements', 0)}. "
        f"The policy's proposal was already optimal in {g['proposal_optimal_rate']:.1%} of the solves "
        f"(first move equal to the exact one: {g['first_move_equal_rate']:.1%}); from the radius-2 starts "
        f"guided deferred to the exact search in {g['deferred_at_radius2_starts']} of 8 solves.",
        "",
        *_render_guided_n5(e.get("guided_N5")),
    ]


def _guided_table(g: dict, title: str) -> list[str]:
    """Unguided vs guided box-bnb on the same states, then the proposal's ceiling."""
    return [
        f"| {title} | median ms | p95 ms | mean nodes | proven optimal |",
        "|---|---|---|---|---|",
        f"| exact (box-bnb) | {g['unguided']['median_ms']:.3f} | {g['unguided']['p95_ms']:.3f} | "
        f"{g['unguided_mean_nodes']:.1f} | {g['unguided']['proven_optimal']:.0%} |",
        f"| guided | {g['guided']['median_ms']:.3f} | {g['guided']['p95_ms']:.3f} | "
        f"{g['guided_mean_nodes']:.1f} | {g['guided']['proven_optimal']:.0%} |",
        *_ceiling_lines(g),
    ]


def _ceiling_lines(g: dict) -> list[str]:
    """The oracle row (box-bnb warm-started with the optimum) and the root's time, where recorded."""
    if "oracle_median_ms" not in g:
        return []
    ratio = g["unguided"]["median_ms"] / g["oracle_median_ms"]
    return [
        f"| box-bnb given the optimum as incumbent (any proposal's ceiling) | "
        f"{g['oracle_median_ms']:.3f} | | {g['oracle_mean_nodes']:.1f} | |",
        "",
        f"The best any proposal can do here is the optimum itself as the incumbent from the start: "
        f"{ratio:.2f}x (every node whose bound is below J* must still be searched to prove it); the root "
        f"alone takes {g['root_median_ms']:.3f} ms median.",
    ]


def _render_guided_n5(g: dict | None) -> list[str]:
    if g is None:
        return []
    t = g["training"]
    return [
        f"Guided at N = 5 (its own policy: `mpcq generate --n {g['generation']['rows']}` at N = 5, "
        f"{g['generation']['seconds']:.0f} s; {t['epochs_run']} epochs, {t['val_accuracy_per_channel']:.2%} "
        f"of channels, {t['val_pattern_match']:.2%} of patterns), on the N = 5 exact loop's "
        f"{g['unguided']['instances']} states:",
        "",
        *_guided_table(g, "same states, N = 5"),
        "",
        f"N = 5 guided / unguided: {g['speedup_median']:.2f}x median, {g['speedup_total']:.2f}x total; same "
        f"statuses: {g['same_statuses']}; cost disagreements: {g['guided'].get('cost_disagreements', 0)}; "
        f"proposal already optimal in {g['proposal_optimal_rate']:.1%} of the solves.",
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
        *(
            [
                f"(N = 5) guided >= 3x faster than unguided, same proofs: {g5['speedup_median']:.2f}x, "
                f"same statuses {g5['same_statuses']} — "
                f"{verdict(g5['speedup_median'] >= 3 and g5['same_statuses'])}"
            ]
            if (g5 := e.get("guided_N5"))
            else []
        ),
        f"generation of 10 000 rows <= 5 min: {e['generation']['seconds']:.1f} s — "
        f"{verdict(e['generation']['seconds'] <= 300)}",
    ]


def render_md(report: dict) -> str:
    a = report["arguments"]
    lines = [
        "# Exact solving at scale",
        "",
        f"Command: `{report['command']}` ({report['created']}); machine: "
        f"{report['machine'].get('cpu', '?')}, {report['machine'].get('cores', '?')} cores (shared).",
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
    fig, (ax1, ax2) = pyplot().subplots(1, 2, figsize=(11, 4.2))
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
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few instances, short budgets")
    parser.add_argument("--render-only", action="store_true", help="re-render md/png from the json")
    parser.add_argument("--learned", action="store_true", help="run only the learned section, merged in")
    parser.add_argument("--learned-rows", type=int, default=10_000)
    parser.add_argument("--learned-epochs", type=int, default=None, help="default: the architecture's")
    parser.add_argument("--learned-seed", type=int, default=0, help="seed of the unit-sphere starts")
    parser.add_argument(
        "--learned-n5", action=argparse.BooleanOptionalAction, default=True,
        help="also train an N = 5 policy and measure guided at N = 5 (about 3 more minutes)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    jpath = args.out / "scale.json"
    if args.render_only:
        report = read_report(jpath, SCHEMA, "scale benchmark")
    elif args.learned:
        report = read_report(jpath, SCHEMA, "scale benchmark")
        started = time.perf_counter()
        report["learned"] = learned_block(
            args, lambda text: print(f"[{time.perf_counter() - started:7.1f} s] {text}", flush=True)
        )
        report["learned"]["command"] = provenance(SCHEMA, "scale.py")["command"]
        report["learned"]["created"] = now()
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

        report = provenance(SCHEMA, "scale.py") | dict(arguments=settings, quick=bool(args.quick))
        report["paper"] = paper_block(ns, log)
        report["overcomplete"] = overcomplete_block(ns, log)
        report["wall_s"] = time.perf_counter() - started
    publish(report, args.out, "scale", render_md, render_png, json=not (args.render_only or args.learned))


if __name__ == "__main__":
    main()
