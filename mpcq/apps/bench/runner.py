"""``mpcq bench``: the surrogate against the exact solvers, for accuracy and runtime, in one run.

Per horizon, one seeded instance set (see :func:`instance_set`) is solved by every selected solver
and decided by the surrogate. Each solver runs in its own worker process with one thread and a time
budget; a solver that cannot finish even one instance within it is reported ``over budget``, one
that finishes some is measured on those (and compared with ``exact`` on the same ones).

The report is one :class:`BenchReport` (``to_dict``, ``to_markdown``, ``plot``, ``write``). Its
schema (``bench.json``): ``{"schema": "mpcq-bench/2", "command", "created", "machine",
"scenario", "instances", "seed", "budget_s", "horizons": {N: {"instances": {kind: count},
"solvers": {name: SolverEntry}, "surrogate": SurrogateEntry | {"missing": hint}}}}`` where a
SolverEntry holds ``measured`` (instances solved in the budget), ``median_us``, ``p95_us``,
``max_us``, ``proven_optimal`` (share of solves with status ``optimal``), ``batch_per_s``,
``status_counts``, ``optimal_aware_accuracy`` (cost within the tie tolerance of exact's),
``exact_label_accuracy`` (same first label as exact's canonical one; null past the alphabet),
for ``guided`` ``proposal_optimal_rate`` and ``deferred``, ``ratio_to_exact``
(median over median, same instances) or ``error`` (``"over budget"`` or why it could not run); a
SurrogateEntry holds the same latency fields, ``exact_label_accuracy`` (past the alphabet: the
same first pattern as exact's), ``optimal_aware_accuracy``,
``mean_regret``, ``max_regret``, ``feasible``, per-kind accuracies, and ``closed_loop`` (an
:class:`~mpcq.evaluate.closed_loop.ClosedLoopReport`: tracking cost against the exact MPC under the paper's
closed-loop test (:func:`mpcq.loop.protocol.default_protocol`: 8 unit-sphere starts × 40 steps above
2-D), with and without one channel dropped per step).
"""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import os
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.apps.bench.timing import time_each
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path, check_schema, read_report, write_json
from mpcq.common.plots import pyplot, save_figure
from mpcq.core.optimality import tie_tolerance
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.data.config import GenerationConfig
from mpcq.data.generation import generate_chunk
from mpcq.data.store import row_context, vectors
from mpcq.evaluate.closed_loop import closed_loop_report
from mpcq.evaluate.decisions import score
from mpcq.loop.mpc import MPC
from mpcq.solvers.guided import GuidedSolver
from mpcq.solvers.registry import SOLVERS

__all__ = ["DEFAULT_SOLVERS", "SCHEMA", "BenchConfig", "BenchReport", "instance_set", "machine", "run"]

SCHEMA = "mpcq-bench/2"
DEFAULT_SOLVERS = ("exact", "guided", "scip", "highs", "osqp-bnb", "gurobi", "daqp")
OPTIONAL = {"gurobi": "gurobipy", "daqp": "daqp"}


@dataclass(frozen=True)
class BenchConfig:
    """What ``mpcq bench`` measures; validated when built."""

    horizons: tuple[int, ...] = (3,)  #: horizons N, each with its own instance set
    solvers: tuple[str, ...] = DEFAULT_SOLVERS  #: solvers beside ``exact`` (always measured)
    instances: int = 1000  #: instances per horizon, a third of each kind
    seed: int = 0  #: seed of the instance sets
    budget: float = 10.0  #: seconds per slow solver and horizon (``exact`` gets 10×)

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizons", tuple(int(h) for h in self.horizons))
        object.__setattr__(self, "solvers", tuple(self.solvers))
        if not self.horizons or min(self.horizons) < 1:
            raise MpcqInputError(f"horizon values must be >= 1, got {', '.join(map(str, self.horizons))}")
        unknown = [name for name in self.solvers if name not in SOLVERS]
        if unknown:
            raise MpcqInputError(f"unknown solver '{unknown[0]}'; choose from {', '.join(SOLVERS)}")
        if self.instances < 4:
            raise MpcqInputError(f"instances must be >= 4, got {self.instances}")
        if not (np.isfinite(self.budget) and self.budget > 0):
            raise MpcqInputError(f"budget must be a positive number of seconds, got {self.budget}")


# ---------------------------------------------------------------------- solver measurement
def instance_keywords(inst: dict, i: int) -> dict:
    """The general-class keywords (``u_prev``, ``reference``) of instance ``i`` of an instance set."""
    return {key: value[i] for key, value in inst.get("general", {}).items()}


def _row(Xr: np.ndarray | None, i: int) -> np.ndarray | None:
    """Instance ``i``'s ``x_ref`` (None for a tracking scenario, which has none)."""
    return None if Xr is None else Xr[i]


def _measure(
    scenario: dict, solver: str, horizon: int, X, Xr, masks, budget: float, queue, general=None, guide=None
) -> None:
    """Worker: solve the instances in order until the budget is spent; report times and results
    (``guide``: the policy that proposes to ``guided``)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        general = general or {}
        inst = {"general": general}
        options = {"guide": guide} if solver == "guided" else {}
        mpc = MPC(Scenario.from_dict(scenario), horizon, solver=solver, time_limit=budget, **options)

        def solve(i: int):
            mask = None if masks is None else masks[i]
            return mpc.solve(X[i], _row(Xr, i), mask, **instance_keywords(inst, i))

        # one untimed solve first (compile, canonicalise), then in order until the budget is spent
        timing, sols = time_each(solve, len(X), budget_s=budget, warmup=1)
        times = timing.seconds.tolist()
        costs, nodes = [sol.cost for sol in sols], [sol.nodes for sol in sols]
        statuses, firsts = [sol.status for sol in sols], [sol.first for sol in sols]
        # the guided mode's proposal counts
        stats = dict(mpc._solver.stats) if isinstance(mpc._solver, GuidedSolver) else {}
        batch_per_s = None
        if mpc._solver.batched:
            mpc_fast = MPC(Scenario.from_dict(scenario), horizon, solver=solver)
            whole, _ = time_each(lambda _: mpc_fast.solve_batch(X, Xr, available=masks, **general), 1)
            batch_per_s = len(X) / whole.total_s
        queue.put(
            dict(
                times=times,
                costs=costs,
                nodes=nodes,
                statuses=statuses,
                firsts=firsts,
                method=mpc.method,
                batch_per_s=batch_per_s,
                stats=stats,
            )
        )
    except Exception as err:  # a peer that is not installed or fails is reported, not fatal
        queue.put(dict(error=f"{type(err).__name__}: {err}"))


def measure_solver(
    scenario: Scenario,
    solver: str,
    horizon: int,
    X: np.ndarray,
    Xr: np.ndarray,
    masks: np.ndarray | None,
    budget: float,
    general: dict | None = None,
    guide: Any = None,
) -> dict:
    """Run :func:`_measure` in a forked worker; kill it (``over budget``) if it overruns.
    ``general`` holds per-instance ``u_prev`` / ``reference`` arrays of the general class; ``guide``
    the policy of ``guided`` (inherited by the fork, not pickled)."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(
        target=_measure,
        args=(scenario.to_dict(), solver, horizon, X, Xr, masks, budget, queue, general, guide),
    )
    proc.start()
    try:
        result = queue.get(timeout=3 * budget + 60)
    except Exception:
        result = dict(error="over budget")
    proc.join(timeout=5)
    if proc.is_alive():
        proc.kill()
        proc.join()
    return result


# ---------------------------------------------------------------------- instances
def instance_set(sc: Scenario, horizon: int, count: int, seed: int) -> dict:
    """Seeded instances, a third each: on-path closed-loop test states, off-path ones (``x_qs``
    pushed by noise, as ``--perturb 0.02``), and on-path ones with one channel dropped: the exact
    MPC's closed loop from unit-circle starts (``mpcq generate --split test``), with the exact
    solver's canonical labels. In the general class the rows' ``u_prev`` and ``reference`` come
    along (``"general"``), and a tracking scenario has no ``Xr`` (None)."""
    third = count // 3
    steps = 25
    parts = []
    for perturb, dropout, want in ((0.02, 0, 2 * third), (0.0, 1, count - 2 * third)):
        cfg = GenerationConfig(
            n=want,
            scenario_data=sc.to_dict(),
            horizon=horizon,
            seed=seed,
            split="test",
            steps=steps,
            perturb=perturb,
            dropout=dropout,
        )
        tables = [generate_chunk(cfg, c)[0] for c in range(cfg.chunks)]
        parts.append((cfg, tables))
    X, Xr, masks, kind, labels = [], [], [], [], []
    general: dict[str, list] = {}
    m = sc.m
    for cfg, tables in parts:
        for t in tables:
            X.append(vectors(t, "x_qs"))
            if not sc.tracking:
                Xr.append(vectors(t, "x_ref"))
            for key, value in row_context(t, horizon).items():
                general.setdefault(key, []).append(value)
            labels.append(t.column("label").to_numpy())
            if cfg.dropout:
                masks.append(vectors(t, "mask"))
                kind += ["dropout"] * t.num_rows
            else:
                masks.append(np.ones((t.num_rows, m), bool))
                kind += ["off_path" if p else "on_path" for p in t.column("perturbed").to_pylist()]
    X, masks = np.vstack(X), np.vstack(masks)
    labels, kind = np.concatenate(labels), np.array(kind)
    rng = np.random.default_rng([seed, horizon, 3])
    order = rng.permutation(len(X))  # mix the kinds so a budget-limited prefix has all of them
    return dict(
        X=X[order],
        Xr=np.vstack(Xr)[order] if Xr else None,
        masks=masks[order],
        kind=kind[order],
        labels=labels[order],
        general={key: np.concatenate(value)[order] for key, value in general.items()},
    )


# ---------------------------------------------------------------------- the run
def machine() -> dict:
    """CPU, cores, Python, platform and the versions of the solver packages."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    packages = {}
    for pkg in (
        "mpcq",
        "numpy",
        "scipy",
        "numba",
        "torch",
        "cvxpy",
        "pyscipopt",
        "highspy",
        "osqp",
        "gurobipy",
        "daqp",
    ):
        try:
            packages[pkg] = version(pkg)
        except PackageNotFoundError:
            packages[pkg] = "not installed"
    return dict(
        cpu=cpu,
        cores=os.cpu_count(),
        python=platform.python_version(),
        platform=platform.platform(),
        threads_per_solver=1,
        packages=packages,
    )


def bench_horizon(
    sc: Scenario,
    horizon: int,
    config: BenchConfig,
    policy: PatternPolicy | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Everything ``mpcq bench`` reports for one horizon."""
    budget = config.budget
    inst = instance_set(sc, horizon, config.instances, config.seed)
    X, Xr, masks, kind = inst["X"], inst["Xr"], inst["masks"], inst["kind"]
    entry: dict[str, Any] = {
        "instances": {str(k): int((kind == k).sum()) for k in np.unique(kind)},
        "solvers": {},
    }
    log(f"N={horizon}: exact")
    general = inst["general"]
    exact = measure_solver(sc, "exact", horizon, X, Xr, masks, 10 * budget, general)
    if "error" in exact:
        raise RuntimeError(f"exact failed at N={horizon}: {exact['error']}")
    j_star = np.array(exact["costs"])
    exact_times = np.array(exact["times"])
    no_labels = bool(np.all(inst["labels"] < 0))  # past the alphabet: patterns, no labels to compare
    for name in ["exact", *[s for s in config.solvers if s != "exact"]]:
        if name in OPTIONAL and importlib.util.find_spec(OPTIONAL[name]) is None:
            entry["solvers"][name] = {"error": "not installed (pip install -e '.[bench]')"}
            continue
        if name == "guided" and not isinstance(policy, PatternPolicy):
            entry["solvers"][name] = {"error": "needs a surrogate to propose (`train=True` or `surrogate`)"}
            continue
        log(f"N={horizon}: {name}")
        res = (
            exact
            if name == "exact"
            else measure_solver(sc, name, horizon, X, Xr, masks, budget, general, guide=policy)
        )
        if "error" in res:
            entry["solvers"][name] = {"error": res["error"]}
            continue
        k = len(res["times"])
        times = np.array(res["times"])
        statuses = np.array(res["statuses"])
        costs = np.array(res["costs"])
        optimal = statuses == "optimal"
        within = np.abs(costs - j_star[:k]) <= np.array([tie_tolerance(j) for j in j_star[:k]])
        counts = {str(s): int((statuses == s).sum()) for s in np.unique(statuses)}
        solver_entry = dict(
            measured=k,
            method=res["method"],
            median_us=float(np.median(times) * 1e6),
            p95_us=float(np.percentile(times, 95) * 1e6),
            max_us=float(np.max(times) * 1e6),
            proven_optimal=float(optimal.mean()),
            status_counts=counts,
            optimal_aware_accuracy=float(within.mean()),
            exact_label_accuracy=(
                None if no_labels else float((np.array(res["firsts"]) == inst["labels"][:k]).mean())
            ),
            batch_per_s=res["batch_per_s"] or float(1e6 / np.median(times * 1e6)),
            ratio_to_exact=float(np.median(times) / np.median(exact_times[:k])),
        )
        if name == "guided" and res["stats"].get("proposed"):
            st = res["stats"]
            solver_entry["proposal_optimal_rate"] = st["proposal_optimal"] / st["proposed"]
            solver_entry["deferred"] = st.get("deferred", 0)
        if not optimal.all():
            solver_entry["error"] = (
                f"over budget ({int((~optimal).sum())} of {k} solves hit the {budget:g} s limit)"
            )
        entry["solvers"][name] = solver_entry
    if policy is None:
        entry["surrogate"] = {"missing": True}
        return entry
    log(f"N={horizon}: surrogate")
    entry["surrogate"] = surrogate_entry(policy, sc, horizon, inst, np.median(exact_times))
    return entry


def surrogate_entry(policy, sc: Scenario, horizon: int, inst: dict, exact_median_s: float) -> dict:
    """The surrogate's latency, decisions on the instance set and closed loop against the exact MPC."""
    X, Xr, masks, kind = inst["X"], inst["Xr"], inst["masks"], inst["kind"]
    general = inst.get("general", {})
    # a policy past the alphabet decides patterns (per-channel heads), one with labels decides labels
    labelled = policy.has_labels
    decide = policy.act if labelled else policy.act_pattern
    timing, _ = time_each(
        lambda i: decide(X[i], _row(Xr, i), masks[i], **instance_keywords(inst, i)), len(X), warmup=1
    )
    times = timing.seconds
    decide_batch = policy.act_batch if labelled else policy.act_pattern_batch
    whole, (pred,) = time_each(lambda _: decide_batch(X, Xr, available=masks, **general), 1)
    batch = len(X) / whole.total_s
    mpc = MPC(sc, horizon)
    exact = mpc.solve_batch(X, Xr, available=masks, **general)
    if labelled:
        chosen = mpc.first_move_cost(X, Xr, pred, available=masks, **general)
        same_first = pred == inst["labels"]
    else:
        chosen = mpc.first_pattern_cost(X, Xr, pred, available=masks)
        same_first = np.all(pred == exact.u[:, 0], axis=1)
    optimal, regret = score(chosen, exact.cost)
    per_kind = {str(k): float(optimal[kind == k].mean()) for k in np.unique(kind)}
    loop = None if sc.tracking else closed_loop_report(policy, sc).to_dict()
    return dict(
        model=str(policy.meta.get("path", "")),
        hidden=policy.meta["architecture"]["hidden"],
        median_us=float(np.median(times) * 1e6),
        p95_us=float(np.percentile(times, 95) * 1e6),
        batch_per_s=float(batch),
        exact_label_accuracy=float(same_first.mean()),
        optimal_aware_accuracy=float(optimal.mean()),
        optimal_aware_by_kind=per_kind,
        mean_regret=float(np.mean(regret[np.isfinite(regret)])),
        max_regret=float(np.max(regret)),
        feasible=float(np.isfinite(chosen).mean()),
        speedup_over_exact=float(exact_median_s / np.median(times)),
        closed_loop=loop,
    )


def cell(e: dict) -> str:
    """A solver's median latency for tables: µs or ms, ratio to exact, budget notes."""
    if "error" in e and "median_us" not in e:
        return "over budget" if e["error"] == "over budget" else "n/a"
    if "error" in e:
        return e["error"]
    text = duration(e["median_us"])
    if "ratio_to_exact" in e and e["ratio_to_exact"] != 1.0:
        text += (
            f" ({e['ratio_to_exact']:.0f}×)"
            if e["ratio_to_exact"] >= 10
            else f" ({e['ratio_to_exact']:.1f}×)"
        )
    return text


def duration(us: float) -> str:
    """A time in µs as µs, ms or s, for tables.

    >>> duration(12.34), duration(2500.0), duration(3.2e6)
    ('12.3 µs', '2.5 ms', '3.2 s')
    """
    return f"{us:.1f} µs" if us < 1e3 else f"{us / 1e3:.1f} ms" if us < 1e6 else f"{us / 1e6:.1f} s"


def detail_table(entry: dict) -> list[str]:
    """One horizon's tails: per solver (and the surrogate) median, p95, max, proven-optimal share,
    optimal-aware accuracy, statuses and batched throughput."""
    lines = [
        "| | solved | median | p95 | max | proven optimal | optimal-aware | same first move | statuses | "
        "batched |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, e in entry["solvers"].items():
        if "median_us" not in e:
            lines.append(f"| {name} | {e.get('error', 'n/a')} | | | | | | | | |")
            continue
        proven = e.get("proven_optimal")
        label = e.get("exact_label_accuracy")
        lines.append(
            f"| {name} | {e['measured']} | {duration(e['median_us'])} | {duration(e['p95_us'])} | "
            + (f"{duration(e['max_us'])}" if "max_us" in e else "–")
            + f" | {'–' if proven is None else f'{proven:.1%}'} | {e['optimal_aware_accuracy']:.2%} | "
            + f"{'–' if label is None else f'{label:.2%}'} | "
            + ", ".join(f"{k} {v}" for k, v in e["status_counts"].items())
            + f" | {e['batch_per_s']:,.0f}/s |"
        )
    s = entry.get("surrogate", {})
    if "median_us" in s:
        lines.append(
            f"| surrogate | {sum(entry['instances'].values())} | {duration(s['median_us'])} | "
            f"{duration(s['p95_us'])} | – | – | {s['optimal_aware_accuracy']:.2%} | "
            f"{s['exact_label_accuracy']:.2%} | – | {s['batch_per_s']:,.0f}/s |"
        )
    guided = entry["solvers"].get("guided", {})
    if "proposal_optimal_rate" in guided:
        lines += [
            "",
            f"guided: the surrogate's proposal was already optimal in {guided['proposal_optimal_rate']:.1%} "
            f"of the solves; it deferred to the unguided search {guided['deferred']} times (outside its "
            "training support).",
        ]
    return lines


def _loop_ratio(loop: dict | None, dropout: int) -> float | None:
    if not loop:
        return None
    for row in loop["rows"]:
        if row["dropout"] == dropout:
            return row["ratio"]
    return None


@dataclass(frozen=True)
class BenchReport:
    """The whole benchmark: per horizon (``horizons[str(N)]``) the solver entries and the surrogate's
    (layout in the module docs)."""

    command: str
    created: str
    machine: dict
    scenario: str
    instances: int
    seed: int
    budget_s: float
    horizons: dict = field(default_factory=dict)

    SCHEMA = SCHEMA

    def to_dict(self) -> dict:
        return {
            "schema": self.SCHEMA,
            "command": self.command,
            "created": self.created,
            "machine": self.machine,
            "scenario": self.scenario,
            "instances": self.instances,
            "seed": self.seed,
            "budget_s": self.budget_s,
            "horizons": self.horizons,
        }

    @classmethod
    def from_dict(cls, data: dict) -> BenchReport:
        check_schema(data, cls.SCHEMA, "bench report")
        return cls(**{k: v for k, v in data.items() if k != "schema"})

    @classmethod
    def read(cls, path: str | Path) -> BenchReport:
        """A ``bench.json`` written by :meth:`write` (refused in one line if its schema differs)."""
        return cls.from_dict(read_report(path, cls.SCHEMA, "bench report"))

    def to_markdown(self) -> str:
        m = self.machine
        horizons = list(self.horizons)
        lines = [
            f"# mpcq bench: {self.scenario}",
            "",
            f"Command: `{self.command}` · {self.created}",
            "",
            f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, one thread per solver. "
            f"{self.instances} instances per horizon (seed {self.seed}), a third each: on-path "
            "closed-loop test states, off-path ones, on-path ones with one channel dropped; solver budget "
            f"{self.budget_s} s per horizon. Latency: median of single calls.",
            "",
            "| | " + " | ".join(f"N={h}" for h in horizons) + " |",
            "|---|" + "---|" * len(horizons),
        ]
        names = list(next(iter(self.horizons.values()))["solvers"])
        for name in names:
            lines.append(
                f"| {name} | "
                + " | ".join(cell(self.horizons[h]["solvers"].get(name, {"error": "-"})) for h in horizons)
                + " |"
            )
        sur = [self.horizons[h].get("surrogate", {}) for h in horizons]

        def row(title: str, show: Callable[[dict], str]) -> str:
            return f"| {title} | " + " | ".join("–" if s.get("missing") else show(s) for s in sur) + " |"

        def loops(s: dict) -> str:
            if not s["closed_loop"]:
                return "–"
            return f"{_loop_ratio(s['closed_loop'], 0):.3f}; {_loop_ratio(s['closed_loop'], 1):.3f}"

        lines += [
            "| surrogate | "
            + " | ".join("no model" if s.get("missing") else f"{s['median_us']:.1f} µs" for s in sur)
            + " |",
            row("surrogate optimal-aware accuracy", lambda s: f"{s['optimal_aware_accuracy']:.2%}"),
            row("surrogate mean / max regret", lambda s: f"{s['mean_regret']:.4%} / {s['max_regret']:.2%}"),
            row("surrogate closed loop / exact MPC (no dropout; 1 channel dropped)", loops),
            row("exact / surrogate latency", lambda s: f"{s['speedup_over_exact']:.2f}×"),
            "",
            "Per horizon, latency tails and proofs (single calls; optimal-aware: cost within the tie "
            "tolerance of exact's; same first move: exact's canonical label, or its first pattern where "
            "the scenario has too many channels for labels; batched: `solve_batch` / `act_batch` rate):",
        ]
        for h in horizons:
            lines += ["", f"**N = {h}**", "", *detail_table(self.horizons[h])]
        missing = [h for h, s in zip(horizons, sur, strict=True) if s.get("missing")]
        if missing:
            lines += [
                "",
                f"No surrogate for N = {', '.join(map(str, missing))}: `mpcq generate --n 10000 "
                "--horizon N && mpcq generate --split test --horizon N && mpcq train-surrogate --horizon N`, "
                "or run `mpcq bench` with `--train`.",
            ]
        lines.append("")
        return "\n".join(lines)

    def plot(self, path: Path) -> Path:
        """Latency of every solver and the surrogate against the horizon (log), and the surrogate's
        accuracy and regret: where a learned surrogate starts to pay off. With one horizon, a bar
        chart of the latencies (log) and the surrogate's accuracy instead."""
        plt = pyplot()
        keys = list(self.horizons)
        horizons = [int(k) for k in keys]
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
        sur = [(h, self.horizons[key].get("surrogate", {})) for h, key in zip(horizons, keys, strict=True)]
        have = [(h, s) for h, s in sur if not s.get("missing")]
        if len(keys) == 1:
            self._plot_bars(ax, bx, keys[0])
        else:
            self._plot_lines(ax, bx, keys, horizons, have)
        ax.set_yscale("log")
        ax.set_ylabel("seconds per decision (median)")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(f"{self.scenario}: latency", fontsize=10)
        bx.set_title("surrogate decisions", fontsize=10)
        bx.grid(alpha=0.3)
        return save_figure(fig, path)

    def _plot_bars(self, ax, bx, key: str) -> None:
        entry = self.horizons[key]
        names, values, notes = [], [], []
        for name, e in entry["solvers"].items():
            if "median_us" in e:
                names.append(name)
                values.append(e["median_us"] * 1e-6)
                notes.append("over budget" if "error" in e else "")
        s = entry.get("surrogate", {})
        if not s.get("missing"):
            names.append("surrogate")
            values.append(s["median_us"] * 1e-6)
            notes.append("")
        colors = ["k" if name == "surrogate" else f"C{i}" for i, name in enumerate(names)]
        bars = ax.bar(names, values, color=colors)
        for bar, note in zip(bars, notes, strict=True):
            if note:
                ax.annotate(
                    note, (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center", fontsize=7
                )
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        ax.set_xlabel(f"N = {key}")
        if not s.get("missing"):
            shares = [s["optimal_aware_accuracy"], s["exact_label_accuracy"], s["feasible"]]
            bx.bar(["optimal-aware", "exact-label", "feasible"], shares, color=["k", "0.5", "tab:green"])
            for i, v in enumerate(shares):
                bx.annotate(f"{v:.2%}", (i, v), ha="center", va="bottom", fontsize=8)
            bx.set_ylim(min(shares) - 0.05, 1.01)
            bx.set_xlabel(f"mean regret {s['mean_regret']:.4%}, max {s['max_regret']:.2%}")
        else:
            bx.text(0.5, 0.5, "no surrogate", ha="center", transform=bx.transAxes)

    def _plot_lines(self, ax, bx, keys: list, horizons: list, have: list) -> None:
        for name in self.horizons[keys[0]]["solvers"]:
            xs, ys, over = [], [], []
            for h, key in zip(horizons, keys, strict=True):
                e = self.horizons[key]["solvers"].get(name, {})
                if "median_us" in e and "error" not in e:
                    xs.append(h)
                    ys.append(e["median_us"] * 1e-6)
                elif e and "not installed" not in e.get("error", ""):
                    over.append(h)
            if xs:
                (line,) = ax.plot(xs, ys, marker="o", label=name)
                for h in over:  # measured up to some horizon, then over its budget
                    ax.annotate("over budget", (h, ys[-1]), fontsize=7, color=line.get_color())
        if have:
            ax.plot(
                [h for h, _ in have],
                [s["median_us"] * 1e-6 for _, s in have],
                marker="s",
                color="k",
                lw=2,
                label="surrogate",
            )
            bx.plot(
                [h for h, _ in have],
                [s["optimal_aware_accuracy"] for _, s in have],
                marker="s",
                color="k",
                label="optimal-aware accuracy",
            )
            bx.set_ylabel("optimal-aware accuracy")
            rx = bx.twinx()
            rx.plot([h for h, _ in have], [s["mean_regret"] for _, s in have], marker="^", color="tab:red")
            rx.set_ylabel("mean regret (relative)", color="tab:red")
        ax.set_xlabel("horizon N")
        ax.legend(fontsize=7)
        bx.set_xlabel("horizon N")

    def write(self, out: Path) -> list[Path]:
        """``bench.json``, ``bench.md`` and ``bench.png`` in ``out``."""
        out = Path(out)
        write_json(out / "bench.json", self.to_dict())
        with atomic_path(out / "bench.md") as tmp:
            tmp.write_text(self.to_markdown())
        return [out / "bench.json", out / "bench.md", self.plot(out / "bench.png")]


def run(
    sc: Scenario,
    config: BenchConfig,
    policies: dict | None = None,
    command: str = "mpcq bench",
    log: Callable[[str], None] = print,
) -> BenchReport:
    """The whole benchmark; ``policies[N]`` is the surrogate for horizon N (or missing)."""
    policies = policies or {}
    return BenchReport(
        command=command,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        machine=machine(),
        scenario=sc.name,
        instances=config.instances,
        seed=config.seed,
        budget_s=config.budget,
        horizons={str(N): bench_horizon(sc, N, config, policies.get(N), log=log) for N in config.horizons},
    )
