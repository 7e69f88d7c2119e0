"""Surrogates: training reaches high accuracy fast, checkpoints round-trip, masks, bad files."""

import json

import numpy as np
import pytest

import mpcq
import mpcq.data as ds
from mpcq.common.errors import MpcqInputError
from mpcq.evaluate.evaluation import EvaluationReport
from mpcq.learn.features import FeatureMap
from mpcq.learn.surrogate import TrainConfig, load_surrogate, mirror_labels, train_surrogate
from mpcq.loop.protocol import ClosedLoopProtocol

#: a small, fast network (the default architecture's schedule with other widths and rates)
TINY = TrainConfig(hidden=(64, 64), epochs=40, lr=5e-3, batch=128, seed=0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("sur")
    train, test = root / "train.parquet", root / "test.parquet"
    ds.generate(ds.GenerationConfig(n=3000, steps=20, perturb=0.02), train, workers=1)
    ds.generate(ds.GenerationConfig(n=300, steps=25, split="test"), test, workers=1)
    policy, history = train_surrogate(train, TINY)
    policy.save(root / "model")
    return root, policy, history, test


def test_tiny_dataset_trains_to_high_accuracy(trained):
    root, policy, history, test = trained
    table, _ = ds.load_dataset(test)
    pred = policy.act_batch(ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref"))
    accuracy = (pred == table.column("label").to_numpy()).mean()
    assert accuracy >= 0.97, accuracy
    # the training's wall time is recorded, not judged here (a unit test on a shared host is no timer)
    assert history.seconds > 0 and len(history.loss) == len(history.val_accuracy) >= 1
    assert max(history.val_accuracy) >= 0.97


def test_training_is_deterministic(trained, tmp_path):
    root, policy, _, _ = trained
    again, _ = train_surrogate(root / "train.parquet", TINY)
    for (W1, b1), (W2, b2) in zip(policy.layers, again.layers, strict=True):
        np.testing.assert_array_equal(W1, W2)
        np.testing.assert_array_equal(b1, b2)


def test_save_load_identical_predictions(trained):
    root, policy, _, test = trained
    loaded = mpcq.load_surrogate(root / "model", scenario="paper")
    assert mpcq.load_policy(root / "model").meta["weights_sha256"] == loaded.meta["weights_sha256"]
    table, _ = ds.load_dataset(test)
    X, Xr = ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref")
    np.testing.assert_array_equal(policy.act_batch(X, Xr), loaded.act_batch(X, Xr))
    for i in range(0, len(X), 37):
        assert loaded.act(X[i], Xr[i]) == policy.act_batch(X[i : i + 1], Xr[i : i + 1])[0]
    meta = loaded.meta
    assert meta["scenario_fingerprint"] == mpcq.load_scenario("paper").fingerprint
    assert meta["features"] == ["e", "v", "qdir", "qres"] and meta["horizon"] == 3
    assert meta["dataset"]["rows"] == 3000 and "normalisation" in meta and "metrics" in meta


def test_numpy_and_torch_inference_agree(trained):
    import torch

    root, policy, _, test = trained
    table, _ = ds.load_dataset(test)
    X, Xr = ds.vectors(table, "x_qs"), ds.vectors(table, "x_ref")
    feats = (FeatureMap(policy.features, policy.scenario)(X, Xr) - policy.mean) / policy.scale
    with torch.no_grad():
        torch_labels = policy.torch_module().double()(torch.tensor(feats)).argmax(1).numpy()
    np.testing.assert_array_equal(torch_labels, policy.act_batch(X, Xr))


def test_masked_decisions_are_always_available(trained, paper):
    _, policy, _, _ = trained
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (400, 2))
    Xr = X + rng.normal(scale=0.05, size=(400, 2))
    masks = rng.random((400, 4)) > 0.4
    labels = policy.act_batch(X, Xr, available=masks)
    for i in range(400):
        assert paper.alphabet(masks[i]).contains(labels[i])
        assert policy.act(X[i], Xr[i], available=masks[i]) == labels[i]


def test_mirror_labels(paper):
    perm = mirror_labels(paper)
    al = paper.alphabet()
    np.testing.assert_allclose(al.directions[perm], -al.directions)
    assert perm[al.zero_label] == al.zero_label


def test_bad_checkpoints_are_refused(trained, tmp_path):
    root, policy, _, _ = trained
    with pytest.raises(MpcqInputError, match="not a surrogate checkpoint"):
        load_surrogate(tmp_path / "nothing")
    with pytest.raises(MpcqInputError, match="trained for scenario 'paper', not 'paper-rotated'"):
        load_surrogate(root / "model", scenario="paper-rotated")
    broken = tmp_path / "broken"
    policy.save(broken)
    data = bytearray((broken / "weights.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (broken / "weights.pt").write_bytes(bytes(data))
    with pytest.raises(MpcqInputError, match="does not match model.json"):
        load_surrogate(broken)
    (broken / "model.json").write_text("{not json")
    with pytest.raises(MpcqInputError, match="not valid JSON"):
        load_surrogate(broken)
    other = tmp_path / "other"
    policy.save(other)
    meta = json.loads((other / "model.json").read_text())
    meta["kind"] = "something-else"
    (other / "model.json").write_text(json.dumps(meta))
    with pytest.raises(MpcqInputError, match="not an mpcq surrogate"):
        load_surrogate(other)


def test_evaluate_report(trained):
    from mpcq.evaluate.evaluation import evaluate_policy

    root, policy, _, test = trained
    report = evaluate_policy(policy, test, root / "report", protocol=ClosedLoopProtocol(starts=4, steps=30))
    on = report.decisions["on_path"]
    assert on.optimal_aware_accuracy >= 0.97 and on.feasible == 1.0
    assert 0.9 < report.closed_loop.nominal.ratio < 1.2
    assert report.closed_loop.at(1).feasible == 1.0
    assert "exact MPC N=3" in report.closed_loop.nominal.yardsticks
    written = json.loads((root / "report" / "report.json").read_text())
    assert EvaluationReport.from_dict(written).to_markdown() == report.to_markdown()
    for name in ("report.json", "report.md", "confusion.png", "closed_loop.png", "closed_loop_dropout.png"):
        assert (root / "report" / name).stat().st_size > 0


def test_a_surrogate_trains_on_estimates_and_refuses_a_dataset_without_them(tmp_path):
    """``state='estimate'``: the features see the ``x_hat`` column (a measured dataset); a dataset
    without estimates is refused in one line."""
    measured, plain = tmp_path / "measured.parquet", tmp_path / "plain.parquet"
    common = dict(n=400, scenario="chain3", steps=20, perturb=0.0)
    noisy = dict(measure=[[1.0, 0.0, 0.0]], measurement_noise=1e-2, process_noise=1e-4)
    ds.generate(ds.GenerationConfig(**common, **noisy), measured, workers=1)
    ds.generate(ds.GenerationConfig(**common), plain, workers=1)
    small = dict(hidden=(16,), epochs=3, seed=0)
    on_estimates, history = train_surrogate(measured, TrainConfig(**small, state="estimate"))
    on_truth, _ = train_surrogate(measured, TrainConfig(**small))
    assert on_estimates.meta["training"]["state"] == "estimate"
    assert on_estimates.meta["dataset"]["measurement"]["Cm"] == [[1.0, 0.0, 0.0]]
    table, _ = ds.load_dataset(measured)
    x_hat, x_qs = ds.vectors(table, "x_hat"), ds.vectors(table, "x_qs")
    assert not np.allclose(x_hat, x_qs)  # noisy estimates: the two networks saw different inputs
    assert not np.array_equal(on_estimates.mean, on_truth.mean)  # standardised on other inputs
    with pytest.raises(MpcqInputError, match="no estimates"):
        train_surrogate(plain, TrainConfig(**small, state="estimate"))
    with pytest.raises(MpcqInputError, match="unknown state"):
        TrainConfig(state="measured")


def test_a_pmsm_drive_surrogate_decides_with_the_turning_model(tmp_path):
    """On pmsm-drive the default features include the step's Bd (the rotor angle's model): the
    policy takes it as MPC.solve does, refuses to decide without it, and drives the drive's loop."""
    from mpcq.evaluate.drives import simulate_pmsm_drive
    from mpcq.learn.forward import compiled_forward

    data = tmp_path / "pmsm.parquet"
    ds.generate(ds.GenerationConfig(n=800, scenario="pmsm-drive", steps=40), data, workers=1)
    policy, _ = train_surrogate(data, TrainConfig(hidden=(32,), epochs=5, seed=0))
    assert policy.features == ["x_qs", "u_prev", "Bd"] and policy.takes_model
    assert compiled_forward(policy).__class__.__name__ == "CompiledForward"  # the Bd term folded in
    table, _ = ds.load_dataset(data)
    context = ds.row_context(table, 3)
    X = ds.vectors(table, "x_qs")[:20]
    batch = policy.act_batch(X, u_prev=context["u_prev"][:20], Bd=context["Bd"][:20])
    rows = zip(X, context["u_prev"][:20], context["Bd"][:20], strict=True)
    single = [policy.act(x, u_prev=up, Bd=bd) for x, up, bd in rows]
    assert list(batch) == single
    with pytest.raises(MpcqInputError, match="pass `Bd`"):
        policy.act(X[0], u_prev=context["u_prev"][0])
    with pytest.raises(MpcqInputError, match=r"`Bd` must be \(2, 3\)"):
        policy.act(X[0], u_prev=context["u_prev"][0], Bd=np.zeros((3, 3)))
    with pytest.raises(MpcqInputError, match="`Bd` contains NaN"):
        policy.act(X[0], u_prev=context["u_prev"][0], Bd=np.full((2, 3), np.nan))
    with pytest.raises(MpcqInputError, match="one per decision"):
        policy.act_batch(X, u_prev=context["u_prev"][:20], Bd=context["Bd"][:19])
    result = simulate_pmsm_drive(3, periods=1, settle_periods=0, policy=policy)
    assert set(result.statuses) == {"policy"} and np.isfinite(result.summary()["thd_percent"])
    with pytest.raises(MpcqInputError, match="feature 'Bd'"):
        train_surrogate(data, TrainConfig(hidden=(8,), epochs=1, head="channels"))
    pytest.importorskip("onnx")
    from mpcq.deploy.onnx import export_onnx

    with pytest.raises(MpcqInputError, match="no ONNX form"):  # the graph takes no model input yet
        export_onnx(policy, tmp_path / "pmsm.onnx")
