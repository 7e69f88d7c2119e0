"""The CLI as a user runs it: a real subprocess, exit codes, one-line errors."""

import json
import subprocess
import sys

import pandas as pd
import pytest


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "mpcq", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def assert_clean_failure(proc, words):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert words in lines[0]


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
        ("rnotpd", "R must be positive definite"),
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
    ],
)
def test_bad_arguments_exit_2(args, words):
    assert_clean_failure(run(*args), words)


def test_existing_output_survives_a_failed_run(tmp_path):
    out = tmp_path / "sim"
    assert run("simulate", "--points", "1", "--steps", "5", "--out", str(out)).returncode == 0
    before = (out / "trajectories.parquet").read_bytes()
    assert (
        run("simulate", "--points", "1", "--steps", "5", "--dropout", "9", "--out", str(out)).returncode == 2
    )
    assert (out / "trajectories.parquet").read_bytes() == before
