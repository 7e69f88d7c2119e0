"""mpcq.apps.pipeline and mpcq.apps.paths: one set of defaults, the same metadata whoever trains a model."""

import pytest

import mpcq.data as ds
from mpcq.apps.paths import bench_dir, dataset_path, surrogate_path
from mpcq.apps.pipeline import ensure_test_split, fit_surrogate
from mpcq.common.errors import MpcqInputError
from mpcq.learn.surrogate import TrainConfig


def test_generation_defaults_live_in_one_place():
    cfg = ds.GenerationConfig()
    assert cfg == ds.train_split_config() and (cfg.n, cfg.steps, cfg.perturb) == (10_000, 50, 0.02)
    test = ds.GenerationConfig(split="test")
    assert test == ds.test_split_config() and (test.n, test.steps, test.perturb) == (840, 70, 0.0)
    assert str(dataset_path("paper", 3, "train", 0.02)) == "datasets/paper-N3-train.parquet"
    assert str(dataset_path("paper", 3, "train", 0.05)) == "datasets/paper-N3-train-perturb0.05.parquet"
    assert str(surrogate_path("paper", 5, "paper")) == "surrogates/paper-N5-paper"
    assert str(bench_dir([1, 3])) == "benchmarks/results/bench-N1-3"


@pytest.mark.parametrize(
    "fields, words",
    [
        (dict(hidden=(0,)), "hidden must be positive"),
        (dict(epochs=0), "epochs must be an integer >= 1"),
        (dict(lr=-1.0), "lr must be > 0"),
        (dict(arch="huge"), "unknown architecture"),
        (dict(val_fraction=0.95), "val_fraction"),
    ],
)
def test_train_config_validates_when_built(fields, words):
    with pytest.raises(MpcqInputError, match=words):
        TrainConfig(**fields)


def test_a_fitted_surrogate_records_its_test_figures_and_latency(tmp_path):
    train = tmp_path / "train.parquet"
    ds.generate(ds.train_split_config(n=600, steps=10), train, workers=1)
    test = ensure_test_split("paper", 3, tmp_path / "test.parquet")
    assert ds.read_metadata(test)["rows"] == 840
    fit = fit_surrogate(train, TrainConfig(hidden=(16,), epochs=2), out=tmp_path / "model", test=test)
    metrics = fit.policy.meta["metrics"]
    assert metrics["test"]["rows"] == 840 and 0 <= metrics["test"]["optimal_aware_accuracy"] <= 1
    assert metrics["latency"]["single_median_us"] > 0 and (tmp_path / "model" / "model.json").exists()
    assert "test (optimal-aware)" in fit.to_markdown()
    with pytest.raises(MpcqInputError, match="not for 'paper-rotated'"):
        fit_surrogate(train, out=tmp_path / "x", scenario="paper-rotated")
