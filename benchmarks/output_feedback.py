"""Output feedback (docs/design.md §9): observers behind the quantised controller, measured.

    python benchmarks/output_feedback.py          # the recorded run (about 5 minutes)
    python benchmarks/output_feedback.py --quick  # a smoke run

1. The Kalman gain against the Riccati equation: the prior covariance's fixed-point residual, the
   gain against ``P⁻ Cmᵀ (Cm P⁻ Cmᵀ + V)⁻¹`` and against python-control's ``dlqe``, on ``chain3``
   (one output), ``overcomplete-m32`` (two outputs of four states) and ``npc-drive`` (currents and
   reference measured, the rotor flux estimated).
2. The estimate error over a long run (``chain3``, random patterns, 20 000 steps after 200):
   its mean square against the trace of the steady posterior covariance.
3. The certainty-equivalent loop (``chain3``, n = 3, m = 6, measured through its first state,
   σ_v = 0.02, σ_w = 0.01, N = 3): Σ‖e‖² over 16 unit-sphere starts × 70 steps against the
   full-state MPC's under the same process noise, the observer started at the true start and at 0.
4. Offset-free tracking (``pmsm-drive``, N = 3, its turning ``Bd``): a constant disturbance
   ``w = (−1.5, +1.0)`` A per step on the plant only, both currents measured (σ_v = 0.5 A): the mean
   dq error over the last electrical period without and with a disturbance model, beside the
   full-state loop on the undisturbed plant (whose finite-set ripple has a mean of its own).
5. The overcomplete case the paper names: ``overcomplete-m32`` (n = 4, m = 32) measured through
   p_m = 2 outputs (one position per oscillator), σ_w = 0.005, the measurement noise growing from
   σ_v = 0.002 to 0.1: the observer-based quantised loop's Σ‖e‖² (8 starts × 70 steps) against the
   full-state MPC's, and the RMS estimate error (a figure).
6. Learning with estimates (``chain3``, σ_v = 0.02 and 0.05): 10 000 rows from ``generate`` with
   ``measure`` (labels the MPC's at the true state), a surrogate (``train_surrogate`` defaults)
   trained on the true state and one on the estimates, training seeds 0 and 1; each closed loop from
   the Kalman filter's estimates against the full-state MPC and the certainty-equivalent MPC.
7. Speed: ``Observer.correct`` + ``Observer.predict`` in Python (one compiled call each) and the
   generated C's ``mpcq_correct`` + ``mpcq_predict`` (``mpcq codegen --observer kalman``) timed
   per step in a C loop, on 20 000 steps of a recorded noisy run, the C estimates checked against
   Python's.

Writes ``benchmarks/results/output_feedback.{json,md,png}`` and ``output_feedback_estimates.png``.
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

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.bench.timing import Timing, time_each  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.core.scenario import Scenario  # noqa: E402
from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model  # noqa: E402
from mpcq.deploy.codegen import STRICT_FLAGS, CSolver, compile_shared, generate_c  # noqa: E402
from mpcq.evaluate.output_feedback import output_feedback_report  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402
from mpcq.loop.observer import Observer, covariance  # noqa: E402
from mpcq.loop.protocol import start_points  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-output-feedback-bench/1"

CHAIN_CM = [[1.0, 0.0, 0.0]]
SIGMA_V, SIGMA_W = 0.02, 0.01
OVER_CM = [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
NPC_CM = np.vstack([np.eye(6)[:2], np.eye(6)[4:]])  # stator currents and the reference oscillator


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def gains() -> dict:
    """Section 1."""
    cases = {
        "chain3": (CHAIN_CM, SIGMA_W**2, SIGMA_V**2),
        "overcomplete-m32": (OVER_CM, 1e-4, 4e-4),
        "npc-drive": (NPC_CM, [1e-6] * 4 + [1e-12] * 2, [1e-4, 1e-4, 1e-10, 1e-10]),
    }
    out = {}
    for name, (Cm, W, V) in cases.items():
        sc = mpcq.load_scenario(name)
        obs = Observer.kalman(sc, Cm, W, V)
        A, C = sc.Ad, obs.Cm
        Wm, Vm = covariance(W, sc.n, "W"), covariance(V, len(C), "V")
        P = obs.covariance
        S = C @ P @ C.T + Vm
        posterior = P - P @ C.T @ np.linalg.solve(S, C @ P)
        row = {
            "measured": len(C),
            "states": sc.n,
            "riccati_residual": _rel(A @ posterior @ A.T + Wm, P),
            "gain_vs_formula": _rel(obs.gain, P @ C.T @ np.linalg.inv(S)),
        }
        try:
            import control

            L, P_control, _ = control.dlqe(A, np.eye(sc.n), C, Wm, Vm)
            row["covariance_vs_dlqe"] = _rel(P, np.asarray(P_control))
            row["gain_vs_dlqe"] = _rel(A @ obs.gain, np.asarray(L))  # dlqe's predictor form
        except ImportError:
            row["covariance_vs_dlqe"] = row["gain_vs_dlqe"] = None
        out[name] = row
        print("gain", name, row, flush=True)
    return out


def estimate_error(steps: int) -> dict:
    """Section 2."""
    sc = mpcq.load_scenario("chain3")
    W, V = SIGMA_W**2, SIGMA_V**2
    obs = Observer.kalman(sc, CHAIN_CM, W, V)
    Cm, P = obs.Cm, obs.covariance
    posterior = P - P @ Cm.T @ np.linalg.solve(Cm @ P @ Cm.T + V, Cm @ P)
    rng = np.random.default_rng(0)
    x, errors = np.zeros(sc.n), []
    for k in range(steps + 200):
        x_hat = obs.correct(Cm @ x + SIGMA_V * rng.standard_normal(1))
        if k >= 200:
            errors.append(x - x_hat)
        u = rng.integers(-1, 2, size=sc.m).astype(np.int8)
        obs.predict(u)
        x = sc.Ad @ x + sc.Bd @ u + SIGMA_W * rng.standard_normal(sc.n)
    measured = float(np.mean(np.sum(np.array(errors) ** 2, axis=1)))
    trace = float(np.trace(posterior))
    return {
        "steps": steps,
        "mean_square_error": measured,
        "posterior_trace": trace,
        "ratio": measured / trace,
    }


def certainty_equivalent(points: int, figure: Path) -> dict:
    """Section 3 (and the estimates figure)."""
    sc = mpcq.load_scenario("chain3")
    mpc = mpcq.MPC(sc, 3)
    obs = Observer.kalman(sc, CHAIN_CM, SIGMA_W**2, SIGMA_V**2)
    out = {}
    for known in (True, False):
        report = output_feedback_report(
            sc, mpc, obs, points=points, steps=70, measurement_noise=SIGMA_V**2,
            process_noise=SIGMA_W**2, known_start=known,
        )  # fmt: skip
        s = report.summary()
        out["known start" if known else "from 0"] = {
            key: s[key] for key in ("starts", "steps", "cost_output_feedback", "cost_full_state", "ratio")
        } | {"rms_estimate_error": s["rms_estimate_error"]}
        if known:
            report.plot(figure)
        print("certainty equivalent", known, round(s["ratio"], 3), flush=True)
    return out


def offset_free(steps: int) -> dict:
    """Section 4."""
    nominal = mpcq.load_scenario("pmsm-drive")
    disturbance = np.array([-1.5, 1.0])
    plant = Scenario.from_matrices(**{**nominal.to_dict(), "w": disturbance.tolist()})
    N, period = 3, PMSM.steps_per_period
    bridge = pmsm_model(PMSM, PMSM.omega * PMSM.tau * np.arange(steps + N + 1))
    target = np.array([PMSM.i_d_ref, PMSM.i_q_ref])
    common = dict(reference=np.tile(target, (steps + N, 1)), model=lambda k: (None, bridge[k], None))
    mpc = mpcq.MPC(nominal, N)
    V = 0.5**2

    def summary(run: mpcq.Trajectory, observer: Observer | None) -> dict:
        err = run.x_qs[-period:] - target
        mean = err.mean(axis=0)
        return {
            "mean_error_A": mean.tolist(),
            "mean_error_norm_A": float(np.linalg.norm(mean)),
            "rms_error_A": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
            "d_hat": None if observer is None or observer.d_hat is None else observer.d_hat.tolist(),
        }

    out = {
        "undisturbed plant, full state": summary(mpcq.simulate(nominal, mpc, target, steps, **common), None)
    }
    out["disturbed plant, full state"] = summary(mpcq.simulate(plant, mpc, target, steps, **common), None)
    for label, model in (("no disturbance model", None), ("disturbance model", "state")):
        obs = Observer.kalman(nominal, np.eye(2), 0.1, V, x0=target, disturbance=model,
                              disturbance_noise=1e-3 if model else None)  # fmt: skip
        run = mpcq.simulate(plant, mpc, target, steps, observer=obs, measurement_noise=V, seed=1, **common)
        out[f"disturbed plant, observer, {label}"] = summary(run, obs)
        print(
            "offset-free", label, out[f"disturbed plant, observer, {label}"]["mean_error_norm_A"], flush=True
        )
    return {
        "disturbance_A_per_step": disturbance.tolist(),
        "steps": steps,
        "measured_period": period,
        "runs": out,
    }


def overcomplete_sweep(points: int, sigmas: list[float]) -> dict:
    """Section 5."""
    sc = mpcq.load_scenario("overcomplete-m32")
    mpc = mpcq.MPC(sc, 3)
    W = 0.005**2
    starts = start_points(points, sc.n, 0)
    full = [mpcq.simulate(sc, mpc, x0, 70, seed=i, process_noise=W) for i, x0 in enumerate(starts)]
    full_cost = sum(run.tracking_cost for run in full)
    quiet = sum(mpcq.simulate(sc, mpc, x0, 70).tracking_cost for x0 in starts)
    rows = []
    for sigma in sigmas:
        obs = Observer.kalman(sc, OVER_CM, W, sigma**2)
        runs = [
            mpcq.simulate(
                sc,
                mpc,
                x0,
                70,
                seed=i,
                process_noise=W,
                observer=obs.with_prior(x0),
                measurement_noise=sigma**2,
            )  # fmt: skip
            for i, x0 in enumerate(starts)
        ]
        cost = sum(run.tracking_cost for run in runs)
        rms = float(np.sqrt(np.mean([np.mean(np.sum(r.estimate_errors**2, axis=1)) for r in runs])))
        rows.append(
            {
                "sigma_v": sigma,
                "cost_output_feedback": cost,
                "ratio": cost / full_cost,
                "rms_estimate_error": rms,
            }
        )
        print("overcomplete", sigma, round(cost / full_cost, 3), flush=True)
    return {
        "measured": len(OVER_CM),
        "states": sc.n,
        "channels": sc.m,
        "sigma_w": 0.005,
        "starts": points,
        "steps": 70,
        "cost_full_state": full_cost,
        "cost_noise_free": quiet,
        "rows": rows,
    }


def _loop_cost(sc: Scenario, policy, starts: np.ndarray, observer: Observer, V: float, W: float) -> float:
    """Σ‖e‖² of ``policy`` from the observer's estimates (from each true start), start i with seed i."""
    total = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # out-of-support notes: counted in the policy
        for i, x0 in enumerate(starts):
            run = mpcq.simulate(
                sc,
                policy,
                x0,
                70,
                seed=i,
                process_noise=W,
                observer=observer.with_prior(x0),
                measurement_noise=V,
            )
            total += run.tracking_cost
    return total


def learning(rows: int, seeds: list[int], sigmas: list[float], points: int, quick: bool) -> dict:
    """Section 6."""
    sc = mpcq.load_scenario("chain3")
    mpc = mpcq.MPC(sc, 3)
    W = SIGMA_W**2
    starts = start_points(points, sc.n, 0)
    full = sum(
        mpcq.simulate(sc, mpc, x0, 70, seed=i, process_noise=W).tracking_cost for i, x0 in enumerate(starts)
    )
    out = {"rows": rows, "seeds": seeds, "starts": points, "steps": 70, "cost_full_state": full, "noise": {}}
    extra = dict(epochs=10) if quick else {}
    with tempfile.TemporaryDirectory() as tmp:
        for sigma in sigmas:
            data = Path(tmp) / f"chain3-{sigma}.parquet"
            start = time.perf_counter()
            measured = dict(measure=CHAIN_CM, measurement_noise=sigma**2, process_noise=W)
            ds.generate(ds.GenerationConfig(n=rows, scenario="chain3", **measured), data, workers=1)
            generated = time.perf_counter() - start
            obs = Observer.kalman(sc, CHAIN_CM, W, sigma**2)
            entry = {
                "generation_s": generated,
                "certainty_equivalent_mpc": _loop_cost(sc, mpc, starts, obs, sigma**2, W) / full,
            }
            for state in ("true", "estimate"):
                ratios = []
                for seed in seeds:
                    policy, _ = train_surrogate(data, TrainConfig(seed=seed, state=state, **extra))
                    ratios.append(_loop_cost(sc, policy, starts, obs, sigma**2, W) / full)
                    print("learning", sigma, state, seed, round(ratios[-1], 3), flush=True)
                entry[state] = {
                    "ratios": ratios,
                    "median": float(np.median(ratios)),
                    "worst": float(max(ratios)),
                }
            out["noise"][str(sigma)] = entry
    return out


def speed(steps: int) -> dict:
    """Section 7."""
    sc = mpcq.load_scenario("chain3")
    obs = Observer.kalman(sc, CHAIN_CM, SIGMA_W**2, SIGMA_V**2)
    mpc = mpcq.MPC(sc, 3)
    run = mpcq.simulate(sc, mpc, [0.6, -0.3, 0.2], 200, observer=obs, measurement_noise=SIGMA_V**2,
                        process_noise=SIGMA_W**2, seed=3)  # fmt: skip
    rng = np.random.default_rng(1)
    reps = -(-steps // len(run.patterns))
    X = np.tile(run.x_qs[:-1], (reps, 1))[:steps]
    U = np.ascontiguousarray(np.tile(run.patterns, (reps, 1))[:steps])
    Y = X @ obs.Cm.T + SIGMA_V * rng.standard_normal((steps, 1))
    obs.reset(np.zeros(sc.n))
    # each step's measurement and pattern are arrays of their own, as a sensor and the solve hand
    # them over; the harness's own cost (a call that does nothing) is timed alongside
    ys, us = list(Y), list(U)

    def pair(k: int) -> np.ndarray:
        x_hat = obs.correct(ys[k])
        obs.predict(us[k])
        return x_hat

    def update(k: int) -> np.ndarray:  # the same step as one call: predict the last, correct the new
        return obs.update(us[k - 1], ys[k]) if k else obs.correct(ys[0])

    obs.correct(Y[0]), obs.predict(U[0]), obs.update(U[0], Y[0])  # compile
    obs.reset(np.zeros(sc.n))
    python, python_estimates = time_each(pair, steps)
    obs.reset(np.zeros(sc.n))
    combined, combined_estimates = time_each(update, steps)
    harness, _ = time_each(lambda k: None, steps)
    with tempfile.TemporaryDirectory() as tmp:
        generate_c(sc, 3, Path(tmp) / "solver", observer=obs)
        cs = CSolver(compile_shared(Path(tmp) / "solver", flags=STRICT_FLAGS), sc)
        cs.observe_batch(np.zeros(sc.n), Y, U)  # warm
        estimates, ns = cs.observe_batch(np.zeros(sc.n), Y, U, timed=True)
        start = time.perf_counter_ns()
        cs.observe_batch(np.zeros(sc.n), Y, U)
        loop_mean_ns = (time.perf_counter_ns() - start) / steps
    return {
        "steps": steps,
        "python_us": python.summary(),
        "update_us": combined.summary(),
        "update_vs_pair_max_abs": float(
            np.max(np.abs(np.array(combined_estimates) - np.array(python_estimates)))
        ),
        "harness_us": harness.summary(),
        "c_us": Timing(ns / 1e9).summary(),
        "c_loop_mean_us": loop_mean_ns / 1e3,
        "c_vs_python_max_abs": float(np.max(np.abs(estimates - np.array(python_estimates)))),
    }


def plot(report: dict, path: Path) -> Path:
    plt = pyplot()
    sweep = report["overcomplete"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    sig = [r["sigma_v"] for r in sweep["rows"]]
    ax.semilogx(sig, [r["ratio"] for r in sweep["rows"]], "o-", label="observer-based / full-state MPC")
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel("measurement noise σ_v")
    ax.set_ylabel("Σ‖e‖² ratio")
    ax.set_title(
        f"overcomplete-m32 through {sweep['measured']} of {sweep['states']} states, σ_w = 0.005", fontsize=9
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    bx.loglog(sig, [r["rms_estimate_error"] for r in sweep["rows"]], "s-", color="C1")
    bx.set_xlabel("measurement noise σ_v")
    bx.set_ylabel("RMS ‖x − x̂‖")
    bx.set_title("estimate error", fontsize=9)
    bx.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


def _fmt(value: float | None, spec: str = ".3g") -> str:
    return "–" if value is None else format(value, spec)


def render(report: dict) -> str:
    m = report["machine"]
    lines = [
        "# Output feedback (docs/design.md §9)",
        "",
        f"`{report['command']}`, {report['created']}; {m['cpu']}, {m['cores']} cores, Python {m['python']}.",
        "",
        "## 1. Kalman gain against the Riccati equation",
        "",
        "| scenario | measured / states | DARE residual | gain vs P Cᵀ(C P Cᵀ+V)⁻¹ | P vs dlqe "
        "| gain vs dlqe |",
        "|---|---|---|---|---|---|",
    ]
    for name, g in report["gains"].items():
        lines.append(
            f"| {name} | {g['measured']} / {g['states']} | {_fmt(g['riccati_residual'])} | "
            f"{_fmt(g['gain_vs_formula'])} | {_fmt(g['covariance_vs_dlqe'])} | {_fmt(g['gain_vs_dlqe'])} |"
        )
    e = report["estimate_error"]
    lines += [
        "",
        "Relative errors (Frobenius norm); target 1e-10.",
        "",
        "## 2. Estimate error against the steady covariance",
        "",
        f"chain3, {e['steps']} steps: mean ‖x − x̂‖² {e['mean_square_error']:.4g} against trace P⁺ "
        f"{e['posterior_trace']:.4g} (ratio {e['ratio']:.3f}; target within 10 %).",
        "",
        "## 3. Certainty-equivalent loop: chain3 (n = 3, m = 6) through one output, σ_v = 0.02, σ_w = 0.01",
        "",
        "| observer start | starts × steps | Σ‖e‖² from estimates | full state | ratio "
        "| RMS estimate error |",
        "|---|---|---|---|---|---|",
    ]
    for label, c in report["certainty_equivalent"].items():
        lines.append(
            f"| {label} | {c['starts']} × {c['steps']} | {c['cost_output_feedback']:.4g} | "
            f"{c['cost_full_state']:.4g} | {c['ratio']:.3f} | {c['rms_estimate_error']:.4f} |"
        )
    o = report["offset_free"]
    lines += [
        "",
        "Target: ≤ 1.6× the full-state MPC's. Figure: `output_feedback_estimates.png` (true and "
        "estimated states).",
        "",
        "## 4. Offset-free tracking: pmsm-drive, N = 3, plant disturbance "
        f"w = {o['disturbance_A_per_step']} A per step",
        "",
        f"Last electrical period ({o['measured_period']} steps) of {o['steps']}.",
        "",
        "| loop | mean dq error (A) | ‖mean‖ (A) | RMS error (A) | estimated d |",
        "|---|---|---|---|---|",
    ]
    for label, r in o["runs"].items():
        mean = ", ".join(f"{v:+.2f}" for v in r["mean_error_A"])
        d = "–" if r["d_hat"] is None else ", ".join(f"{v:+.2f}" for v in r["d_hat"])
        lines.append(f"| {label} | ({mean}) | {r['mean_error_norm_A']:.2f} | {r['rms_error_A']:.2f} | {d} |")
    s = report["overcomplete"]
    lines += [
        "",
        f"## 5. overcomplete-m32 (n = {s['states']}, m = {s['channels']}) through "
        f"p_m = {s['measured']} outputs",
        "",
        f"{s['starts']} starts × {s['steps']} steps, σ_w = {s['sigma_w']}: full-state Σ‖e‖² "
        f"{s['cost_full_state']:.4g} "
        f"(noise-free {s['cost_noise_free']:.4g}). Figure: `output_feedback.png`.",
        "",
        "| σ_v | Σ‖e‖² from estimates | ratio to full state | RMS estimate error |",
        "|---|---|---|---|",
    ]
    for r in s["rows"]:
        lines.append(
            f"| {r['sigma_v']:g} | {r['cost_output_feedback']:.4g} | {r['ratio']:.3f} | "
            f"{r['rms_estimate_error']:.4f} |"
        )
    lr = report["learning"]
    lines += [
        "",
        f"## 6. Learning with estimates: chain3, {lr['rows']} rows, seeds {lr['seeds']}",
        "",
        f"Closed loops from the Kalman filter's estimates, {lr['starts']} starts × {lr['steps']} steps, "
        "Σ‖e‖² as a ratio to the full-state MPC's.",
        "",
        "| σ_v | certainty-equivalent MPC | surrogate on true states (median / worst) | "
        "surrogate on estimates (median / worst) |",
        "|---|---|---|---|",
    ]
    for sigma, entry in lr["noise"].items():
        t, est = entry["true"], entry["estimate"]
        lines.append(
            f"| {sigma} | {entry['certainty_equivalent_mpc']:.3f} | {t['median']:.3f} / {t['worst']:.3f} | "
            f"{est['median']:.3f} / {est['worst']:.3f} |"
        )
    sp = report["speed"]
    py, up, c = sp["python_us"], sp["update_us"], sp["c_us"]
    lines += [
        "",
        f"## 7. Speed of correct + predict (chain3, {sp['steps']} steps)",
        "",
        "| | median | p99 | max |",
        "|---|---|---|---|",
        f"| Python `correct` + `predict` | {py['median_us']:.2f} µs | {py['p99_us']:.2f} µs | "
        f"{py['max_us']:.1f} µs |",
        f"| Python `update` (the same step in one call) | {up['median_us']:.2f} µs | {up['p99_us']:.2f} µs | "
        f"{up['max_us']:.1f} µs |",
        f"| generated C, clock per step | {c['median_us']:.3f} µs | {c['p99_us']:.3f} µs | "
        f"{c['max_us']:.2f} µs |",
        "",
        f"C loop mean without the clock: {sp['c_loop_mean_us'] * 1e3:.1f} ns per step; C estimates against "
        f"Python's: max |Δ| {sp['c_vs_python_max_abs']:.2g}; `update`'s against `correct` + `predict`: "
        f"max |Δ| {sp['update_vs_pair_max_abs']:.2g}. Targets: ≤ 2 µs in Python, ≤ 0.2 µs in C. "
        f"The Python timing includes the harness's call, {sp['harness_us']['median_us']:.2f} µs median "
        "for a call that does nothing.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    quick = args.quick
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    report = {
        **provenance(SCHEMA, "output_feedback.py"),
        "gains": gains(),
        "estimate_error": estimate_error(2000 if quick else 20_000),
        "certainty_equivalent": certainty_equivalent(
            4 if quick else 16, args.out / "output_feedback_estimates.png"
        ),
        "offset_free": offset_free(1500 if quick else 3000),
        "overcomplete": overcomplete_sweep(
            2 if quick else 8, [0.01, 0.05] if quick else [0.002, 0.005, 0.01, 0.02, 0.05, 0.1]
        ),
        "learning": learning(
            1500 if quick else 10_000,
            [0] if quick else [0, 1],
            [0.05] if quick else [0.02, 0.05],
            4 if quick else 16,
            quick,
        ),  # fmt: skip
        "speed": speed(2000 if quick else 20_000),
    }
    report["wall_s"] = time.perf_counter() - started
    publish(report, args.out, "output_feedback", render, plot)


if __name__ == "__main__":
    main()
