"""Models that move (docs/design.md §7): solves with their own model, small general problems, the
built-in pmsm-drive, and gym-electric-motor's finite-set environments driven by mpcq.

    python benchmarks/models_that_move.py          # the recorded run (about 15 minutes)
    python benchmarks/models_that_move.py --quick  # a smoke run

1. Solve cost of a model passed to ``MPC.solve`` against the fixed scenario, in one run on the same
   instances: ``pmsm-drive`` and ``npc-drive`` at N = 3 (states and previous patterns from their own
   closed loops; the moving ``Bd`` per stage from a random rotor angle, resp. the drive's ``Bd``
   scaled by a random 10 %), and, as the old way, rebuilding the scenario and MPC for each model.
2. Small general problems against the paper's: ``MPC.solve`` medians of ``paper`` N = 3, the
   gym-electric-motor DC current loop (``Finite-CC-PermExDc-v0``'s model, one state, levels
   {-1, 0, 1}) at N = 3 and ``pmsm-drive`` N = 3 with its turning ``Bd``, measured interleaved.
3. ``pmsm-drive``'s exact closed loop at N = 1, 2, 3, 5, 10 (one settling electrical period, two
   measured at 2000 rpm): THD, switching frequency, RMS current error, solve times, statuses.
4. gym-electric-motor: ``Finite-CC-PMSM-v0`` at a constant 50 Hz electrical speed and constant
   references (i_d = 0, i_q = 120 A), its switching weight λ = 0 (pure tracking, as the baseline
   optimises) and λ = 30; the default ``Finite-CC-PMSM-v0`` (Wiener-process references); and
   ``Finite-CC-PermExDc-v0``. Controllers: gym-electric-motor's own one-step enumeration
   (:class:`~mpcq.evaluate.gem.GemOneStep`) and mpcq's exact MPC at N = 1, 2, 3, 5, 10, each for
   4500 steps from ``reset(seed=0)``, measured after 500: RMS current error, THD (the steady runs),
   switching frequency per device, solve time per step, all solves optimal, limit violations (N = 10
   not on the default references, whose steps leave it transients of seconds per solve).

Writes ``benchmarks/results/models_that_move.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.bench.timing import time_each  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.core.scenario import Scenario  # noqa: E402
from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model  # noqa: E402
from mpcq.evaluate.drives import simulate_drive, simulate_pmsm_drive  # noqa: E402
from mpcq.evaluate.gem import GemMPC, GemOneStep, gem_plant, make_env, run_gem  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-models-that-move/1"
STEADY = {"speed": 2 * np.pi * 50 / 3, "reference": (0.0, 0.3)}


def _rebuilt(sc: Scenario, Bd: np.ndarray) -> Scenario:
    data = {k: v for k, v in sc.to_dict().items() if k not in ("A", "B", "Ad", "Bd")}
    return Scenario.from_matrices(**data, Ad=sc.Ad, Bd=Bd)


def moving_cost(count: int, quick: bool) -> dict:
    """Section 1: fixed scenario vs its model passed to the solve vs the scenario rebuilt."""
    rng = np.random.default_rng(0)
    N = 3
    out = {}
    # pmsm-drive: closed-loop states, each with a random rotor angle's stages
    loop = simulate_pmsm_drive(N, periods=1, settle_periods=0)
    pick = rng.integers(0, len(loop.U), size=count)
    step = PMSM.omega * PMSM.tau
    cases = {
        "pmsm-drive": (
            mpcq.load_scenario("pmsm-drive"),
            loop.X[pick],
            np.vstack([np.zeros((1, 3)), loop.U[:-1]])[pick].astype(np.int64),
            np.tile([PMSM.i_d_ref, PMSM.i_q_ref], (N + 1, 1)),
            [pmsm_model(PMSM, rng.uniform(0, 2 * np.pi) + step * np.arange(N)) for _ in pick],
        )
    }
    drive = simulate_drive(N, periods=1, settle_periods=0)
    pick = rng.integers(0, len(drive.U), size=count)
    sc = mpcq.load_scenario("npc-drive")
    cases["npc-drive"] = (
        sc,
        drive.X[pick],
        np.vstack([np.zeros((1, 3)), drive.U[:-1]])[pick].astype(np.int64),
        np.zeros((N + 1, 2)),
        [sc.Bd * (1 + 0.1 * rng.normal(size=(N, *sc.Bd.shape))) for _ in pick],
    )
    for name, case in cases.items():
        out[name] = _moving_case(*case, quick)
        print(name, {k: v for k, v in out[name].items() if k.endswith("fixed")}, flush=True)
    return out


def _moving_case(sc: Scenario, X, prevs, ref, models, quick: bool) -> dict:
    """One scenario of section 1: the same instances solved fixed, with a held and a per-stage
    ``Bd``, and (fewer) with the scenario rebuilt for the held model."""
    N = len(ref) - 1
    mpc = mpcq.MPC(sc, N)

    def solve(i, Bd=None):
        return mpc.solve(X[i], reference=ref, u_prev=prevs[i], Bd=Bd)

    def rebuilt(i):
        return mpcq.MPC(_rebuilt(sc, models[i][0]), N).solve(X[i], reference=ref, u_prev=prevs[i])

    fixed, sols_fixed = time_each(solve, len(X), warmup=2)
    held, _ = time_each(lambda i: solve(i, models[i][0]), len(X), warmup=2)
    staged, sols = time_each(lambda i: solve(i, models[i]), len(X), warmup=2)
    # the old way, a scenario and MPC per model (a scenario holds one model); fewer instances
    few = min(len(X), 40 if quick else 300)
    rebuild, rebuilt_sols = time_each(rebuilt, few, warmup=1)
    held_sols = [solve(i, models[i][0]) for i in range(few)]
    same = all(
        np.array_equal(a.u, b.u) and abs(a.cost - b.cost) <= 1e-9 * (1 + abs(b.cost))
        for a, b in zip(held_sols, rebuilt_sols, strict=True)
    )
    return {
        "instances": len(X),
        "fixed": fixed.summary(),
        "held_model": held.summary(),
        "per_stage_model": staged.summary(),
        "rebuilt_scenario": rebuild.summary(),
        "per_stage_to_fixed": staged.median_us / fixed.median_us,
        "held_to_fixed": held.median_us / fixed.median_us,
        "rebuilt_to_fixed": rebuild.median_us / fixed.median_us,
        "held_equals_rebuilt": bool(same),
        "all_optimal": bool(all(s.optimal for s in sols + sols_fixed)),
    }


def small_general(count: int) -> dict:
    """Section 2: paper N = 3, the DC current loop N = 3, pmsm-drive N = 3 (turning Bd), interleaved."""
    rng = np.random.default_rng(1)
    N = 3
    paper = mpcq.MPC("paper", N)
    sc = paper.scenario
    Xr = rng.uniform(-1, 1, size=(count, 2))
    Xq = Xr + rng.uniform(-sc.h, sc.h, size=(count, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dc_plant = gem_plant(make_env("Finite-CC-PermExDc-v0"))
    dc = mpcq.MPC(dc_plant.scenario, N)
    dc_x = rng.uniform(0, 200, size=(count, 1))
    dc_ref = [np.full((N + 1, 1), r) for r in rng.uniform(0, 200, size=count)]
    dc_prev = rng.integers(-1, 2, size=(count, 1))
    # the back EMF's affine term at a random speed, as the adapter builds it from a measured state
    dc_w = []
    for omega in rng.uniform(0, 300, size=count):
        state = np.zeros(len(dc_plant.limits))
        state[dc_plant.omega_index] = omega / dc_plant.limits[dc_plant.omega_index]
        dc_w.append(dc_plant.stages(state, N)["w"])
    pmsm = mpcq.MPC("pmsm-drive", N)
    step = PMSM.omega * PMSM.tau
    pm_x = np.array([PMSM.i_d_ref, PMSM.i_q_ref]) + rng.normal(scale=3.0, size=(count, 2))
    pm_prev = rng.integers(0, 2, size=(count, 3))
    pm_bd = [pmsm_model(PMSM, rng.uniform(0, 2 * np.pi) + step * np.arange(N)) for _ in range(count)]
    pm_ref = np.tile([PMSM.i_d_ref, PMSM.i_q_ref], (N + 1, 1))
    calls = {
        "paper N=3": lambda i: paper.solve(Xq[i], Xr[i]),
        "gem DC current loop N=3": lambda i: dc.solve(
            dc_x[i], reference=dc_ref[i], u_prev=dc_prev[i], w=dc_w[i]
        ),
        "pmsm-drive N=3 (turning Bd)": lambda i: pmsm.solve(
            pm_x[i], reference=pm_ref, u_prev=pm_prev[i], Bd=pm_bd[i]
        ),
    }
    samples: dict[str, list] = {name: [] for name in calls}
    for call in calls.values():
        for _ in range(20):
            call(0)
    # interleaved rounds: the three see the same machine load
    for start in range(0, count, 250):
        for name, call in calls.items():
            timing, _ = time_each(lambda i, s=start, c=call: c(s + i), min(250, count - start))
            samples[name].append(timing.seconds)
    out = {}
    base = None
    for name, parts in samples.items():
        seconds = np.concatenate(parts)
        median = float(np.median(seconds) * 1e6)
        base = median if base is None else base
        out[name] = {
            "median_us": median,
            "p99_us": float(np.percentile(seconds, 99) * 1e6),
            "to_paper": median / base,
        }
    print(out, flush=True)
    return out


def pmsm_loops(quick: bool) -> dict:
    """Section 3: the built-in drive's exact closed loop."""
    out = {}
    for N in (1, 3) if quick else (1, 2, 3, 5, 10):
        start = time.perf_counter()
        result = simulate_pmsm_drive(N, periods=1 if quick else 2, settle_periods=1)
        out[str(N)] = result.summary() | {"wall_s": time.perf_counter() - start}
        print("pmsm-drive", N, out[str(N)]["thd_percent"], flush=True)
    return out


def gem_table(quick: bool) -> dict:
    """Section 4: the gym-electric-motor table."""
    steps = 1200 if quick else 4500
    settle = 200 if quick else 500
    horizons = (1, 3) if quick else (1, 2, 3, 5, 10)
    setups = {
        "Finite-CC-PMSM-v0 steady, λ=0": ("Finite-CC-PMSM-v0", STEADY, 0.0),
        "Finite-CC-PMSM-v0 steady, λ=30": ("Finite-CC-PMSM-v0", STEADY, 30.0),
        "Finite-CC-PMSM-v0 (default references), λ=0": ("Finite-CC-PMSM-v0", {}, 0.0),
        "Finite-CC-PermExDc-v0, λ=0": ("Finite-CC-PermExDc-v0", {}, 0.0),
    }
    out = {}
    runs = {}
    for label, (env_id, options, weight) in setups.items():
        out[label] = {}
        # a reference step (the default references move as a Wiener process) leaves the N = 10 search
        # a transient whose solves take seconds each; N = 10 is measured on the steady runs
        chosen = horizons if "default" not in label else tuple(N for N in horizons if N < 10)
        for controller in ("one-step", *chosen):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = make_env(env_id, **options)
                plant = gem_plant(env, switching_weight=weight)
                ctrl = GemOneStep(env, plant) if controller == "one-step" else GemMPC(plant, controller)
                start = time.perf_counter()
                run = run_gem(env, ctrl, steps, seed=0, settle_steps=settle)
            out[label][str(controller)] = run.summary() | {"wall_s": time.perf_counter() - start}
            runs[(label, str(controller))] = run
            s = out[label][str(controller)]
            print(label, controller, round(s["rms_current_error_A"], 3), s["thd_percent"], flush=True)
    return out, runs


def plot(runs: dict, table: dict, path: Path) -> Path:
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    label = "Finite-CC-PMSM-v0 steady, λ=0"
    for controller, style in (("one-step", ":"), ("3", "-")):
        run = runs.get((label, controller))
        if run is None:
            continue
        spp = min(run.steps_per_period or 2000, run.steps)
        t = np.arange(spp) * run.tau * 1e3
        name = "one-step enumeration" if controller == "one-step" else "mpcq exact N = 3"
        ax.plot(t, run.phase_currents[-spp:, 0], style, lw=0.9, label=f"i_a, {name}")
    ax.set_xlabel("time in the last electrical period (ms)")
    ax.set_ylabel("phase current (A)")
    ax.set_title(f"gym-electric-motor {label}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    for name, marker in ((label, "o"), ("Finite-CC-PMSM-v0 steady, λ=30", "s")):
        rows = table[name]
        Ns = [k for k in rows if k != "one-step"]
        freq = [rows[k]["switching_frequency_hz"] / 1e3 for k in Ns]
        rms = [rows[k]["rms_current_error_A"] for k in Ns]
        bx.plot(freq, rms, marker=marker, label=f"mpcq exact N = {', '.join(Ns)} ({name.split(', ')[1]})")
    one = table[label]["one-step"]
    bx.plot([one["switching_frequency_hz"] / 1e3], [one["rms_current_error_A"]], "kx", ms=9,
            label="gym-electric-motor one-step enumeration")  # fmt: skip
    bx.set_xlabel("switching frequency per device (kHz)")
    bx.set_ylabel("RMS dq current error (A)")
    bx.legend(fontsize=7)
    bx.grid(alpha=0.3)
    return save_figure(fig, path)


def render(report: dict) -> str:
    lines = [
        "# Models that move",
        "",
        f"Command: `{report['command']}` · {report['created']}",
        f"Machine: {report['machine']['cpu']}, {report['machine']['cores']} cores, Python "
        f"{report['machine']['python']}, one thread.",
        "",
        "## 1. A model passed to the solve against the fixed scenario (N = 3, same instances)",
        "",
        "| scenario | fixed | held Bd | Bd per stage (ratio) | rebuilt scenario + MPC (ratio) "
        "| held = rebuilt |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in report["moving_cost"].items():
        lines.append(
            f"| {name} | {r['fixed']['median_us']:.1f} µs | {r['held_model']['median_us']:.1f} µs | "
            f"{r['per_stage_model']['median_us']:.1f} µs ({r['per_stage_to_fixed']:.2f}×) | "
            f"{r['rebuilt_scenario']['median_us']:.0f} µs ({r['rebuilt_to_fixed']:.0f}×) | "
            f"{'yes' if r['held_equals_rebuilt'] else 'NO'} |"
        )
    lines += [
        "",
        "Medians of `MPC.solve` over the instances; p99 in the JSON.",
        "",
        "## 2. Small general problems against the paper's (interleaved, one run)",
        "",
        "| problem | median | p99 | to paper N = 3 |",
        "|---|---|---|---|",
    ]
    for name, r in report["small_general"].items():
        lines.append(f"| {name} | {r['median_us']:.1f} µs | {r['p99_us']:.1f} µs | {r['to_paper']:.2f}× |")
    lines += [
        "",
        "## 3. pmsm-drive, exact closed loop (2000 rpm, i_q* = 120 A; one settling period, two measured)",
        "",
        "| N | THD | switching / device | RMS current error | solve median | p99 | statuses |",
        "|---|---|---|---|---|---|---|",
    ]
    for N, s in report["pmsm_drive"].items():
        statuses = ", ".join(f"{k}: {v}" for k, v in s["statuses"].items())
        lines.append(
            f"| {N} | {s['thd_percent']:.2f} % | {s['switching_frequency_hz']:.0f} Hz | "
            f"{s['rms_current_error']:.2f} A | "
            f"{s['solve_time_median_s'] * 1e6:.0f} µs | {s['solve_time_p99_s'] * 1e6:.0f} µs | {statuses} |"
        )
    lines += [
        "",
        "## 4. gym-electric-motor: mpcq's exact MPC against its own one-step enumeration",
        "",
        f"{report['gem_steps']} steps from `reset(seed=0)`, figures after {report['gem_settle']}; solve time "
        "per step = the solver alone (`Solution.solve_time`; the one-step enumeration: its search), "
        "decision = reading the model from the environment's state and `MPC.solve`; 'optimal' = every "
        "solve proven.",
        "",
    ]
    for label, rows in report["gem"].items():
        lines += [
            f"### {label}",
            "",
            "| controller | RMS current error | THD | switching / device | solve median | p99 "
            "| decision median | optimal | limit violated |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for controller, s in rows.items():
            name = f"mpcq exact N = {controller}"
            if controller == "one-step":
                name = "one-step enumeration (GEM's model)"
            thd = "–" if s["thd_percent"] is None else f"{s['thd_percent']:.2f} %"
            lines.append(
                f"| {name} | {s['rms_current_error_A']:.3f} A | {thd} | "
                f"{s['switching_frequency_hz']:.0f} Hz | "
                f"{s['solve_time_median_s'] * 1e6:.0f} µs | {s['solve_time_p99_s'] * 1e6:.0f} µs | "
                f"{s['decision_time_median_s'] * 1e6:.0f} µs | "
                f"{'all' if s['all_optimal'] else '–'} | {'yes' if s['limit_violated'] else 'no'} |"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    count = 200 if args.quick else 2000
    report = {
        **provenance(SCHEMA, "models_that_move.py"),
        "moving_cost": moving_cost(count, args.quick),
        "small_general": small_general(count),
        "pmsm_drive": pmsm_loops(args.quick),
    }
    table, runs = gem_table(args.quick)
    report |= {"gem": table, "gem_steps": 1200 if args.quick else 4500}
    report["gem_settle"] = 200 if args.quick else 500
    publish(report, args.out, "models_that_move", render, lambda _, path: plot(runs, table, path))


if __name__ == "__main__":
    main()
