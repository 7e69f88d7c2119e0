"""Datasets: schema, provenance, labels, determinism, resume, bad files, Dask."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import mpcq
import mpcq.data as ds
from mpcq.common.errors import MpcqInputError

SMALL = dict(n=1000, steps=5, perturb=0.0)  # 200 trajectories in 4 chunks


def rows_without_timing(path):
    return pq.read_table(path).drop_columns(["solve_time"])


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "small.parquet"
    ds.generate(ds.GenerationConfig(**{**SMALL, "perturb": 0.03}, dropout=1), out, workers=1)
    return out


def test_schema_and_metadata_round_trip(small, paper):
    table, meta = ds.load_dataset(small, scenario="paper", horizon=3)
    assert table.num_rows == 1000
    schema = table.schema
    assert schema.field("x_qs").type == pa.list_(pa.float64(), 2)
    assert schema.field("pattern").type == pa.list_(pa.int8(), 4)
    assert schema.field("mask").type == pa.list_(pa.bool_(), 4)
    assert {"trajectory", "step", "e", "v", "label", "cost", "status", "solve_time", "perturbed"} <= set(
        table.column_names
    )
    assert meta["schema_version"] == ds.SCHEMA_VERSION and meta["rows"] == 1000
    assert meta["scenario"] == paper.to_dict()
    assert meta["alphabet"]["size"] == 25 and meta["alphabet"]["zero_label"] == 12
    assert meta["solver"]["name"] == "exact" and meta["seed"] == 0
    assert set(meta["features"]) >= {"e", "v", "x_qs"}
    assert json.loads(pq.read_schema(small).metadata[b"mpcq"])["horizon"] == 3


def test_features_and_closed_loop_consistency(small, paper):
    table, _ = ds.load_dataset(small)
    x_qs, x_ref = ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref")
    np.testing.assert_allclose(ds.vectors(table, "e"), x_ref - x_qs)
    np.testing.assert_allclose(ds.vectors(table, "v"), x_ref @ ((paper.Phi - np.eye(2)) / paper.h).T)
    pattern, mask = ds.vectors(table, "pattern"), ds.vectors(table, "mask")
    assert np.all(pattern[~mask] == 0)
    onpath = ~table.column("perturbed").to_numpy()
    traj = table.column("trajectory").to_numpy()[onpath]
    xq, xr, pat = x_qs[onpath], x_ref[onpath], pattern[onpath]
    same = traj[1:] == traj[:-1]
    np.testing.assert_allclose(xq[1:][same], (xq[:-1] @ paper.Ad.T + pat[:-1] @ paper.Bd.T)[same], atol=1e-12)
    np.testing.assert_allclose(xr[1:][same], (xr[:-1] @ paper.Phi.T)[same], atol=1e-12)
    # initial points: in the unit disk, with x_qs = x_ref at step 0
    first = table.column("step").to_numpy()[onpath] == 0
    assert np.all(np.linalg.norm(xr[first], axis=1) <= 1) and np.allclose(xq[first], xr[first])


def test_labels_recheck_against_enumerate(small, paper):
    table, _ = ds.load_dataset(small)
    rng = np.random.default_rng(0)
    rows = rng.choice(table.num_rows, 150, replace=False)
    x_qs, x_ref, mask = (ds.vectors(table, c) for c in ("x_qs", "x_ref", "mask"))
    labels, costs = table.column("label").to_numpy(), table.column("cost").to_numpy()
    ref = mpcq.MPC(paper, 3, solver="enumerate")
    for i in rows:
        sol = ref.solve(x_qs[i], x_ref[i], available=mask[i])
        assert sol.first == labels[i]
        assert sol.cost == pytest.approx(costs[i], rel=1e-12)


def test_same_seed_same_rows_and_other_seed_other_rows(tmp_path):
    a, b, c = (tmp_path / f"{k}.parquet" for k in "abc")
    ds.generate(ds.GenerationConfig(**SMALL), a, workers=1)
    ds.generate(ds.GenerationConfig(**SMALL), b, workers=2)  # worker processes: same rows
    ds.generate(ds.GenerationConfig(**SMALL, seed=1), c, workers=1)
    assert rows_without_timing(a).equals(rows_without_timing(b))
    assert not rows_without_timing(a).equals(rows_without_timing(c))


def test_test_split_is_the_unit_circle(tmp_path):
    out = tmp_path / "test.parquet"
    ds.generate(ds.GenerationConfig(n=ds.TEST_N, steps=ds.TEST_STEPS, split="test"), out)
    table, meta = ds.load_dataset(out)
    assert table.num_rows == 840 and meta["split"] == "test"
    starts = ds.vectors(table, "x_ref")[table.column("step").to_numpy() == 0]
    assert len(starts) == 12
    np.testing.assert_allclose(np.linalg.norm(starts, axis=1), 1.0)
    angles = np.sort(np.mod(np.arctan2(starts[:, 1], starts[:, 0]), 2 * np.pi))
    np.testing.assert_allclose(np.diff(angles), 2 * np.pi / 12)


def test_resume_after_interruption_gives_the_same_dataset(tmp_path):
    whole, cut = tmp_path / "whole.parquet", tmp_path / "cut.parquet"
    ds.generate(ds.GenerationConfig(**SMALL), whole, workers=1)
    calls = []

    def interrupt_after_two_chunks(done, total):
        calls.append(done)
        if len(calls) == 3:  # initial call + two finished chunks
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ds.generate(ds.GenerationConfig(**SMALL), cut, workers=1, progress=interrupt_after_two_chunks)
    assert not cut.exists()
    assert len(list(ds.parts_dir(cut).glob("part-*.parquet"))) == 2
    with pytest.raises(MpcqInputError, match="resume=True"):
        ds.generate(ds.GenerationConfig(**SMALL), cut, workers=1)
    with pytest.raises(MpcqInputError, match="different configuration"):
        ds.generate(ds.GenerationConfig(**SMALL, seed=5), cut, workers=1, resume=True)
    report = ds.generate(ds.GenerationConfig(**SMALL), cut, workers=1, resume=True)
    assert report.chunks_reused == 2
    assert rows_without_timing(whole).equals(rows_without_timing(cut))
    assert not ds.parts_dir(cut).exists()


def test_killed_cli_run_leaves_no_output_and_resumes(tmp_path):
    out = tmp_path / "big.parquet"
    cmd = [
        sys.executable,
        "-m",
        "mpcq",
        "generate",
        "--n",
        "40000",
        "--steps",
        "5",
        "--horizon",
        "5",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    parts = ds.parts_dir(out)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(parts.glob("part-*.parquet"))) < 2:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    finished = len(list(parts.glob("part-*.parquet")))
    assert finished >= 2
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "resumed" in res.stdout
    table, meta = ds.load_dataset(out)
    assert table.num_rows == 40000 and meta["rows"] == 40000


def test_bad_files_are_refused_clearly(tmp_path, small):
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"not parquet at all" * 10)
    with pytest.raises(MpcqInputError, match="not a readable Parquet file"):
        ds.load_dataset(junk)
    foreign = tmp_path / "foreign.parquet"
    pq.write_table(pa.table({"a": [1, 2]}), foreign)
    with pytest.raises(MpcqInputError, match="not an mpcq dataset"):
        ds.load_dataset(foreign)
    with pytest.raises(MpcqInputError, match="does not exist"):
        ds.load_dataset(tmp_path / "missing.parquet")
    with pytest.raises(MpcqInputError, match="generated for scenario 'paper', not for 'paper-rotated'"):
        ds.load_dataset(small, scenario="paper-rotated")
    with pytest.raises(MpcqInputError, match="horizon N=3, not N=5"):
        ds.load_dataset(small, horizon=5)
    truncated = tmp_path / "truncated.parquet"
    truncated.write_bytes(small.read_bytes()[: small.stat().st_size // 2])
    with pytest.raises(MpcqInputError, match="not a readable Parquet file"):
        ds.load_dataset(truncated)


def test_dask_local_cluster_matches_local_run(tmp_path):
    pytest.importorskip("distributed")
    local, dask = tmp_path / "local.parquet", tmp_path / "dask.parquet"
    ds.generate(ds.GenerationConfig(**SMALL), local, workers=1)
    ds.generate(ds.GenerationConfig(**SMALL), dask, scheduler="local")
    assert rows_without_timing(local).equals(rows_without_timing(dask))


def test_large_datasets_are_partitioned(tmp_path, monkeypatch):
    monkeypatch.setattr(mpcq.data.store, "SINGLE_FILE_ROWS", 500)
    out = tmp_path / "parts.parquet"
    ds.generate(ds.GenerationConfig(**SMALL), out, workers=1)
    assert out.is_dir() and len(list(out.glob("part-*.parquet"))) == 4
    table, meta = ds.load_dataset(out, scenario="paper")
    assert table.num_rows == 1000 and meta["rows"] == 1000


def test_unsolved_rows_are_dropped_or_kept(tmp_path, paper):
    cfg = dict(n=64, steps=1, horizon=12, time_limit=1e-5)
    dropped = ds.generate(ds.GenerationConfig(**cfg), tmp_path / "d.parquet", workers=1)
    kept = ds.generate(ds.GenerationConfig(**cfg, keep_unsolved=True), tmp_path / "k.parquet", workers=1)
    table, _ = ds.load_dataset(tmp_path / "k.parquet")
    status = np.array(table.column("status").to_pylist())
    labels = table.column("label").to_numpy()
    assert kept.rows == 64 and dropped.rows == 64 - dropped.dropped
    assert np.all(labels[status != "optimal"] == -1) and np.all(labels[status == "optimal"] >= 0)
    assert kept.dropped == int((status != "optimal").sum())


def test_cli_generate_and_info(tmp_path):
    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "mpcq", *args], capture_output=True, text=True, cwd=tmp_path, timeout=300
        )

    res = run("generate", "--n", "300", "--steps", "10")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "datasets" / "paper-N3-train.parquet").exists()
    info = run("dataset", "info", "datasets/paper-N3-train.parquet")
    assert info.returncode == 0 and "label histogram" in info.stdout and "300 from 15" in info.stdout
    for args, words in [
        (("generate", "--n", "0"), "--n must be a positive integer"),
        (("generate", "--split", "val"), "--split must be train or test"),
        (("generate", "--dropout", "4"), "cannot drop 4 of 4"),
        (("generate", "--out", "x.csv"), "must end in .parquet"),
        (("dataset", "info", "nope.parquet"), "does not exist"),
    ]:
        res = run(*args)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert words in res.stderr


def test_a_measured_dataset_carries_a_kalman_filters_estimates(tmp_path):
    """``measure``: rows carry ``x_hat``, the filter from each trajectory's start on
    ``y = Cm x_qs + v`` (the trajectory's own noise stream), replayed here by hand; the process
    noise pushes the true state; labels stay the MPC's moves at the true state."""
    sc = mpcq.load_scenario("chain3")
    Cm, V, W = [[1.0, 0.0, 0.0]], 4e-4, 1e-4
    config = ds.GenerationConfig(
        n=600, scenario="chain3", steps=20, perturb=0.02, measure=Cm, measurement_noise=V, process_noise=W
    )
    out = tmp_path / "measured.parquet"
    ds.generate(config, out, workers=1)
    table, meta = ds.load_dataset(out)
    assert meta["measurement"]["Cm"] == Cm and meta["measurement"]["measurement_noise"] == V
    assert meta["process_noise"] == W
    onpath = ~table.column("perturbed").to_numpy()
    traj = table.column("trajectory").to_numpy()
    x_qs, x_hat, pattern = (ds.vectors(table, c) for c in ("x_qs", "x_hat", "pattern"))
    observer = mpcq.Observer.kalman(sc, Cm, W, V)
    for t in (0, 7):
        rows = onpath & (traj == t)
        obs = observer.with_prior(x_qs[rows][0])
        rng = np.random.default_rng([0, 0, t, 2])  # the trajectory's measurement stream
        for x, estimate, u in zip(x_qs[rows], x_hat[rows], pattern[rows], strict=True):
            y = np.asarray(Cm) @ x + np.sqrt(V) * rng.standard_normal(1)
            np.testing.assert_allclose(obs.correct(y), estimate, rtol=1e-12, atol=1e-14)
            obs.predict(u)
    # the perturbed rows keep their step's estimate error
    np.testing.assert_allclose((x_qs - x_hat)[~onpath], (x_qs - x_hat)[onpath], atol=1e-12)
    # the plant is pushed by N(0, W) per state and step
    xq, pat, same = x_qs[onpath], pattern[onpath], traj[onpath][1:] == traj[onpath][:-1]
    residual = (xq[1:] - xq[:-1] @ sc.Ad.T - pat[:-1] @ sc.Bd.T)[same]
    assert np.std(residual) == pytest.approx(np.sqrt(W), rel=0.15)
    # the labels are the MPC's at the true state
    mpc = mpcq.MPC(sc, 3)
    x_ref, labels = ds.vectors(table, "x_ref"), table.column("label").to_numpy()
    for i in range(0, table.num_rows, 97):
        assert mpc.solve(x_qs[i], x_ref[i]).first == labels[i]


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        (dict(measure=[[1.0, 0.0, 0.0]]), "needs `measurement_noise` > 0"),
        (dict(measure=[[1.0, 0.0]], measurement_noise=1e-4), "must have n=3 columns"),
        (dict(measurement_noise=1e-4), "needs `measure`"),
        (dict(process_noise=float("nan")), "must be a variance"),
    ],
)
def test_bad_measurements_are_refused_in_one_line(fields, words):
    with pytest.raises(MpcqInputError, match=words):
        ds.GenerationConfig(n=10, scenario="chain3", **fields)
    with pytest.raises(MpcqInputError, match="not observable"):
        ds.GenerationConfig(n=10, measure=[[1.0, 0.0]], measurement_noise=1e-4)  # paper: Ad = I


def test_a_pmsm_drive_dataset_carries_its_rotor_angle_and_model(tmp_path):
    """pmsm-drive rows: each trajectory at its own rotor angle, turning by ω τ per step; ``Bd`` the
    row's solve stages Bd(θ + j ω τ); the plant steps with the first; labels the MPC's with them."""
    from mpcq.core.scenarios.pmsm_drive import PMSM, pmsm_model

    sc = mpcq.load_scenario("pmsm-drive")
    out = tmp_path / "pmsm.parquet"
    ds.generate(ds.GenerationConfig(n=400, scenario="pmsm-drive", steps=20), out, workers=1)
    table, meta = ds.load_dataset(out)
    assert meta["perturb"] == ds.PMSM_TRAIN_PERTURB and "rotor angles uniform" in meta["initial_points"]
    angle, traj = table.column("angle").to_numpy(), table.column("trajectory").to_numpy()
    context = ds.row_context(table, 3)
    turn = PMSM.omega * PMSM.tau
    stages = pmsm_model(PMSM, (angle[:, None] + turn * np.arange(3)).ravel()).reshape(-1, 3, 2, 3)
    np.testing.assert_allclose(context["Bd"], stages, rtol=1e-12, atol=1e-9)
    onpath = ~table.column("perturbed").to_numpy()
    x, u, a = ds.vectors(table, "x_qs")[onpath], ds.vectors(table, "pattern")[onpath], angle[onpath]
    same = traj[onpath][1:] == traj[onpath][:-1]
    np.testing.assert_allclose(np.diff(a)[same], turn, rtol=1e-9)
    first = pmsm_model(PMSM, a)
    stepped = x[:-1] @ sc.Ad.T + np.einsum("bij,bj->bi", first[:-1], u[:-1]) + sc.w
    np.testing.assert_allclose(x[1:][same], stepped[same], rtol=1e-12, atol=1e-9)
    mpc = mpcq.MPC(sc, 3)
    labels, X = table.column("label").to_numpy(), ds.vectors(table, "x_qs")
    for i in range(0, table.num_rows, 37):
        row = {key: value[i] for key, value in context.items()}  # reference, u_prev, Bd
        sol = mpc.solve(X[i], **row)
        assert sol.first == labels[i]
