"""Exact MPC with a coupled ``R``: ``box-bnb`` on members of the overcomplete family whose channels'
effort is coupled, against the same member with a diagonal ``R`` and against the previous form.

    python benchmarks/coupled_exact.py            # about 3 minutes on the 2-core machine
    python benchmarks/coupled_exact.py --quick    # a smoke run

``overcomplete(48, seed=1, coupling=ρ)`` (issue 24's unseen member; ``R = 0.02 (I + ρ (S + Sᵀ))``,
``S`` the shift: neighbouring channels coupled) for ρ in ``--couplings``, ``ρ = 0`` the diagonal
member. States: the exact N = 3 closed loop's (``SPHERE_TEST_PROTOCOL``, 8 unit-sphere starts × 40
steps), ``--timed`` of them evenly spaced; on each, ``MPC.solve`` at N = 3 and N = 5 (one thread,
single calls: median, p95, max, nodes; every status must be optimal). Above ρ = 0.1 the N = 5
solves run on ``--strong-states`` states with a ``--strong-limit`` each, and say when they hit it.

``box-bnb`` writes a coupled ``R`` as ``λ I + CᵀC`` with ``C`` the Cholesky root of the rest
(:func:`mpcq.solvers.least_squares.coupled_root`), ``C``'s rows sparse rows of the least-squares form:
a tridiagonal ``R`` costs each column two entries. The previous form stacked the same rows as dense
ones (``N·m`` more rows: 240 at N = 5 against 20); it is rebuilt here (``StackedRows``: the same
relaxation and search, so the same nodes, on dense rows) and timed on the first ``--stacked`` states
of ``--stacked-coupling`` in the same run, its costs checked against the sparse form's.

Writes ``benchmarks/results/coupled_exact.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.common.io import read_report  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.core.horizon import HorizonModel  # noqa: E402
from mpcq.core.optimality import agrees  # noqa: E402
from mpcq.core.scenarios.overcomplete import overcomplete  # noqa: E402
from mpcq.loop.protocol import SPHERE_TEST_PROTOCOL  # noqa: E402
from mpcq.solvers.base import Deadline  # noqa: E402
from mpcq.solvers.box import BoxBranchAndBound  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-coupled-exact/1"
MEMBER = {"m": 48, "seed": 1}
HORIZONS = (3, 5)
#: issue 24's targets: exact, coupled-R m = 48 (its unseen member's ρ), median per solve (ms), all proven
TARGET_COUPLING, TARGET_MS = 0.05, {3: 5.0, 5: 50.0}
#: couplings above this are solved at N = 5 on ``--strong-states`` states only, with a time limit each:
#: λ_min(R) = 0.02 (1 − 2ρ cos(π/(m+1))) leaves less of R to the |u| term, the relaxation weakens
#: and the search grows (ρ = 0.3 unlimited, 8 states: median 1.1 s, the worst 187 s)
STRONG = 0.1


class StackedRows(BoxBranchAndBound):
    """``box-bnb`` on the previous form: the root of the coupled part as dense rows of ``A``."""

    name = "box-bnb (stacked dense rows)"

    def __init__(self, model: HorizonModel) -> None:
        super().__init__(model)
        L = self._L
        self._At = np.ascontiguousarray(self._form.matrix().T)
        self._root = (np.zeros((L, 0), np.int64), np.zeros((L, 0)))
        self._problem = (self._At, *self._root, self._norms, self._d)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def loop_states(sc, count: int) -> list:
    """``count`` states, evenly spaced, of the exact N = 3 closed loop."""
    runs = SPHERE_TEST_PROTOCOL.run(mpcq.MPC(sc, 3), sc)
    states = [(t.x_qs[k], t.x_ref[k]) for t in runs for k in range(len(t.x_qs) - 1)]
    return [states[i] for i in np.linspace(0, len(states) - 1, count).astype(int)]


def timed_solves(solve, states: list) -> dict:
    """Single solves of ``states`` (after one untimed), their times, costs, nodes and statuses."""
    solve(*states[0])
    times, costs, nodes, statuses = [], [], [], []
    for x, xr in states:
        start = time.perf_counter()
        cost, status, count = solve(x, xr)
        times.append(time.perf_counter() - start)
        costs.append(cost)
        nodes.append(count)
        statuses.append(status)
    t = np.array(times) * 1e3
    return {
        "instances": len(states),
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(t.max()),
        "nodes_median": float(np.median(nodes)),
        "statuses": sorted(set(statuses)),
        "times_ms": t.tolist(),
        "costs": [float(c) for c in costs],
    }


def member_block(coupling: float, args) -> dict:
    sc = overcomplete(MEMBER["m"], seed=MEMBER["seed"], coupling=coupling)
    states = loop_states(sc, args.timed)
    block = {"scenario": sc.name, "coupling": coupling, "horizons": {}}
    for N in HORIZONS:
        strong = coupling > STRONG and N > 3
        mpc = mpcq.MPC(sc, N, time_limit=args.strong_limit if strong else None)

        def solve(x, xr, mpc=mpc):
            s = mpc.solve(x, xr)
            return s.cost, s.status, s.nodes

        picked = states[: args.strong_states] if strong else states
        block["horizons"][str(N)] = h = {
            "solver": mpc.solve(*states[0]).solver,
            "time_limit_s": mpc.time_limit,
            **timed_solves(solve, picked),
        }
        log(f"{sc.name} N={N}: median {h['median_ms']:.2f} ms, p95 {h['p95_ms']:.1f} ms")
    return block, sc, states


def stacked_block(sc, states: list, reference: dict, limit_s: float) -> dict:
    """The previous (dense-rows) form on the first ``len(states)`` states, with a time limit each."""
    block = {}
    for N in HORIZONS:
        solver = StackedRows(HorizonModel(sc, N))

        def solve(x, xr, solver=solver):
            raw = solver.solve(x, xr, None, Deadline(limit_s))
            return raw.cost, raw.status, raw.nodes

        h = timed_solves(solve, states)
        ref = reference["horizons"][str(N)]
        same = agrees(np.array(h["costs"]), np.array(ref["costs"][: len(states)]))
        h["agree_with_sparse"] = int(np.sum(same))
        h["sparse_median_ms_same_states"] = float(np.median(ref["times_ms"][: len(states)]))
        h["rows"] = int(solver._At.shape[1])
        block[str(N)] = h
        log(
            f"stacked N={N}: median {h['median_ms']:.2f} ms ({h['statuses']}), agree {h['agree_with_sparse']}"
        )
    return block


def render(report: dict) -> str:
    lines = [
        "# Exact MPC with a coupled R (box-bnb)",
        "",
        f"`{report['command']}` · {report['created']} · {report['machine']['cpu']}, one thread · mpcq "
        f"{report['package_version']}",
        "",
        f"`overcomplete({MEMBER['m']}, seed={MEMBER['seed']}, coupling=ρ)`, `MPC.solve` (box-bnb) on "
        f"{report['members'][0]['horizons']['3']['instances']} states of the exact N = 3 closed loop "
        "(8 unit-sphere starts × 40 steps, evenly spaced), single calls; ρ = 0 is the diagonal member.",
        "",
        "| ρ | N | median | p95 | max | nodes (median) | / diagonal (median) | statuses |",
        "|---|---|---|---|---|---|---|---|",
    ]
    diagonal = {
        N: b["median_ms"] for m in report["members"] if m["coupling"] == 0 for N, b in m["horizons"].items()
    }
    for member in report["members"]:
        for N, h in member["horizons"].items():
            ratio = f"{h['median_ms'] / diagonal[N]:.2f}x" if N in diagonal else "—"
            limited = ""
            if h.get("time_limit_s"):
                hit = sum(t >= 1e3 * h["time_limit_s"] for t in h["times_ms"])
                limited = f" ({hit} of {h['instances']} states at the {h['time_limit_s']:g} s limit)"
            lines.append(
                f"| {member['coupling']:g} | {N} | {h['median_ms']:.2f} ms | {h['p95_ms']:.1f} ms | "
                f"{h['max_ms']:.0f} ms | {h['nodes_median']:.0f} | {ratio} | "
                f"{', '.join(h['statuses'])}{limited} |"
            )
    stacked = report.get("stacked")
    if stacked:
        lines += [
            "",
            f"The previous form (the root's rows dense, stacked under the error rows) on the first "
            f"{stacked['horizons']['3']['instances']} states of ρ = {stacked['coupling']:g}, "
            f"{stacked['limit_s']:g} s limit per solve, in the same run (its solver called directly, the "
            "sparse form through `MPC.solve`: the ratio understates the difference by MPC's microseconds):",
            "",
            "| N | rows of A | stacked median | sparse median (same states) | ratio | same cost | statuses |",
            "|---|---|---|---|---|---|---|",
        ]
        for N, h in stacked["horizons"].items():
            sparse = h["sparse_median_ms_same_states"]
            lines.append(
                f"| {N} | {h['rows']} | {h['median_ms']:.2f} ms | {sparse:.2f} ms | "
                f"{h['median_ms'] / sparse:.1f}x | "
                f"{h['agree_with_sparse']}/{h['instances']} | {', '.join(h['statuses'])} |"
            )
    lines += ["", f"Targets (issue 24: its unseen member, ρ = {TARGET_COUPLING:g}, median, all proven):"]
    lines += [f"- {t}" for t in report["targets"]]
    lines += ["", "Medians from a shared, noisy machine; the max is dominated by the hardest instances."]
    return "\n".join(lines) + "\n"


def targets(report: dict) -> list[str]:
    out = []
    for member in report["members"]:
        if member["coupling"] != TARGET_COUPLING:
            continue
        for N, h in member["horizons"].items():
            target = TARGET_MS[int(N)]
            ok = h["median_ms"] <= target and h["statuses"] == ["optimal"]
            out.append(
                f"ρ = {member['coupling']:g}, N = {N}: median {h['median_ms']:.2f} ms <= {target:g} ms, "
                f"all optimal: {'met' if ok else 'NOT met'}"
            )
    return out


def figure(report: dict, path: Path) -> None:
    fig, axes = pyplot().subplots(1, len(HORIZONS), figsize=(10, 4), sharey=False)
    for ax, N in zip(axes, HORIZONS, strict=True):
        data = [m["horizons"][str(N)]["times_ms"] for m in report["members"]]
        labels = [f"ρ={m['coupling']:g}" for m in report["members"]]
        stacked = report.get("stacked")
        if stacked:
            data.append(stacked["horizons"][str(N)]["times_ms"])
            labels.append(f"ρ={stacked['coupling']:g}\nstacked rows")
        ax.boxplot(data, tick_labels=labels, whis=(5, 95), showfliers=True)
        ax.axhline(TARGET_MS[N], color="tab:red", ls="--", lw=1, label=f"target {TARGET_MS[N]:g} ms")
        ax.set_yscale("log")
        ax.set_title(f"box-bnb, m = 48, N = {N}")
        ax.set_ylabel("MPC.solve [ms]")
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--couplings", default="0,0.05,0.1,0.3")
    parser.add_argument("--timed", type=int, default=60, help="Closed-loop states solved per member.")
    parser.add_argument("--stacked", type=int, default=20, help="States the previous form solves.")
    parser.add_argument("--stacked-coupling", type=float, default=0.05)
    parser.add_argument("--stacked-limit", type=float, default=10.0, help="Seconds per stacked solve.")
    parser.add_argument("--strong-states", type=int, default=12, help=f"States at N = 5 for ρ > {STRONG}.")
    parser.add_argument(
        "--strong-limit", type=float, default=10.0, help=f"Seconds per solve at ρ > {STRONG}."
    )
    parser.add_argument("--quick", action="store_true", help="A smoke run: 8 states, N = 3 and 5.")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw from the JSON.")
    args = parser.parse_args()
    if args.quick:
        args.timed, args.stacked, args.strong_states, args.strong_limit = 8, 4, 2, 2.0
    if args.render_only:
        report = read_report(args.out / "coupled_exact.json", SCHEMA, "coupled-exact report")
    else:
        report = provenance(SCHEMA, "coupled_exact.py") | {"members": []}
        for coupling in (float(c) for c in args.couplings.split(",")):
            block, sc, states = member_block(coupling, args)
            report["members"].append(block)
            if coupling == args.stacked_coupling and args.stacked:
                report["stacked"] = {
                    "coupling": coupling,
                    "limit_s": args.stacked_limit,
                    "horizons": stacked_block(sc, states[: args.stacked], block, args.stacked_limit),
                }
    report["targets"] = targets(report)
    publish(report, args.out, "coupled_exact", render, figure, record=not args.quick)


if __name__ == "__main__":
    main()
