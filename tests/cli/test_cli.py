"""The CLI as a user runs it: a real subprocess, exit codes, one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from mpcq.common.version import __version__
from mpcq.evaluate.closed_loop import ClosedLoopReport

from ..helpers import assert_clean_failure, run


def test_import_and_help_stay_light():
    code = (
        "import sys, mpcq, mpcq.cli; mods = set(sys.modules);"
        "print(sorted(m for m in ('torch', 'cvxpy', 'matplotlib', 'pandas') if m in mods))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert run("--help").returncode == 0


def test_scenario_show(tmp_path):
    proc = run("scenario", "show", "paper")
    assert proc.returncode == 0 and "25 directions" in proc.stdout
    toml = run("scenario", "show", "--scenario", "paper", "--toml").stdout
    (tmp_path / "mine.toml").write_text(toml.replace('"paper"', '"mine"'))
    proc = run("scenario", "show", str(tmp_path / "mine.toml"))
    assert proc.returncode == 0 and "scenario mine" in proc.stdout


def test_solve_json_agrees_across_solvers():
    costs = []
    for solver in ("exact", "scip"):
        proc = run("solve", "--x-qs", "0.9,0", "--x-ref", "1,0", "--solver", solver, "--json")
        assert proc.returncode == 0, proc.stderr
        costs.append(json.loads(proc.stdout)["cost"])
    assert costs[0] == pytest.approx(costs[1], rel=1e-8)


def test_simulate_writes_trajectories_and_figure(tmp_path):
    out = tmp_path / "sim"
    proc = run(
        "simulate",
        "--points",
        "3",
        "--steps",
        "20",
        "--horizon",
        "2",
        "--dropout",
        "1",
        "--format",
        "csv",
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    frame = pd.read_csv(out / "trajectories.csv")
    assert len(frame) == 3 * 21 and frame["trajectory"].nunique() == 3
    png = (out / "emulation.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not list(out.glob("*.part"))


def test_simulate_above_two_dimensions_and_with_a_policy(tmp_path):
    """overcomplete-m32 (n = 4): unit-sphere starts and the error figure; a trained policy drives
    the loop with --model (its steps are no solves, so none is counted as not optimal)."""
    proc = run(
        "simulate", "--scenario", "overcomplete-m32", "--horizon", "1", "--points", "2", "--steps", "6",
        "--out", str(tmp_path / "sphere"),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "unit sphere" in " ".join(proc.stdout.split())
    frame = pd.read_parquet(tmp_path / "sphere" / "trajectories.parquet")
    starts = frame[frame["step"] == 0][[f"x_qs_{i}" for i in range(4)]].to_numpy()
    assert starts.shape == (2, 4) and np.allclose(np.linalg.norm(starts, axis=1), 1.0)
    assert (tmp_path / "sphere" / "emulation.png").read_bytes()[:4] == b"\x89PNG"
    import mpcq.data as ds
    from mpcq.learn.surrogate import TrainConfig, train_surrogate

    ds.generate(ds.GenerationConfig(n=400, steps=20, horizon=1), tmp_path / "d.parquet", workers=1)
    policy, _ = train_surrogate(tmp_path / "d.parquet", TrainConfig(hidden=(16,), epochs=3, threads=1))
    policy.save(tmp_path / "model")
    proc = run("simulate", "--model", str(tmp_path / "model"), "--points", "2", "--steps", "5",
               "--out", str(tmp_path / "policy"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    report_rows = [line for line in proc.stdout.splitlines() if line.strip().startswith(("+", "-"))]
    assert len(report_rows) == 2 and all(line.split()[-1] == "0" for line in report_rows)
    wrong = run("simulate", "--model", str(tmp_path / "model"), "--scenario", "overcomplete-m32")
    assert wrong.returncode == 2 and "trained for scenario 'paper'" in wrong.stderr


@pytest.fixture
def bad_files(tmp_path):
    files = {}
    good = run("scenario", "show", "--toml").stdout
    files["nonhurwitz"] = good.replace("H = [[0.0, 1.0], [-1.0, -2.0]]", "H = [[0.0, 1.0], [1.0, 2.0]]")
    files["nan"] = good.replace("h = 0.05", "h = nan")
    files["shape"] = good.replace("R = [[0.05, 0.0, 0.0, 0.0], ", "R = [")
    files["rnotpd"] = good.replace("R = [[0.05,", "R = [[-0.05,")
    files["garbage"] = "this is = not [ toml"
    paths = {}
    for key, text in files.items():
        assert key == "garbage" or text != good, key
        paths[key] = tmp_path / f"{key}.toml"
        paths[key].write_text(text)
    return paths


@pytest.mark.parametrize(
    "key, words",
    [
        ("nonhurwitz", "H must be Hurwitz"),
        ("nan", "the sample time h must be > 0"),
        ("shape", "R must be 4x4"),
        ("rnotpd", "R must be positive semidefinite"),
        ("garbage", "is not valid TOML"),
    ],
)
def test_bad_scenario_files_exit_2(bad_files, key, words):
    for command in (
        ["scenario", "show", "--scenario"],
        ["simulate", "--steps", "2", "--scenario"],
        ["solve", "--x-qs", "0,0", "--x-ref", "1,0", "--scenario"],
    ):
        assert_clean_failure(run(*command, str(bad_files[key])), words)


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "--horizon", "0"], "horizon must be an integer >= 1"),
        (["simulate", "--scenario", "nope"], "no built-in scenario or file named 'nope'"),
        (["simulate", "--format", "xlsx"], "--format must be parquet or csv"),
        (["simulate", "--dropout", "4"], "cannot drop 4 of 4 channels"),
        (["solve", "--x-qs", "0.9,nan", "--x-ref", "1,0"], "x_qs contains NaN"),
        (["solve", "--x-qs", "0.9", "--x-ref", "1,0"], "x_qs must have shape (2,)"),
        (["solve", "--x-qs", "a,b", "--x-ref", "1,0"], "comma-separated numbers"),
        (["solve", "--x-qs", "0,0", "--x-ref", "1,0", "--available", "1,0"], "channel mask"),
        (["solve", "--x-qs", "0,0", "--x-ref", "1,0", "--solver", "magic"], "unknown solver"),
        (["solve", "--x-qs", "0,0", "--x-ref", "1,0", "--time-limit", "-1"], "--time-limit must be"),
        # the library's `measurement_noise` said as the flag (the other refusals: tests/data)
        (["generate", "--n", "10", "--scenario", "chain3", "--measure", "1,0,0"], "--measurement-noise > 0"),
    ],
)
def test_bad_arguments_exit_2(args, words):
    assert_clean_failure(run(*args), words)


def test_solve_has_a_default_time_limit_and_says_when_it_is_hit():
    proc = run("solve", "--help")
    assert "--time-limit" in proc.stdout and "10" in proc.stdout
    # osqp-bnb: exact proves this N = 14 instance within the limit (its lattice dynamic program)
    proc = run(
        "solve", "--x-qs", "0.9,0", "--x-ref", "1,0", "--horizon", "14", "--solver", "osqp-bnb",
        "--time-limit", "0.02", "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "time_limit"
    assert "time limit was hit" in proc.stderr and "not proven optimal" in proc.stderr


def test_existing_output_survives_a_failed_run(tmp_path):
    out = tmp_path / "sim"
    assert run("simulate", "--points", "1", "--steps", "5", "--out", str(out)).returncode == 0
    before = (out / "trajectories.parquet").read_bytes()
    assert (
        run("simulate", "--points", "1", "--steps", "5", "--dropout", "9", "--out", str(out)).returncode == 2
    )
    assert (out / "trajectories.parquet").read_bytes() == before


@pytest.fixture(scope="module")
def dqn_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("dqn")
    proc = run("train-dqn", "--episodes", "4", "--seed", "1", "--out", str(root / "dqn"))
    assert proc.returncode == 0, proc.stderr
    return root / "dqn"


def test_train_dqn_and_evaluate_any_policy(dqn_folder, tmp_path):
    for name in ("model.json", "weights.pt", "learning_curve.png"):
        assert (dqn_folder / name).exists()
    meta = json.loads((dqn_folder / "model.json").read_text())
    assert meta["kind"] == "mpcq-dqn" and len(meta["metrics"]["returns"]) == 4
    assert meta["metrics"]["eval_episodes"] == [0, 4]
    proc = run("evaluate", str(dqn_folder), "--out", str(tmp_path / "eval"))
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["schema"] == "mpcq-evaluation/1"
    loop = ClosedLoopReport.from_dict(report["closed_loop"])
    assert list(loop.nominal.yardsticks) == ["reward-matched MPC N=3", "paper-weights MPC N=3"]
    assert loop.at(1).feasible == 1.0 and loop.dropout_ratio is not None
    for name in ("report.md", "closed_loop.png", "closed_loop_dropout.png"):
        assert (tmp_path / "eval" / name).exists()
    assert_clean_failure(
        run("evaluate", str(dqn_folder), "--data", str(tmp_path / "x.parquet")), "no MPC law"
    )


@pytest.mark.parametrize(
    "args,words",
    [
        (["train-dqn", "--loss", "huber"], "loss must be cdqn or dqn"),
        (["train-dqn", "--dropout", "1.5"], "dropout must be a probability"),
        (["transfer", "map", "DQN", "--O", "1,2"], "O must be 2x2"),
        (["transfer", "map", "DQN", "--O", "1,0;0"], "rows of equal length"),
        (["transfer", "map", "DQN", "--target", "paper-skewed", "--O", "1,0.5;-0.5,1"], "eigenvalues of H_o"),
        (["transfer", "map", "DQN", "--O", "1,2;2,4"], "singular"),
        (["transfer", "finetune", "DQN", "--seeds", "0"], "must be >= 1"),
    ],
)
def test_bad_dqn_and_transfer_arguments_exit_2(dqn_folder, args, words):
    assert_clean_failure(run(*[str(dqn_folder) if a == "DQN" else a for a in args]), words)


def test_transfer_map_and_finetune(dqn_folder, tmp_path):
    proc = run("transfer", "map", str(dqn_folder), "--out", str(tmp_path / "map"))
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "map" / "zero_shot.json").read_text())
    assert report["check"]["similar"] and report["check"]["exact_snap"]
    assert report["cost_ratio"] == pytest.approx(1.0, rel=1e-9)  # Lemma 1, invariant O
    assert report["schema"] == "mpcq-zero-shot/1"
    for name in ("transfer_closed_loop.png", "alphabets.png", "zero_shot.md"):
        assert (tmp_path / "map" / name).exists()
    proc = run(
        "transfer", "finetune", str(dqn_folder), "--episodes", "2", "--seeds", "1", "--allow-nonsimilar",
        "--out", str(tmp_path / "ft"),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "not O H O⁻¹" in proc.stdout  # the warning is shown, not hidden
    ft = json.loads((tmp_path / "ft" / "finetune.json").read_text())
    assert ft["schema"] == "mpcq-finetune/1"
    assert set(ft["summary"]) == {"transferred", "random"} and ft["eval_episodes"] == [0, 2]
    for name in ("finetune_random.png", "finetune_transferred.png", "finetune_curves.png", "finetune.md"):
        assert (tmp_path / "ft" / name).exists()


def test_reproduce_quick_writes_every_figure_and_the_report(tmp_path):
    proc = run("reproduce", "--quick", "--out", str(tmp_path / "fig"))
    assert proc.returncode == 0, proc.stderr
    numbers = json.loads((tmp_path / "fig" / "numbers.json").read_text())
    assert numbers["schema"] == "mpcq-reproduce/2"
    assert numbers["command"] == "mpcq reproduce --quick" and numbers["package_version"] == __version__
    expected = {
        "1a",
        "1b",
        "partition",
        "2a",
        "2b",
        "3a",
        "3b",
        "4a",
        "4b",
        "5a",
        "5b",
        "6a",
        "6b",
        "6curves",
        "Q",
    }
    assert set(numbers["figures"]) == expected
    for name in numbers["figures"].values():
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    text = (tmp_path / "fig" / "report.md").read_text()
    assert "90.7 %" in text and "94.1 %" in text and "mean nothing" in text


def test_generate_measured_and_train_on_estimates_at_the_datasets_horizon(tmp_path):
    """``mpcq generate --measure`` writes ``x_hat``; ``train-surrogate --state estimate`` trains on it,
    on the dataset's scenario and at its horizon (N = 2; neither repeated); a contradicting
    ``--horizon`` is refused."""
    data = tmp_path / "measured.parquet"
    proc = run("generate", "--n", "300", "--scenario", "chain3", "--horizon", "2", "--steps", "15",
               "--measure", "1,0,0", "--measurement-noise", "4e-4", "--process-noise", "1e-4",
               "--out", str(data))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "x_hat" in pd.read_parquet(data).columns
    out = tmp_path / "sur"
    proc = run("train-surrogate", "--data", str(data), "--hidden", "16",
               "--epochs", "2", "--state", "estimate", "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((out / "model.json").read_text())
    assert meta["training"]["state"] == "estimate" and meta["horizon"] == 2
    assert meta["scenario"]["name"] == "chain3"
    proc = run("train-surrogate", "--data", str(data), "--scenario", "chain3", "--horizon", "3")
    assert_clean_failure(proc, "labels for horizon N=2, not N=3")
