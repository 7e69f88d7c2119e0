"""mpcq bench: one instance set, every solver and the surrogate, honest budgets, a documented report."""

import json
import subprocess
import sys

import numpy as np
import pytest

import mpcq
import mpcq.data as ds
from mpcq.apps.bench import runner as bench
from mpcq.evaluate.closed_loop import ClosedLoopReport
from mpcq.learn.surrogate import TrainConfig, train_surrogate


def test_instance_set_kinds_and_labels(paper):
    inst = bench.instance_set(paper, 2, 60, seed=0)
    kinds = {k: int((inst["kind"] == k).sum()) for k in np.unique(inst["kind"])}
    assert kinds == {"dropout": 20, "off_path": 20, "on_path": 20}
    assert np.all(inst["masks"][inst["kind"] != "dropout"])
    assert np.all((~inst["masks"][inst["kind"] == "dropout"]).sum(axis=1) == 1)
    ref = mpcq.MPC(paper, 2, solver="enumerate")
    for i in range(0, 60, 7):
        assert ref.solve(inst["X"][i], inst["Xr"][i], inst["masks"][i]).first == inst["labels"][i]


def test_bench_with_a_surrogate(tmp_path, paper):
    train = tmp_path / "train.parquet"
    ds.generate(ds.GenerationConfig(n=5000, steps=20, horizon=2, perturb=0.02), train, workers=1)
    policy, _ = train_surrogate(train, TrainConfig(hidden=(64, 64), epochs=40, lr=5e-3, batch=128))
    config = bench.BenchConfig(
        horizons=(2,), solvers=("exact", "enumerate", "osqp-bnb"), instances=45, budget=3.0
    )
    report = bench.run(paper, config, {2: policy}, "test", log=lambda _: None)
    entry = report.horizons["2"]
    for name in ("exact", "enumerate", "osqp-bnb"):
        e = entry["solvers"][name]
        assert e["optimal_aware_accuracy"] == 1.0 and "error" not in e, (name, e)
        assert e["measured"] > 0 and e["median_us"] > 0
    assert entry["solvers"]["enumerate"]["exact_label_accuracy"] == 1.0
    sur = entry["surrogate"]
    assert sur["feasible"] == 1.0 and sur["optimal_aware_accuracy"] >= 0.9
    assert set(sur["optimal_aware_by_kind"]) == {"on_path", "off_path", "dropout"}
    loop = ClosedLoopReport.from_dict(sur["closed_loop"])
    assert 0.8 < loop.nominal.ratio < 1.3
    assert loop.at(1).feasible == 1.0
    files = report.write(tmp_path / "report")
    assert all(f.stat().st_size > 0 for f in files)
    assert json.loads(files[0].read_text())["schema"] == bench.SCHEMA
    assert bench.BenchReport.read(files[0]).to_markdown() == report.to_markdown()


def test_bench_past_the_alphabet_with_guided_and_tails(tmp_path):
    """m = 20 (no labels): per-channel surrogate, guided beside exact, tails and proofs, the
    unit-sphere closed loop; every guided solve proven and equal to exact's cost."""
    from mpcq.core.scenarios.overcomplete import overcomplete

    sc = overcomplete(20)
    data = tmp_path / "m20.parquet"
    config = ds.GenerationConfig(n=1000, steps=20, horizon=2, scenario=sc.name, scenario_data=sc.to_dict())
    ds.generate(config, data, workers=1)
    policy, _ = train_surrogate(data, TrainConfig(hidden=(64, 64), epochs=20, threads=1))
    config = bench.BenchConfig(horizons=(2,), solvers=("exact", "guided"), instances=24, budget=5.0)
    report = bench.run(sc, config, {2: policy}, "test", log=lambda _: None)
    entry = report.horizons["2"]
    for name in ("exact", "guided"):
        e = entry["solvers"][name]
        assert "error" not in e and e["proven_optimal"] == 1.0 and e["optimal_aware_accuracy"] == 1.0, e
        assert e["median_us"] <= e["p95_us"] <= e["max_us"]
        assert e["exact_label_accuracy"] is None  # no labels past the alphabet
    assert 0.0 <= entry["solvers"]["guided"]["proposal_optimal_rate"] <= 1.0
    sur = entry["surrogate"]
    assert 0.0 <= sur["exact_label_accuracy"] <= sur["optimal_aware_accuracy"] + 1e-12 <= 1.0 + 1e-12
    assert sur["feasible"] == 1.0 and sur["mean_regret"] >= 0.0
    loop = ClosedLoopReport.from_dict(sur["closed_loop"])
    assert (loop.protocol.starts, loop.protocol.steps) == (8, 40) and loop.nominal.ratio >= 1.0 - 1e-9
    markdown = report.to_markdown()
    assert (
        "| guided | 24 |" in markdown
        and "**N = 2**" in markdown
        and "proposal was already optimal" in markdown
    )
    assert all(f.stat().st_size > 0 for f in report.write(tmp_path / "report"))


def test_first_pattern_cost_matches_solve_and_refuses_dropped_channels(paper):
    mpc = mpcq.MPC(paper, 3)
    X, Xr = np.array([[0.5, 0.0], [0.2, -0.4]]), np.array([[0.6, 0.1], [0.0, -0.3]])
    sols = [mpc.solve(x, r) for x, r in zip(X, Xr, strict=True)]
    U = np.array([s.u[0] for s in sols])
    assert np.allclose(mpc.first_pattern_cost(X, Xr, U), [s.cost for s in sols])
    assert np.allclose(mpc.first_pattern_cost(X, Xr, U), mpc.first_move_cost(X, Xr, [s.first for s in sols]))
    used = np.flatnonzero(U[0])[0]
    mask = np.ones((2, paper.m), bool)
    mask[0, used] = False
    assert np.isinf(mpc.first_pattern_cost(X, Xr, U, available=mask)[0])
    bad = U.copy()
    bad[1, 0] = 2
    assert np.isinf(mpc.first_pattern_cost(X, Xr, bad)[1])
    with pytest.raises(mpcq.MpcqInputError, match="patterns must have shape"):
        mpc.first_pattern_cost(X, Xr, U[:1])


def test_slow_solver_is_reported_over_budget(paper):
    config = bench.BenchConfig(horizons=(8,), solvers=("exact", "highs"), instances=6, budget=0.05)
    entry = bench.bench_horizon(paper, 8, config, None, log=lambda _: None)
    assert entry["solvers"]["highs"]["error"].startswith("over budget")
    assert "error" not in entry["solvers"]["exact"]
    assert entry["surrogate"] == {"missing": True}


def test_cli_bench_without_surrogate(tmp_path):
    out = tmp_path / "rep"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "mpcq",
            "bench",
            "--horizon",
            "1,2",
            "--instances",
            "30",
            "--solvers",
            "exact,osqp-bnb",
            "--budget",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    assert "no surrogate for N=1" in res.stdout and "--train" in res.stdout
    report = json.loads((out / "bench.json").read_text())
    assert list(report["horizons"]) == ["1", "2"]
    assert report["machine"]["cores"] >= 1 and report["command"].startswith("mpcq bench")
    assert (out / "bench.png").read_bytes()[:4] == b"\x89PNG"
    assert "| exact |" in (out / "bench.md").read_text()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--horizon", "0"], "must be >= 1"),
        (["--horizon", "a"], "integers separated by commas"),
        (["--solvers", "exact,magic"], "unknown solver 'magic'"),
        (["--surrogate", "nowhere", "--horizon", "3"], "no surrogate at nowhere"),
    ],
)
def test_cli_bench_bad_input(tmp_path, args, words):
    res = subprocess.run(
        [sys.executable, "-m", "mpcq", "bench", "--instances", "10", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert words in res.stderr


def test_the_timing_harness_takes_no_budget_as_none_or_inf():
    from mpcq.apps.bench.timing import time_each

    for budget in (None, float("inf")):
        timing, results = time_each(lambda i: i * i, 5, budget_s=budget)
        assert results == [0, 1, 4, 9, 16] and len(timing.seconds) == 5
