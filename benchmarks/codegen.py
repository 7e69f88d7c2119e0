"""Deployment: ``mpcq codegen``'s C99 solver against ``exact`` and the exported surrogate, per decision.

    python benchmarks/codegen.py            # the recorded run (about a minute)
    python benchmarks/codegen.py --quick    # a smoke run

1. ``paper``, N = 3, on the instances of ``benchmarks/exact_solvers.py`` (x_ref uniform in the unit
   disk, x_qs = x_ref + U[-h, h]^n, no mask; 10 000, seeded): the generated C called in a C loop
   (each solve timed with ``clock_gettime``), the same C through ``ctypes`` one call at a time
   (``mpcq.deploy.codegen.CSolver.solve``, the Python overhead included), and ``exact`` through
   ``MPC.solve``; every cost checked against exact's, and the label agreement. Also the C loop at
   N = 1..5, and the size of the object file of ``cc -O2 -std=c99 -c mpcq_solver.c``.
   Beside them, the N = 3 surrogate (``surrogates/paper-N3-default``, trained with the defaults
   when missing) one decision at a time on the same states: ``MLPPolicy.act`` (the compiled numba
   path), its ``mpcq export`` graph in onnxruntime (``OnnxPolicy.act``: one session run per
   decision) and the same network in torch (features in numpy, the module's forward, argmax).
2. ``npc-drive``, N = 5: the states and previous patterns the exact N = 5 closed loop visits over
   two measured periods (1600 instances, as in ``benchmarks/npc_drive.py``), the generated C in a C
   loop (median / p99 / max per solve) beside ``exact`` through ``MPC.solve``.

3. ``pmsm-drive``, N = 3 and 5, ``mpcq codegen --time-varying``: 10 000 instances, each with a
   random rotor angle (its stages' ``Bd(θ + j ω τ)`` passed to ``mpcq_solve_moving``, which computes
   the LQ cost-to-go per solve), the dq currents within ±10 A of the reference and a random previous
   pattern; the C loop (median / p99 / max) beside ``exact`` through ``MPC.solve(..., Bd=)``, every
   cost and sequence checked against exact's. Targets: p99 <= 5 µs at N = 3, <= 10 µs at N = 5 (the
   drive's 10 µs period).

Builds use the test flags (``-O2 -std=c99 -Wall -Wextra -Werror -pedantic``); one thread.
Writes ``benchmarks/results/codegen.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402
import torch  # noqa: E402
from exact_solvers import instances  # noqa: E402

import mpcq  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.bench.timing import Timing, time_each  # noqa: E402
from mpcq.apps.paths import surrogate_path  # noqa: E402
from mpcq.apps.pipeline import train_default_surrogate  # noqa: E402
from mpcq.common.io import read_report  # noqa: E402
from mpcq.core.optimality import agrees  # noqa: E402
from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model  # noqa: E402
from mpcq.deploy.codegen import STRICT_FLAGS, CSolver, compile_object, compile_shared, generate_c  # noqa: E402
from mpcq.deploy.onnx import export_onnx, load_onnx_policy  # noqa: E402
from mpcq.evaluate.drives import simulate_drive  # noqa: E402
from mpcq.learn.checkpoint import load_policy  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-codegen/1"
#: Timed C batches pooled per measurement (after one warm-up batch).
REPEATS = 3


def stats_us(timing: Timing) -> dict:
    """Median, p99 and max of the harness's per-call times, in microseconds."""
    return {
        "samples": len(timing.seconds),
        "median_us": timing.median_us,
        "p99_us": timing.p99_us,
        "max_us": timing.max_us,
    }


def c_loop(cs: CSolver, **batch) -> tuple[dict, object]:
    """The C loop: a warm-up batch, then REPEATS timed batches pooled."""
    cs.batch(**batch)
    runs = [cs.batch(**batch, timed=True) for _ in range(REPEATS)]
    # the C driver times each solve itself (clock_gettime), without the call into it
    return stats_us(Timing(np.concatenate([r.ns for r in runs]) / 1e9)), runs[0]


def object_size(out: Path) -> dict:
    """Sizes of ``mpcq_solver.o`` built as the README says (``size`` sections where available)."""
    obj = compile_object(out)
    result = {"file_bytes": obj.stat().st_size}
    if shutil.which("size"):
        fields = subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True).stdout.split()
        # "text data bss dec hex filename"
        result.update(text=int(fields[6]), data=int(fields[7]), bss=int(fields[8]))
    source = out / "mpcq_solver.c"
    result["source_bytes"] = source.stat().st_size
    return result


def counts(status: np.ndarray) -> dict:
    """How many solves ended with each return code."""
    codes, freq = np.unique(status, return_counts=True)
    return {str(int(c)): int(f) for c, f in zip(codes, freq, strict=True)}


def agreement(c_cost: np.ndarray, c_u: np.ndarray, costs: np.ndarray, U: np.ndarray) -> dict:
    return {
        "same_optimal_cost": float(np.mean(agrees(c_cost, costs))),
        "same_sequence": float(np.mean(np.all(c_u == U, axis=(1, 2)))),
    }


def paper_section(work: Path, count: int, horizons: tuple[int, ...]) -> dict:
    sc = mpcq.load_scenario("paper")
    X, Xr = instances(sc, count, seed=0)
    out = {"instances": count, "per_horizon_c_loop": {}}
    for N in horizons:
        folder = work / f"paper-N{N}"
        generate_c(sc, N, folder)
        cs = CSolver(compile_shared(folder, flags=STRICT_FLAGS), sc)
        loop, first = c_loop(cs, X=X, Xref=Xr)
        out["per_horizon_c_loop"][str(N)] = loop
        if N != 3:
            continue
        print("paper N=3: C loop, ctypes, exact", flush=True)
        out["c_loop"] = loop
        walls, _ = time_each(lambda _, cs=cs: cs.batch(X, Xr), REPEATS)
        out["c_loop_wall_per_solve_us"] = walls.seconds.min() / count * 1e6  # best of REPEATS: least noise
        ctypes_timing, _ = time_each(lambda i, cs=cs: cs.solve(X[i], Xr[i]), count, warmup=1)
        out["ctypes"] = stats_us(ctypes_timing)
        mpc = mpcq.MPC(sc, N, solver="exact")
        exact_timing, sols = time_each(lambda i, mpc=mpc: mpc.solve(X[i], Xr[i]), count, warmup=1)
        costs, U = np.array([sol.cost for sol in sols]), np.array([sol.u for sol in sols])
        out["exact_mpc_solve"] = stats_us(exact_timing)
        out["agreement_with_exact"] = agreement(first.cost, first.u, costs, U)
        out["status_counts"] = counts(first.status)
        out["ratio_exact_to_c_loop"] = out["exact_mpc_solve"]["median_us"] / loop["median_us"]
        out["ratio_ctypes_to_c_loop"] = out["ctypes"]["median_us"] / loop["median_us"]
        out["object"] = object_size(folder)
        print("paper N=3: surrogate compiled, onnxruntime, torch", flush=True)
        out["surrogate"] = surrogate_rows(work, X[: min(count, 5000)], Xr[: min(count, 5000)])
    return out


def timed(decide, X: np.ndarray, Xr: np.ndarray) -> tuple[dict, np.ndarray]:
    """Per-decision times of ``decide(x_qs, x_ref) -> label`` over the states, and the labels."""
    timing, labels = time_each(lambda i: decide(X[i], Xr[i]), len(X), warmup=1)
    return stats_us(timing), np.array(labels, dtype=np.int64)


def surrogate_rows(work: Path, X: np.ndarray, Xr: np.ndarray) -> dict:
    """The N = 3 surrogate per decision: compiled, onnxruntime and torch, with their agreement."""
    path = surrogate_path("paper", 3)
    if not (path / "model.json").exists():
        train_default_surrogate("paper", 3)
    policy = load_policy(path, "paper")
    compiled, labels = timed(policy.act, X, Xr)
    onnx_policy = load_onnx_policy(export_onnx(policy, work / "surrogate.onnx"), "paper")
    onnx_stats, onnx_labels = timed(onnx_policy.act, X, Xr)
    torch.set_num_threads(1)
    net = policy.torch_module().double().eval()
    mean = torch.as_tensor(policy.mean)
    scale = torch.as_tensor(policy.scale)

    def torch_act(x_qs: np.ndarray, x_ref: np.ndarray) -> int:
        features = torch.as_tensor(policy._features(x_qs[None], x_ref[None]))
        with torch.no_grad():
            return int(net((features - mean) / scale).argmax())

    torch_stats, torch_labels = timed(torch_act, X, Xr)
    return {
        "model": str(path),
        "hidden": policy.hidden,
        "decisions": len(X),
        "compiled": compiled,
        "onnxruntime": onnx_stats,
        "torch": torch_stats,
        "same_label_onnxruntime": float(np.mean(onnx_labels == labels)),
        "same_label_torch": float(np.mean(torch_labels == labels)),
    }


def drive_section(work: Path, periods: int) -> dict:
    sc, N = mpcq.load_scenario("npc-drive"), 5
    print(f"npc-drive: exact closed loop N={N}", flush=True)
    loop = simulate_drive(N, periods=periods, settle_periods=1)
    measured = slice(loop.settle_steps, len(loop.U))
    X = loop.X[measured]
    prevs = np.vstack([np.zeros((1, sc.m)), loop.U[:-1]])[measured].astype(np.int8)
    refs = np.zeros((len(X), N + 1, sc.p))
    folder = work / "npc-drive-N5"
    generate_c(sc, N, folder)
    cs = CSolver(compile_shared(folder, flags=STRICT_FLAGS), sc)
    print("npc-drive N=5: C loop, exact", flush=True)
    c_stats, first = c_loop(cs, X=X, references=refs, u_prev=prevs)
    mpc = mpcq.MPC(sc, N)
    exact_timing, sols = time_each(
        lambda i: mpc.solve(X[i], None, reference=refs[i], u_prev=prevs[i]), len(X), warmup=1
    )
    costs, U = np.array([sol.cost for sol in sols]), np.array([sol.u for sol in sols])
    return {
        "instances": len(X),
        "horizon": N,
        "c_loop": c_stats,
        "exact_mpc_solve": stats_us(exact_timing),
        "agreement_with_exact": agreement(first.cost, first.u, costs, U),
        "status_counts": counts(first.status),
        "ratio_exact_to_c_loop": exact_timing.median_us / c_stats["median_us"],
        "object": object_size(folder),
    }


def moving_section(work: Path, count: int, horizons: tuple[int, ...]) -> dict:
    sc = mpcq.load_scenario("pmsm-drive")
    rng = np.random.default_rng(0)
    out = {}
    for N in horizons:
        print(f"pmsm-drive N={N} --time-varying: C loop, exact", flush=True)
        target = np.array([PMSM.i_d_ref, PMSM.i_q_ref])
        X = target + rng.uniform(-10, 10, size=(count, 2))
        refs = np.tile(target, (count, N + 1, 1))
        prevs = rng.integers(0, 2, size=(count, 3)).astype(np.int8)
        angles = rng.uniform(0, 2 * np.pi, size=count)[:, None] + PMSM.omega * PMSM.tau * np.arange(N)
        Bd = pmsm_model(PMSM, angles)
        folder = work / f"pmsm-drive-N{N}-tv"
        generate_c(sc, N, folder, time_varying=True)
        cs = CSolver(compile_shared(folder, flags=STRICT_FLAGS), sc)
        cs.batch_moving(X, refs, prevs, Bd=Bd)
        runs = [cs.batch_moving(X, refs, prevs, Bd=Bd, timed=True) for _ in range(REPEATS)]
        c_stats = stats_us(Timing(np.concatenate([r.ns for r in runs]) / 1e9))
        mpc = mpcq.MPC(sc, N)
        exact_timing, sols = time_each(
            lambda i, mpc=mpc, X=X, refs=refs, prevs=prevs, Bd=Bd: mpc.solve(
                X[i], reference=refs[i], u_prev=prevs[i], Bd=Bd[i]
            ),
            count,
            warmup=1,
        )
        costs, U = np.array([sol.cost for sol in sols]), np.array([sol.u for sol in sols])
        limit = 5.0 if N <= 3 else 10.0
        out[str(N)] = {
            "instances": count,
            "c_loop": c_stats,
            "exact_mpc_solve": stats_us(exact_timing),
            "agreement_with_exact": agreement(runs[0].cost, runs[0].u, costs, U),
            "status_counts": counts(runs[0].status),
            "ratio_exact_to_c_loop": exact_timing.median_us / c_stats["median_us"],
            "p99_target_us": limit,
            "met": c_stats["p99_us"] <= limit,
            "object": object_size(folder),
        }
    return out


def compiler() -> str:
    done = subprocess.run(["cc", "--version"], capture_output=True, text=True, check=False)
    return done.stdout.splitlines()[0] if done.returncode == 0 and done.stdout else "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--render-only", action="store_true", help="Redraw the Markdown from the JSON.")
    args = parser.parse_args()
    if args.render_only:
        report = read_report(args.out / "codegen.json", SCHEMA, "codegen report")
        publish(report, args.out, "codegen", render, json=False)
        return
    if shutil.which("cc") is None:
        sys.exit("benchmarks/codegen.py: no C compiler 'cc' on PATH")
    count = 1000 if args.quick else 10_000
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        paper = paper_section(work, count, (3,) if args.quick else (1, 2, 3, 4, 5))
        drive = drive_section(work, 1 if args.quick else 2)
        moving = moving_section(work, count, (3,) if args.quick else (3, 5))
    report = provenance(SCHEMA, "codegen.py") | {
        "compiler": compiler(),
        "flags": " ".join(STRICT_FLAGS),
        "paper_N3": paper,
        "npc_drive_N5": drive,
        "pmsm_drive_time_varying": moving,
        "targets": {
            "paper_N3_c_median_us": 1.0,
            "npc_drive_N5_c_p99_us": 25.0,
            "met": paper["c_loop"]["median_us"] <= 1.0 and drive["c_loop"]["p99_us"] <= 25.0,
            "paper_N3_mpc_solve_median_us": 10.0,
            "mpc_solve_met": paper["exact_mpc_solve"]["median_us"] <= 10.0,
            "surrogate_compiled_median_us": 5.0,
            "surrogate_met": paper["surrogate"]["compiled"]["median_us"] <= 5.0,
        },
    }
    publish(report, args.out, "codegen", render)


def _row(name: str, s: dict) -> str:
    return (
        f"| {name} | {s['median_us']:.2f} µs | {s['p99_us']:.2f} µs | {s['max_us']:.1f} µs | {s['samples']} |"
    )


def _surrogate_rows(sur: dict | None) -> list[str]:
    if not sur:
        return []
    hidden = "×".join(str(h) for h in sur["hidden"])
    return [
        _row(f"surrogate ({hidden} MLP), compiled `MLPPolicy.act`", sur["compiled"]),
        _row(
            f"surrogate in onnxruntime (`mpcq export`; same label {sur['same_label_onnxruntime']:.2%})",
            sur["onnxruntime"],
        ),
        _row(f"surrogate in torch (same label {sur['same_label_torch']:.2%})", sur["torch"]),
    ]


def _size(o: dict) -> str:
    if "text" in o:
        return f"text {o['text']:,} B, data {o['data']:,} B, bss {o['bss']:,} B (file {o['file_bytes']:,} B)"
    return f"file {o['file_bytes']:,} B"


def render(report: dict) -> str:
    """The Markdown of ``codegen.json``."""
    m, p, d = report["machine"], report["paper_N3"], report["npc_drive_N5"]
    lines = [
        "# Deployment: the generated C99 solver and the learned policy per decision",
        "",
        f"Command: `{report['command']}` · {report['created']} · {m['cpu']}, {m['cores']} cores, one "
        f"thread · {report['compiler']}, `{report['flags']}`.",
        "",
        f"## paper, N = 3 ({p['instances']:,} instances of `benchmarks/exact_solvers.py`, no mask)",
        "",
        "| per decision | median | p99 | max | samples |",
        "|---|---|---|---|---|",
        _row("generated C, in a C loop (clock_gettime per solve)", p["c_loop"]),
        _row("generated C through ctypes (`CSolver.solve`)", p["ctypes"]),
        _row("`exact` through `MPC.solve`", p["exact_mpc_solve"]),
        *_surrogate_rows(p.get("surrogate")),
        "",
        f"C loop wall time per solve (untimed batch, mean, best of {REPEATS}): "
        f"{p['c_loop_wall_per_solve_us']:.2f} µs. Median ratios: "
        f"exact / C {p['ratio_exact_to_c_loop']:.0f}×, ctypes / C {p['ratio_ctypes_to_c_loop']:.1f}×. "
        f"Same optimal cost as exact: {p['agreement_with_exact']['same_optimal_cost']:.2%}; same sequence "
        f"(the canonical tie rule): {p['agreement_with_exact']['same_sequence']:.2%}; statuses "
        f"{p['status_counts']}.",
        "",
        f"Object file (`cc -O2 -std=c99 -c mpcq_solver.c`): {_size(p['object'])}; source "
        f"{p['object']['source_bytes']:,} B.",
        "",
        "The C loop per horizon (same instances):",
        "",
        "| N | median | p99 | max |",
        "|---|---|---|---|",
    ]
    for N, s in p["per_horizon_c_loop"].items():
        lines.append(f"| {N} | {s['median_us']:.2f} µs | {s['p99_us']:.2f} µs | {s['max_us']:.1f} µs |")
    lines += [
        "",
        f"## npc-drive, N = {d['horizon']} ({d['instances']:,} closed-loop instances of the exact "
        "N = 5 loop)",
        "",
        "| per decision | median | p99 | max | samples |",
        "|---|---|---|---|---|",
        _row("generated C, in a C loop", d["c_loop"]),
        _row("`exact` through `MPC.solve`", d["exact_mpc_solve"]),
        "",
        f"Median ratio exact / C {d['ratio_exact_to_c_loop']:.0f}×. Same optimal cost as exact: "
        f"{d['agreement_with_exact']['same_optimal_cost']:.2%}; same sequence: "
        f"{d['agreement_with_exact']['same_sequence']:.2%}; statuses {d['status_counts']}. Object file: "
        f"{_size(d['object'])}.",
        "",
        "## pmsm-drive, `--time-varying`: the model an argument of each solve",
        "",
        "Each instance with a random rotor angle: its stages' `Bd(θ + j ω τ)` passed to `mpcq_solve_moving`, "
        "which computes the stages' LQ cost-to-go in the call.",
        "",
        "| N | C loop median | p99 | max | `MPC.solve(..., Bd=)` median | same cost / sequence as exact | "
        "p99 target |",
        "|---|---|---|---|---|---|---|",
    ]
    for N, t in report.get("pmsm_drive_time_varying", {}).items():
        same = t["agreement_with_exact"]
        lines.append(
            f"| {N} | {t['c_loop']['median_us']:.2f} µs | {t['c_loop']['p99_us']:.2f} µs | "
            f"{t['c_loop']['max_us']:.1f} µs | {t['exact_mpc_solve']['median_us']:.1f} µs | "
            f"{same['same_optimal_cost']:.2%} / {same['same_sequence']:.2%} "
            f"| <= {t['p99_target_us']:g} µs: {'met' if t['met'] else 'not met'} |"
        )
    lines += [
        "",
        f"Targets (generated C median <= 1 µs at paper N = 3; npc-drive N = 5 p99 <= 25 µs): "
        f"{'met' if report['targets']['met'] else 'not met'}; `MPC.solve` median <= 10 µs at paper N = 3: "
        f"{'met' if report['targets'].get('mpc_solve_met') else 'not met'}; compiled surrogate <= 5 µs: "
        f"{'met' if report['targets'].get('surrogate_met') else 'not met'}. Timings are from a shared, "
        "noisy machine; the max is dominated by preemption.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
