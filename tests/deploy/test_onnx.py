"""ONNX export (mpcq.deploy.onnx, `mpcq export`) and the compiled forward pass behind MLPPolicy.act."""

import itertools
import sys
import warnings

import numpy as np
import onnx
import pytest
import torch
from typer.testing import CliRunner

import mpcq
import mpcq.data as ds
from mpcq.cli import app, main
from mpcq.common.errors import MpcqInputError
from mpcq.core.policy import Policy
from mpcq.deploy.onnx import OnnxPolicy, check_export, export_onnx, label_supports
from mpcq.learn.checkpoint import checkpoint_header
from mpcq.learn.features import default_features
from mpcq.learn.forward import compiled_forward
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.network import build_network, network_layers
from mpcq.learn.rl.dqn import q_policy
from mpcq.learn.surrogate import TrainConfig, train_surrogate
from mpcq.learn.transfer import map_policy, transfer_target

from ..helpers import random_scenario

#: a tiny surrogate: the default features (the nearest direction among them), few epochs
TINY = TrainConfig(hidden=(32, 32), epochs=4, lr=1e-2, batch=256, seed=0)
ALL_MASKS = [np.array(bits, bool) for bits in itertools.product([0, 1], repeat=4)]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    train, test = root / "train.parquet", root / "test.parquet"
    ds.generate(ds.GenerationConfig(n=1000, steps=20, perturb=0.02), train, workers=1)
    ds.generate(ds.test_split_config(), test, workers=1)  # the paper's test split, 840 rows
    policy, _ = train_surrogate(train, TINY)
    policy.save(root / "model")
    table, _ = ds.load_dataset(test)
    return root, policy, ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref")


@pytest.fixture(scope="module")
def exported(trained):
    root, policy, _, _ = trained
    return export_onnx(policy, root / "model" / "model.onnx", provenance={"source": str(root / "model")})


@pytest.fixture(scope="module")
def dqn(paper):
    torch.manual_seed(0)
    return q_policy(build_network(4, [16], len(paper.alphabet())), paper, 16)


def states(count, n=2, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (count, n))
    return X, X + rng.normal(scale=0.05, size=(count, n))


def test_the_graph_passes_the_checker_and_documents_itself(exported, trained):
    model = onnx.load(exported)
    onnx.checker.check_model(model, full_check=True)
    assert [i.name for i in model.graph.input] == ["x_qs", "x_ref", "available"]
    assert [o.name for o in model.graph.output] == ["label", "logits"]
    assert model.opset_import[0].version == 17
    props = {p.key: p.value for p in model.metadata_props}
    policy = trained[1]
    assert props["schema"] == "mpcq-onnx/1" and props["kind"] == "surrogate" and props["horizon"] == "3"
    assert props["scenario_fingerprint"] == policy.scenario.fingerprint
    assert props["source_weights_sha256"] == policy.meta["weights_sha256"]
    assert props["label_set"] == "directions" and "qdir" in props["features"]


def test_onnxruntime_picks_the_python_labels_on_the_test_split_and_under_every_mask(exported, trained):
    _, policy, X, Xr = trained
    onnx_policy = OnnxPolicy(exported)
    labels, logits = onnx_policy.run(X, Xr)
    assert np.array_equal(labels, policy.act_batch(X, Xr))  # the raw float64 rows, all 840
    np.testing.assert_allclose(logits, policy.logits(X, Xr), rtol=1e-5, atol=1e-5)
    for mask in ALL_MASKS:  # the empty one too: only the zero direction is left
        want = policy.act_batch(X, Xr, available=mask)
        assert np.array_equal(onnx_policy.act_batch(X, Xr, available=mask), want), mask
    per_row = np.array(ALL_MASKS)[np.arange(len(X)) % 16]
    assert np.array_equal(onnx_policy.act_batch(X, Xr, per_row), policy.act_batch(X, Xr, per_row))


@pytest.mark.parametrize("name", ["paper", "binary-neuromimetic", "npc-drive"])
def test_the_mask_table_reproduces_the_masked_alphabets(name):
    sc = mpcq.load_scenario(name)
    supports, per_label = label_supports(sc)
    for bits in itertools.product([False, True], repeat=sc.m):
        mask = np.array(bits)
        reachable = [k for k, rows in enumerate(per_label) if any(not supports[r][~mask].any() for r in rows)]
        assert reachable == sc.alphabet(mask if not mask.all() else None).labels.tolist(), bits


def test_a_dqn_exports_in_every_precision_and_opset(dqn, tmp_path):
    assert check_export(dqn, export_onnx(dqn, tmp_path / "dqn.onnx")) == {
        "states": 2000,
        "seed": 0,
        "agreement": 1.0,
        "masked_agreement": 1.0,
    }
    for opset, precision in ((13, "float64"), (18, "float32")):
        path = export_onnx(dqn, tmp_path / f"dqn-{opset}.onnx", opset=opset, precision=precision)
        assert check_export(dqn, path)["masked_agreement"] >= 0.999
    path = export_onnx(dqn, tmp_path / "nomask.onnx", mask=False)
    assert [i.name for i in onnx.load(path).graph.input] == ["x_qs", "x_ref"]
    with pytest.raises(MpcqInputError, match="without the channel mask"):
        OnnxPolicy(path).act([0.0, 0.0], [0.1, 0.0], [1, 0, 1, 1])
    with pytest.raises(MpcqInputError, match="opset must be an integer from 13"):
        export_onnx(dqn, tmp_path / "old.onnx", opset=9)
    with pytest.raises(MpcqInputError, match="precision must be one of"):
        export_onnx(dqn, tmp_path / "half.onnx", precision="float16")


def test_mapped_policies_export_with_the_same_moves_or_are_refused(trained, paper, tmp_path):
    policy = trained[1]
    X, Xr = states(800)
    X, Xr = X.astype(np.float32).astype(float), Xr.astype(np.float32).astype(float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # paper-skewed is no similarity: a heuristic, still a graph
        skewed = map_policy(policy, [[1, 0.5], [-0.5, 1]], "paper-skewed", allow_nonsimilar=True)
    rotated = map_policy(policy, [[0, 1], [-1, 0]], "paper-rotated")
    for mapped in (rotated, skewed):  # B_o = B and B_o = O B
        onnx_policy = OnnxPolicy(export_onnx(mapped, tmp_path / f"{mapped.scenario.name}.onnx"))
        assert onnx_policy.scenario.name == mapped.scenario.name and "transfer" in onnx_policy.meta
        for mask in ALL_MASKS:
            want = mapped.act_batch(X, Xr, available=mask)
            assert np.array_equal(onnx_policy.act_batch(X, Xr, available=mask), want), mask
    stretch = np.diag([2.0, 1.0])  # a similarity that does not map the direction grid onto itself
    target = transfer_target(
        paper, stretch, stretch @ paper.H @ np.linalg.inv(stretch), name="paper-stretched"
    )
    with pytest.raises(MpcqInputError, match="no label permutation; export the source policy"):
        export_onnx(map_policy(policy, stretch, target), tmp_path / "stretched.onnx")
    with pytest.raises(MpcqInputError, match="not a learned network"):
        export_onnx(mpcq.MPC(paper, 2), tmp_path / "mpc.onnx")


def test_previous_patterns_feed_the_graph_and_step_limits_block_labels(tmp_path):
    sc = mpcq.load_scenario("npc-drive")  # tracking, switching terms, |Δu| <= 1, labels = patterns
    features = default_features(sc)
    assert features == ["x_qs", "u_prev"]
    torch.manual_seed(1)
    layers = network_layers(build_network(sc.n + sc.m, [32], len(sc.alphabet())))
    meta = {**checkpoint_header("mpcq-surrogate", sc), "horizon": 2, "features": features}
    policy = MLPPolicy(sc, layers, np.zeros(sc.n + sc.m), np.ones(sc.n + sc.m), features, meta)
    onnx_policy = OnnxPolicy(export_onnx(policy, tmp_path / "drive.onnx"))
    assert onnx_policy._inputs == ["x_qs", "available", "u_prev"]
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (400, sc.n)).astype(np.float32).astype(float)
    up = sc.alphabet().patterns[rng.integers(0, len(sc.alphabet()), 400)]
    masks = rng.random((400, sc.m)) > 0.3
    got = onnx_policy.act_batch(X, None, masks, u_prev=up)
    assert np.array_equal(got, policy.act_batch(X, None, masks, u_prev=up))
    assert np.all(np.abs(sc.alphabet().patterns[got] - up) <= 1)
    assert onnx_policy.act(X[0], u_prev=up[0]) == policy.act(X[0], u_prev=up[0])


def test_load_policy_loads_an_onnx_file_as_a_policy(exported, trained, tmp_path):
    _, policy, X, Xr = trained
    loaded = mpcq.load_policy(exported)
    assert isinstance(loaded, Policy) and loaded.kind == "surrogate" and loaded.horizon == 3
    assert mpcq.load_surrogate(exported, "paper").scenario.fingerprint == policy.scenario.fingerprint
    mask = np.array([1, 0, 1, 1], bool)
    for i in range(0, len(X), 97):
        assert loaded.act(X[i], Xr[i], mask) == policy.act(X[i], Xr[i], mask)
        assert np.array_equal(loaded.act_pattern(X[i], Xr[i], mask), policy.act_pattern(X[i], Xr[i], mask))
    with pytest.raises(MpcqInputError, match="not 'paper-rotated'"):
        mpcq.load_policy(exported, "paper-rotated")
    with pytest.raises(MpcqInputError, match="is a surrogate policy, not a dqn"):
        mpcq.load_policy(exported, kinds=("dqn",))
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(MpcqInputError, match="not a readable ONNX model"):
        mpcq.load_policy(tmp_path / "junk.onnx")
    with pytest.raises(MpcqInputError, match="NaN"):
        loaded.act([np.nan, 0.0], [0.0, 0.0])


def test_cli_export_writes_next_to_the_model_and_checks_the_file(trained):
    root = trained[0]
    result = CliRunner().invoke(app, ["export", str(root / "model"), "--target", "paper-rotated"])
    assert result.exit_code == 0, result.output
    assert (root / "model" / "model-paper-rotated.onnx").exists()
    assert "agrees with the Python policy on 100.00% of 2000 random states" in result.output


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["export", "{root}/missing"], "is not a policy folder"),
        (["export", "{root}/model", "--format", "tflite"], "unknown --format 'tflite'; choose onnx"),
        (["export", "{root}/model", "--out", "{root}/train.parquet/model.onnx"], "cannot"),
        (["export", "{root}/model", "--opset", "7"], "opset must be an integer from 13"),
    ],
)
def test_cli_export_bad_input_exits_2_with_one_line(trained, monkeypatch, capsys, args, words):
    root = trained[0]
    monkeypatch.setattr(sys, "argv", ["mpcq", *(a.format(root=root) for a in args)])
    with pytest.raises(SystemExit) as exit_:
        main()
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0], err


def test_the_compiled_act_gives_the_numpy_labels(trained, dqn):
    policy = trained[1]
    X, Xr = states(3000, seed=5)
    masks = np.random.default_rng(6).random((3000, 4)) > 0.3
    for pol in (policy, dqn):
        assert compiled_forward(pol) is not None  # the kernel takes both: no silent fallback
        assert [pol.act(X[i], Xr[i]) for i in range(3000)] == pol.act_batch(X, Xr).tolist()
        singles = [pol.act(X[i], Xr[i], masks[i]) for i in range(3000)]
        assert singles == pol.act_batch(X, Xr, available=masks).tolist()
    assert policy.act(list(X[0]), tuple(Xr[0])) == policy.act(X[0], Xr[0])
    assert policy.act(X[:, 0][:2], Xr[:, 1][:2]) == policy.act_batch(X[:2, 0][None], Xr[:2, 1][None])[0]
    for bad, words in (
        ([np.nan, 0.0], "x_qs contains NaN"),
        ([1.0, 2.0, 3.0], r"shape \(2,\)"),
        ("ab", "numbers"),
    ):
        with pytest.raises(MpcqInputError, match=words):
            policy.act(bad, [0.0, 0.0])
    with pytest.raises(MpcqInputError, match="x_ref contains NaN"):
        policy.act([0.0, 0.0], [0.0, np.inf])


def test_a_drifting_scenario_with_every_linear_feature_exports_and_compiles(tmp_path):
    sc = random_scenario(3, n=3, m=4, integer_b=True)  # A != 0: x_qs joins the default features
    features = ["x_ref", *default_features(sc)]
    assert "x_qs" in features and "qdir" in features
    width = 3 * len(features)
    torch.manual_seed(2)
    layers = network_layers(build_network(width, [24, 24], len(sc.alphabet())))
    meta = {**checkpoint_header("mpcq-surrogate", sc), "horizon": 2, "features": features}
    rng = np.random.default_rng(3)
    policy = MLPPolicy(sc, layers, rng.normal(size=width), rng.uniform(0.5, 2, width), features, meta)
    X, Xr = states(1000, n=3, seed=4)
    assert check_export(policy, export_onnx(policy, tmp_path / "drift.onnx"), X=X, Xr=Xr) == {
        "states": 1000,
        "seed": 0,
        "agreement": 1.0,
        "masked_agreement": 1.0,
    }
    assert [policy.act(X[i], Xr[i]) for i in range(1000)] == policy.act_batch(X, Xr).tolist()
