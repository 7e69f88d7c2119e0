"""Learning where exact is slow: per-channel policies against the exact MPC at N = 5 on many channels.

    python benchmarks/learning_at_scale.py                 # about 40 minutes on the 2-core machine
    python benchmarks/learning_at_scale.py --seeds 2 --skip-unseen   # quicker

For ``overcomplete-m64`` and ``-m128`` at N = 5 (issue 24's targets): one training set (``mpcq
generate --n 10000`` defaults, in-process), the exact MPC's closed loop (8 unit-sphere starts × 40
steps, ``SPHERE_TEST_PROTOCOL``) and, side by side on the same loop,

* the level search from ``u = 0`` with no network (:class:`mpcq.learn.level_search.LevelSearchPolicy`),
  by single-variable moves, by pairs and by pairs with restarts, and the last two planned in closed
  loop as a planning policy is;
* for each of ``--seeds`` training seeds (``train-surrogate`` defaults, one torch thread): the heads
  alone (``decode="argmax"``), the heads + single-variable search (``"search"``, the default below
  N = 4), the heads + pair search from two starts (``"pairs"``) and the heads + pair search with
  restarts (``"drops"``, the default from N = 4);

the closed-loop cost Σ‖e‖² over the exact MPC's (median and worst over seeds) and the decision
latency on the exact loop's states (single calls, median and p95), against ``MPC.solve`` on the same
states, in this run. For the first ``--dagger-seeds`` seeds also DAgger (:mod:`mpcq.learn.dagger`:
two rounds of 4000 rows of the policy's own closed loops, labelled by the exact MPC), decoded by
the default.

Then an unseen member of the family with a coupled ``R`` (``overcomplete(48, seed=1,
coupling=0.05)``: neighbouring channels' effort coupled, written to a TOML file) through the CLI as
a user runs it: ``mpcq generate --scenario it.toml --horizon 5 --n 1500``, ``mpcq train-surrogate
--data …`` with defaults, and the same comparison (one seed, as a user gets it).

Writes ``benchmarks/results/learning_at_scale.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import mpcq  # noqa: E402
import mpcq.data as ds  # noqa: E402
from mpcq.apps.bench.recording import provenance, publish  # noqa: E402
from mpcq.apps.bench.timing import Timing, time_each  # noqa: E402
from mpcq.common.io import read_report  # noqa: E402
from mpcq.common.plots import pyplot, save_figure  # noqa: E402
from mpcq.core.scenario import Scenario  # noqa: E402
from mpcq.core.scenarios.overcomplete import overcomplete  # noqa: E402
from mpcq.learn.checkpoint import load_policy  # noqa: E402
from mpcq.learn.dagger import DaggerConfig, train_dagger  # noqa: E402
from mpcq.learn.heads import default_decode  # noqa: E402
from mpcq.learn.level_search import LevelSearchPolicy  # noqa: E402
from mpcq.learn.surrogate import TrainConfig, train_surrogate  # noqa: E402
from mpcq.loop.protocol import SPHERE_TEST_PROTOCOL  # noqa: E402
from mpcq.loop.rollout import PolicyController, total_cost  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCHEMA = "mpcq-learning-at-scale/2"
HORIZON = 5
DECODES = ("argmax", "search", "pairs", "drops")
#: the decode a new checkpoint gets at the horizon (the targets are judged on it)
DEFAULT = default_decode(HORIZON)
#: the default decode in closed loop without its plan: each search from the heads' start and 0
UNPLANNED = f"{DEFAULT}_no_plan"
#: the no-network searches: from u = 0 (no plan), and planned as a planning policy is
BASELINES = ("search", "pairs", "drops")
PLANNED = ("pairs", "drops")
#: the unseen member: another seed of the family, neighbouring channels' effort coupled
UNSEEN = {"m": 48, "seed": 1, "coupling": 0.05}
#: issue 24's targets
TARGET_RATIO, TARGET_WORST, TARGET_US, TARGET_SPEEDUP = 1.05, 1.10, 100.0, 50.0


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def exact_reference(sc: Scenario, timed: int) -> tuple[float, list, dict]:
    """The exact MPC's closed-loop cost, the states it visited, and ``MPC.solve`` times on ``timed``
    of them (evenly spaced)."""
    mpc = mpcq.MPC(sc, HORIZON)
    runs = SPHERE_TEST_PROTOCOL.run(mpc, sc)
    states = [(t.x_qs[k], t.x_ref[k]) for t in runs for k in range(len(t.x_qs) - 1)]
    picked = [states[i] for i in np.linspace(0, len(states) - 1, timed).astype(int)]
    timing, solutions = time_each(lambda i: mpc.solve(*picked[i]), len(picked))
    statuses = sorted({s.status for s in solutions})
    return (
        total_cost(runs),
        states,
        {"median_us": timing.median_us, "p95_us": timing.p95_us, "calls": len(picked), "statuses": statuses},
    )


def judge(policy, sc: Scenario, exact_cost: float, states: list, plan: bool = True) -> dict:
    """The closed loop's cost over the exact MPC's and its decisions' times (µs): each decision as
    the loop makes it, through the policy's controller (a pairs policy's :class:`PlanController`:
    each search seeded by the previous plan shifted, as well as from u = 0), or with ``plan`` false
    a :class:`PolicyController` (each search from the heads' pattern, or u = 0, and from u = 0),
    after three untimed decisions on the exact loop's states."""
    for i in range(3):
        policy.act_pattern(*states[i])
    runs = SPHERE_TEST_PROTOCOL.run(policy if plan else PolicyController(policy), sc, timed=True)
    cost = total_cost(runs)
    timing = Timing(np.concatenate([t.decision_times for t in runs]))
    return {"cost": cost, "ratio": cost / exact_cost, "median_us": timing.median_us,
            "p95_us": timing.p95_us, "calls": len(timing.seconds)}  # fmt: skip


def baselines(sc: Scenario, exact_cost: float, states: list) -> dict:
    """The searches with no network: from u = 0 alone (:data:`BASELINES`), and the pair searches in
    closed loop seeded by their previous plan too (``pairs_plan``, ``drops_plan``)."""
    out = {
        moves: judge(LevelSearchPolicy(sc, HORIZON, moves), sc, exact_cost, states, plan=False)
        for moves in BASELINES
    }
    for moves in PLANNED:
        out[f"{moves}_plan"] = judge(LevelSearchPolicy(sc, HORIZON, moves), sc, exact_cost, states)
    return out


def decodes(policy, sc: Scenario, exact_cost: float, states: list) -> dict:
    out = {}
    default = policy.decode
    for decode in DECODES:
        policy.decode = decode
        out[decode] = judge(policy, sc, exact_cost, states)
    policy.decode = DEFAULT
    out[UNPLANNED] = judge(policy, sc, exact_cost, states, plan=False)
    policy.decode = default
    return out


def family_block(name: str, args, tmp: Path) -> dict:
    sc = mpcq.load_scenario(name)
    log(f"{name}: the exact MPC's closed loop at N = {HORIZON}")
    exact_cost, states, exact_timing = exact_reference(sc, args.timed)
    log(f"{name}: exact Σ‖e‖² {exact_cost:.4f}, MPC.solve median {exact_timing['median_us'] / 1e3:.2f} ms")
    base = baselines(sc, exact_cost, states)
    data = tmp / f"{name}.parquet"
    t0 = time.perf_counter()
    gen = ds.generate(ds.train_split_config(name, HORIZON, n=args.rows), data)
    generation = {"rows": gen.rows, "seconds": time.perf_counter() - t0}
    log(f"{name}: {gen.rows} rows in {generation['seconds']:.0f} s")
    seeds = []
    for seed in range(args.seeds):
        policy, history = train_surrogate(data, TrainConfig(seed=seed, threads=1))
        entry = {
            "seed": seed,
            "train_s": history.seconds,
            "epochs": len(history.loss),
            "val_pattern_match": policy.meta["metrics"]["val_pattern_match"],
            "default_decode": policy.decode,
            **decodes(policy, sc, exact_cost, states),
        }
        log(f"{name} seed {seed}: " + ", ".join(f"{d} {entry[d]['ratio']:.3f}" for d in DECODES))
        if seed < args.dagger_seeds:
            schedule = DaggerConfig(rounds=2, rows=4000, seed=100 + seed)
            work = tmp / f"{name}-dagger-{seed}"
            policy, rounds = train_dagger(data, TrainConfig(seed=seed, threads=1), schedule, work=work)
            entry["dagger"] = {
                "rounds": schedule.rounds,
                "rows_per_round": schedule.rows,
                "rows_trained": rounds.rows,
                "generation_s": rounds.seconds,
                "train_s": sum(h.seconds for h in rounds.trainings),
                "decode": policy.decode,
                DEFAULT: judge(policy, sc, exact_cost, states),
            }
            log(f"{name} seed {seed}: DAgger + {DEFAULT} {entry['dagger'][DEFAULT]['ratio']:.3f}")
        seeds.append(entry)
    return {
        "scenario": name,
        "m": sc.m,
        "exact": {"cost": exact_cost, **exact_timing},
        "no_network": base,
        "generation": generation,
        "seeds": seeds,
    }


def unseen_block(args, tmp: Path) -> dict:
    """The coupled-R member through the CLI, as a user runs it."""
    sc = overcomplete(**UNSEEN)
    toml = tmp / "unseen.toml"
    toml.write_text(sc.to_toml())
    data, model = tmp / "unseen.parquet", tmp / "unseen-model"
    commands = [
        [
            "generate",
            "--scenario",
            str(toml),
            "--horizon",
            str(HORIZON),
            "--n",
            str(args.unseen_rows),
            "--out",
            str(data),
        ],
        ["train-surrogate", "--data", str(data), "--out", str(model)],
    ]
    seconds = []
    for command in commands:
        log("mpcq " + " ".join(command[:3]) + " …")
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mpcq", *command], check=True, capture_output=True, cwd=tmp)
        seconds.append(time.perf_counter() - t0)
    rows = ds.read_metadata(data)["rows"]
    policy = load_policy(model)
    log(f"{sc.name}: the exact MPC's closed loop at N = {HORIZON}")
    exact_cost, states, exact_timing = exact_reference(sc, args.unseen_timed)
    return {
        "scenario": sc.name,
        "m": sc.m,
        "construction": UNSEEN,
        "exact": {"cost": exact_cost, **exact_timing},
        "commands": ["mpcq " + " ".join(c).replace(str(tmp) + "/", "") for c in commands],
        "generate_s": seconds[0],
        "train_s": seconds[1],
        "rows": rows,
        "default_decode": policy.decode,
        "no_network": baselines(sc, exact_cost, states),
        **decodes(policy, sc, exact_cost, states),
    }


def _ratios(block: dict, decode: str) -> list[float]:
    return [s[decode]["ratio"] for s in block["seeds"]]


def _seeds_row(name: str, judged: list[dict], exact: dict) -> str:
    """A table row over seeds: the closed-loop ratio's median and worst, the latencies' medians."""
    ratios = [j["ratio"] for j in judged]
    med_us = float(np.median([j["median_us"] for j in judged]))
    p95_us = float(np.median([j["p95_us"] for j in judged]))
    return (
        f"| {name} | {np.median(ratios):.3f} | {max(ratios):.3f} | {med_us:.0f} | {p95_us:.0f} | "
        f"{exact['median_us'] / med_us:.0f}× |"
    )


def _baseline_name(moves: str) -> str:
    if moves == "pairs_plan":
        return "pairs from its previous plan and u = 0"
    if moves == "drops_plan":
        return "drops from its previous plan"
    return f"{moves} from u = 0"


def _decode_name(decode: str) -> str:
    return {"pairs": "pairs (plan)", "drops": "drops (plan)", UNPLANNED: f"{DEFAULT}, no plan"}.get(
        decode, decode
    )


def render(report: dict) -> str:
    lines = [
        "# Learning where exact is slow: per-channel policies at N = 5",
        "",
        f"Command: `{report['command']}` · {report['created']} · {report['machine']['cpu']}, "
        f"{report['machine']['cores']} cores (shared), one thread.",
        "",
        "Closed loop: 8 unit-sphere starts × 40 steps (`SPHERE_TEST_PROTOCOL`), Σ‖e‖² over the exact "
        "MPC's (N = 5) in the same run. Latency: each decision of the policy's own closed loop (320), "
        "as its controller makes it (median, p95); `MPC.solve` timed on a subset of the exact loop's "
        "states. Policies: `train-surrogate` defaults, one per training seed, on one "
        "`mpcq generate --n 10000` set; decoded by the heads alone (`argmax`), the heads + "
        "single-variable level search (`search`, also run from u = 0, the lower kept), the heads + pair "
        "moves from the heads' start and from u = 0 (`pairs`), or the heads + pair moves with restarts "
        "from the heads' start alone (`drops`: the pair search restarted with each move of the first "
        "two steps held at 0 in turn, the lowest kept; the default from N = 4). In closed loop a "
        "`pairs` or `drops` policy plans (`PlanController`): the search starts from the heads' pattern "
        "followed by the previous plan shifted by one step, as the exact MPC's receding horizon "
        "warm-starts; `no plan` rows start it from the heads' pattern and 0. Beside them the same "
        "searches with no network.",
        "",
    ]
    for block in report["families"]:
        ex = block["exact"]
        lines += [
            f"## {block['scenario']}, N = 5",
            "",
            f"Exact: Σ‖e‖² {ex['cost']:.4f}; `MPC.solve` median {ex['median_us'] / 1e3:.2f} ms, "
            f"p95 {ex['p95_us'] / 1e3:.2f} ms ({ex['calls']} states, {', '.join(ex['statuses'])}). "
            f"Training set: {block['generation']['rows']} rows in {block['generation']['seconds']:.0f} s.",
            "",
            "| policy | closed loop / exact: median over seeds | worst | decision median µs | p95 µs | "
            "exact / policy (median latency) |",
            "|---|---|---|---|---|---|",
        ]
        for moves, b in block["no_network"].items():
            lines.append(
                f"| no network, {_baseline_name(moves)} | {b['ratio']:.3f} | (no training) | "
                f"{b['median_us']:.0f} | {b['p95_us']:.0f} | {ex['median_us'] / b['median_us']:.0f}× |"
            )
        for decode in DECODES:
            lines.append(
                _seeds_row(f"network + {_decode_name(decode)}", [s[decode] for s in block["seeds"]], ex)
            )
        if all(UNPLANNED in s for s in block["seeds"]):
            lines.append(
                _seeds_row(f"network + {_decode_name(UNPLANNED)}", [s[UNPLANNED] for s in block["seeds"]], ex)
            )
        dagger = [s["dagger"] for s in block["seeds"] if "dagger" in s]
        if dagger:
            name = (
                f"network after DAgger ({dagger[0]['rounds']} rounds × {dagger[0]['rows_per_round']} rows) "
                f"+ {_decode_name(DEFAULT)}, {len(dagger)} seeds"
            )
            lines.append(_seeds_row(name, [d[DEFAULT] for d in dagger], ex))
        columns = [_decode_name(d) for d in (*DECODES, UNPLANNED)] + [f"DAgger + {_decode_name(DEFAULT)}"]
        lines += [
            "",
            "Per seed (closed loop / exact):",
            "",
            "| seed | epochs | train s | val whole patterns | " + " | ".join(columns) + " |",
            "|---|---|---|---|" + "---|" * len(columns),
        ]
        for s in block["seeds"]:
            lines.append(
                f"| {s['seed']} | {s['epochs']} | {s['train_s']:.0f} | {s['val_pattern_match']:.1%} | "
                + " | ".join(f"{s[d]['ratio']:.3f}" if d in s else "" for d in (*DECODES, UNPLANNED))
                + (f" | {s['dagger'][DEFAULT]['ratio']:.3f} |" if "dagger" in s else " | |")
            )
        lines.append("")
    unseen = report.get("unseen")
    if unseen:
        ex = unseen["exact"]
        lines += [
            f"## Unseen: {unseen['scenario']} (coupled R), N = 5",
            "",
            "`overcomplete(48, seed=1, coupling=0.05)`: another seeded member, "
            "R = 0.02 (I + 0.05 (S + Sᵀ)) (neighbouring channels coupled), written to a TOML file and "
            "run as a user would: "
            + "; ".join(f"`{c}`" for c in unseen["commands"])
            + f" ({unseen['rows']} rows in {unseen['generate_s']:.0f} s; training {unseen['train_s']:.0f} s "
            f"with start-up). Exact: Σ‖e‖² {ex['cost']:.4f}; `MPC.solve` median "
            f"{ex['median_us'] / 1e3:.1f} ms, "
            f"p95 {ex['p95_us'] / 1e3:.0f} ms ({ex['calls']} states)."
            + (
                f" Measured apart from the families above: `{unseen['command']}` · {unseen['created']}."
                if "command" in unseen
                else ""
            ),
            "",
            "| policy | closed loop / exact | decision median µs | p95 µs | exact / policy |",
            "|---|---|---|---|---|",
        ]
        for moves, b in unseen["no_network"].items():
            lines.append(
                f"| no network, {_baseline_name(moves)} | {b['ratio']:.3f} | {b['median_us']:.0f} | "
                f"{b['p95_us']:.0f} | {ex['median_us'] / b['median_us']:.0f}× |"
            )
        for decode in (*DECODES, UNPLANNED):
            if decode not in unseen:
                continue
            b = unseen[decode]
            mark = " (default)" if decode == unseen["default_decode"] else ""
            lines.append(
                f"| network + {_decode_name(decode)}{mark} | {b['ratio']:.3f} | {b['median_us']:.0f} | "
                f"{b['p95_us']:.0f} | {ex['median_us'] / b['median_us']:.0f}× |"
            )
        lines.append("")
    lines += ["## Targets (issue 24)", ""] + [f"* {t}" for t in report["targets"]]
    return "\n".join(lines) + "\n"


def met(ok: bool) -> str:
    return "met" if ok else "not met"


def _quality(scenario: str, what: str, ratios: list[float]) -> str:
    """The closed-loop quality targets' line: the median and the worst over the seeds."""
    median, worst = float(np.median(ratios)), max(ratios)
    return (
        f"{scenario}: {what} median {median:.3f} (target <= {TARGET_RATIO}): {met(median <= TARGET_RATIO)}; "
        f"worst of {len(ratios)} seeds {worst:.3f} (<= {TARGET_WORST}): {met(worst <= TARGET_WORST)}"
    )


def targets(report: dict) -> list[str]:
    out = []
    for block in report["families"]:
        r = _ratios(block, DEFAULT)
        us = float(np.median([s[DEFAULT]["median_us"] for s in block["seeds"]]))
        speedup = block["exact"]["median_us"] / us
        # the baseline: the same search with no network from u = 0; beside it the same
        # search planned in closed loop as the policy's (like with like)
        zero = block["no_network"][DEFAULT]["ratio"]
        planned = block["no_network"][f"{DEFAULT}_plan"]["ratio"]
        out += [
            _quality(block["scenario"], f"learned closed loop ({DEFAULT})", r),
            f"{block['scenario']}: decision median {us:.0f} µs (<= {TARGET_US:.0f}): {met(us <= TARGET_US)}; "
            f"{speedup:.0f}× faster than exact (>= {TARGET_SPEEDUP:.0f}×): {met(speedup >= TARGET_SPEEDUP)}",
            f"{block['scenario']}: the search alone ({DEFAULT} from u = 0, no network) is at {zero:.3f}"
            + (
                ", within 5 % of exact: the network need not beat it"
                if zero <= 1.05
                else f"; the network's closed loop is {1 - np.median(r) / zero:.0%} better "
                f"(target >= 20 %): {met(np.median(r) <= 0.8 * zero)}"
            )
            + f" (planned in closed loop as the network's: {planned:.3f}; the network "
            f"{1 - np.median(r) / planned:.0%} better than that)",
        ]
        dagger = [s["dagger"][DEFAULT] for s in block["seeds"] if "dagger" in s]
        if dagger:
            us = float(np.median([d["median_us"] for d in dagger]))
            fast = block["exact"]["median_us"] / us
            out.append(
                _quality(block["scenario"], f"after DAgger ({DEFAULT})", [d["ratio"] for d in dagger])
                + f"; decision median {us:.0f} µs (<= {TARGET_US:.0f}): {met(us <= TARGET_US)}; "
                f"{fast:.0f}× faster than exact (>= {TARGET_SPEEDUP:.0f}×): {met(fast >= TARGET_SPEEDUP)}"
            )
    unseen = report.get("unseen")
    if unseen:
        b = unseen[unseen["default_decode"]]
        speedup = unseen["exact"]["median_us"] / b["median_us"]
        out.append(
            f"{unseen['scenario']}: closed loop {b['ratio']:.3f} (target <= 1.05): "
            f"{met(b['ratio'] <= 1.05)}; "
            f"{b['median_us']:.0f} µs (<= 100): {met(b['median_us'] <= 100)}; {speedup:.0f}× faster than "
            f"exact (>= 100×): {met(speedup >= 100)}"
        )
    return out


def figure(report: dict, path: Path) -> None:
    blocks = report["families"]
    fig, axes = pyplot().subplots(1, len(blocks), figsize=(5 * len(blocks), 3.6), squeeze=False)
    for ax, block in zip(axes[0], blocks, strict=True):
        for k, decode in enumerate(DECODES):
            r = _ratios(block, decode)
            ax.scatter(np.full(len(r), k), r, label=f"network + {decode}", zorder=3)
        dagger = [s["dagger"][DEFAULT]["ratio"] for s in block["seeds"] if "dagger" in s]
        if dagger:
            label = f"DAgger + {DEFAULT}"
            ax.scatter(np.full(len(dagger), len(DECODES) - 0.8), dagger, marker="x", label=label)
        for moves, style in (("search", ":"), ("pairs", "--"), ("drops_plan", "-.")):
            ax.axhline(
                block["no_network"][moves]["ratio"], ls=style, color="grey", label=f"no network, {moves}"
            )
        ax.axhline(1.0, color="black", lw=0.8)
        ax.axhline(TARGET_RATIO, color="tab:red", lw=0.8, label="target 1.05")
        ax.set_xticks(range(len(DECODES)), DECODES)
        ax.set_yscale("log")
        ax.set_ylabel("closed loop Σ‖e‖² / exact MPC (N = 5)")
        ax.set_title(block["scenario"])
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--rows", type=int, default=10000)
    parser.add_argument("--timed", type=int, default=80, help="States on which MPC.solve is timed.")
    parser.add_argument("--scenarios", default="overcomplete-m64,overcomplete-m128")
    parser.add_argument("--dagger-seeds", type=int, default=5, help="Seeds also trained by DAgger.")
    parser.add_argument("--skip-unseen", action="store_true")
    parser.add_argument(
        "--unseen-only",
        action="store_true",
        help="Re-measure the unseen member only, keeping the recorded families (its own command and date).",
    )
    parser.add_argument("--unseen-rows", type=int, default=1500)
    parser.add_argument("--unseen-timed", type=int, default=40)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--render-only", action="store_true", help="Redraw the Markdown and figure from the JSON."
    )
    args = parser.parse_args()
    if args.render_only or args.unseen_only:
        report = read_report(args.out / "learning_at_scale.json", SCHEMA, "learning-at-scale report")
        if args.unseen_only:
            with tempfile.TemporaryDirectory() as tmp:
                unseen = unseen_block(args, Path(tmp))
            mark = provenance(SCHEMA, "learning_at_scale.py")
            report["unseen"] = {key: mark[key] for key in ("command", "created", "package_version")} | unseen
    else:
        report = provenance(SCHEMA, "learning_at_scale.py") | {"horizon": HORIZON}
        with tempfile.TemporaryDirectory() as tmp:
            report["families"] = [family_block(name, args, Path(tmp)) for name in args.scenarios.split(",")]
            if not args.skip_unseen:
                report["unseen"] = unseen_block(args, Path(tmp))
    report["targets"] = targets(report)  # derived from the figures: redrawn with the tables
    publish(report, args.out, "learning_at_scale", render, figure, json=not args.render_only)


if __name__ == "__main__":
    main()
