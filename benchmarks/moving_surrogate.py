"""A surrogate of a model that moves (docs/design.md §7): the ``pmsm-drive`` MPC learned over the
rotor angle, judged in closed loop on THD and switching frequency against the exact MPC.

    python benchmarks/moving_surrogate.py          # the recorded run
    python benchmarks/moving_surrogate.py --quick  # a smoke run

1. ``mpcq generate --scenario pmsm-drive`` (N = 3, the train split's defaults but the row count):
   every trajectory at its own rotor angle, each row with its angle and its solve's stages
   ``Bd(θ + j ω τ)`` (the ``Bd`` column); rows per second.
2. ``train_surrogate`` with its defaults: features ``[x_qs, u_prev, Bd]`` (the step's first-stage
   input matrix is the moving parameter's feature), training seeds 0, 1, 2; validation accuracy.
3. ``simulate_pmsm_drive(3, periods=2, settle_periods=1)`` with the exact MPC and with each
   surrogate: THD, switching frequency per device, RMS current error, decision times (median, p99),
   and the surrogate's THD and switching frequency as ratios to the exact MPC's (targets: within 5 %).

Writes ``benchmarks/results/moving_surrogate.{json,md,png}``.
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

import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.evaluate.drives import DriveResult, simulate_pmsm_drive  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-moving-surrogate/1"
HORIZON = 3


def _loop(result: DriveResult, wall_s: float) -> dict:
    s = result.summary()
    return {
        "thd_percent": s["thd_percent"],
        "switching_frequency_hz": s["switching_frequency_hz"],
        "rms_current_error_A": s["rms_current_error"],
        "decision_median_us": s["solve_time_median_s"] * 1e6,
        "decision_p99_us": s["solve_time_p99_s"] * 1e6,
        "statuses": s["statuses"],
        "wall_s": wall_s,
    }


def run(rows: int, seeds: list[int], periods: int, quick: bool) -> tuple[dict, dict]:
    out: dict = {"rows": rows, "horizon": HORIZON, "seeds": seeds, "periods": periods}
    results = {}
    start = time.perf_counter()
    results["exact"] = simulate_pmsm_drive(HORIZON, periods=periods, settle_periods=1)
    out["exact"] = _loop(results["exact"], time.perf_counter() - start)
    print("exact", out["exact"]["thd_percent"], out["exact"]["switching_frequency_hz"], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "pmsm-drive-N3-train.parquet"
        start = time.perf_counter()
        report = ds.generate(
            ds.GenerationConfig(n=rows, scenario="pmsm-drive", horizon=HORIZON), data, workers=1
        )
        out["generation"] = {
            "rows": report.rows,
            "seconds": report.seconds,
            "rows_per_s": report.rows / report.seconds,
        }
        out["surrogates"] = {}
        for seed in seeds:
            start = time.perf_counter()
            config = TrainConfig(seed=seed, **(dict(epochs=10) if quick else {}))
            policy, history = train_surrogate(data, config)
            trained = time.perf_counter() - start
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # out-of-support decisions: counted below
                result = simulate_pmsm_drive(HORIZON, periods=periods, settle_periods=1, policy=policy)
            entry = _loop(result, time.perf_counter() - start) | {
                "features": policy.features,
                "val_accuracy": policy.meta["metrics"]["val_accuracy"],
                "training_s": trained,
                "epochs_run": len(history.loss),
                "out_of_support": policy.out_of_support,
                "thd_ratio": result.thd_percent / out["exact"]["thd_percent"],
                "switching_ratio": result.switching_frequency_hz / out["exact"]["switching_frequency_hz"],
                "rms_ratio": result.summary()["rms_current_error"] / out["exact"]["rms_current_error_A"],
            }
            out["surrogates"][str(seed)] = entry
            results[f"surrogate, seed {seed}"] = result
            print("seed", seed, round(entry["thd_ratio"], 3), round(entry["switching_ratio"], 3), flush=True)
    return out, results


def plot(results: dict, path: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    for ax, name in zip(axes, ["exact", "surrogate, seed 0"], strict=True):
        result = results[name]
        currents, refs = result.phase_currents()
        spp = result.spec.steps_per_period
        t = np.arange(spp) * result.spec.Ts * 1e3
        for phase in range(3):
            (line,) = ax.plot(t, currents[-spp:, phase], lw=0.8, label=f"i_{'abc'[phase]}")
            ax.plot(t, refs[-spp:, phase], lw=0.8, ls="--", color=line.get_color())
        s = result.summary()
        ax.set_title(
            f"pmsm-drive N = {HORIZON}, {name}: THD {s['thd_percent']:.2f} %, "
            f"{s['switching_frequency_hz']:.0f} Hz per device",
            fontsize=9,
        )
        ax.set_xlabel("time in the last electrical period (ms)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("phase current (A); dashed: reference")
    axes[0].legend(fontsize=7)
    return save_figure(fig, path)


def render(report: dict) -> str:
    m, r = report["machine"], report["run"]
    e, g = r["exact"], r["generation"]
    lines = [
        "# A surrogate of a model that moves: pmsm-drive over the rotor angle",
        "",
        f"`{report['command']}`, {report['created']}; {m['cpu']}, {m['cores']} cores, Python {m['python']}.",
        "",
        f"Dataset: {g['rows']} rows of `pmsm-drive` at N = {r['horizon']} in {g['seconds']:.1f} s "
        f"({g['rows_per_s']:.0f} rows/s), every trajectory at its own rotor angle. Closed loops: "
        f"{r['periods']} electrical periods after one settling period at 2000 rpm.",
        "",
        "| controller | THD | switching per device | RMS current error | decision median | p99 | "
        "THD / exact | switching / exact | validation accuracy |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| exact MPC | {e['thd_percent']:.2f} % | {e['switching_frequency_hz']:.0f} Hz | "
        f"{e['rms_current_error_A']:.2f} A | {e['decision_median_us']:.0f} µs | "
        f"{e['decision_p99_us']:.0f} µs | 1 | 1 | |",
    ]
    for seed, s in r["surrogates"].items():
        lines.append(
            f"| surrogate, seed {seed} | {s['thd_percent']:.2f} % | {s['switching_frequency_hz']:.0f} Hz | "
            f"{s['rms_current_error_A']:.2f} A | {s['decision_median_us']:.0f} µs | "
            f"{s['decision_p99_us']:.0f} µs | {s['thd_ratio']:.3f} | {s['switching_ratio']:.3f} | "
            f"{s['val_accuracy']:.2%} |"
        )
    ratios = [(s["thd_ratio"], s["switching_ratio"]) for s in r["surrogates"].values()]
    within = sum(abs(a - 1) <= 0.05 and abs(b - 1) <= 0.05 for a, b in ratios)
    lines += [
        "",
        f"Features {next(iter(r['surrogates'].values()))['features']} (train_surrogate's defaults); "
        f"{within} of {len(ratios)} seeds within 5 % of the exact MPC's THD and switching frequency "
        "(the target). Figure: `moving_surrogate.png`.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    quick = args.quick
    started = time.perf_counter()
    result, results = run(2000 if quick else 20_000, [0] if quick else [0, 1, 2], 1 if quick else 2, quick)
    report = {
        **provenance(SCHEMA, "moving_surrogate.py"),
        "run": result,
        "wall_s": time.perf_counter() - started,
    }
    publish(report, args.out, "moving_surrogate", render, lambda _, path: plot(results, path))


if __name__ == "__main__":
    main()
