"""Where mpcq puts things by default, and the defaults the command line uses: in one place.

Paths are relative to the working directory, as a user runs ``mpcq`` from a project folder.

Examples
--------
>>> from mpcq.apps.paths import dataset_path, surrogate_path
>>> str(dataset_path("paper", 3, "train")), str(dataset_path("paper", 3, "test", dropout=1))
('datasets/paper-N3-train.parquet', 'datasets/paper-N3-test-dropout1.parquet')
>>> str(surrogate_path("paper", 3))
'surrogates/paper-N3-default'
"""

from __future__ import annotations

from pathlib import Path

from mpcq.data.config import DEFAULT_TRAIN_PERTURB

__all__ = [
    "DATASETS",
    "DEFAULT_TIME_LIMIT_S",
    "RESULTS",
    "SURROGATES",
    "bench_dir",
    "dataset_path",
    "dqn_path",
    "results_dir",
    "surrogate_path",
]

DATASETS = Path("datasets")  #: generated datasets
SURROGATES = Path("surrogates")  #: trained policies (surrogates and DQNs)
RESULTS = Path("benchmarks") / "results"  #: reports and figures
#: Seconds per MPC solve on the command line (``--time-limit``; 0 for none): long horizons can take
#: hours, and a solve that hits the limit says so (status ``time_limit``), never ``optimal``.
DEFAULT_TIME_LIMIT_S = 10.0


def dataset_path(
    scenario: str,
    horizon: int,
    split: str,
    perturb: float | None = None,
    dropout: int = 0,
    measured: bool = False,
) -> Path:
    """``datasets/<scenario>-N<h>-<split>[-perturb<σ>][-dropout<k>][-measured].parquet``; σ only
    when it is not the split's default (:func:`mpcq.data.config.train_split_config`,
    :func:`~mpcq.data.config.test_split_config`); ``measured`` for a dataset with estimates."""
    name = f"{scenario}-N{horizon}-{split}"
    default_perturb = DEFAULT_TRAIN_PERTURB if split == "train" else 0.0
    if perturb is not None and perturb != default_perturb:
        name += f"-perturb{perturb:g}"
    if dropout:
        name += f"-dropout{dropout}"
    if measured:
        name += "-measured"
    return DATASETS / f"{name}.parquet"


def surrogate_path(scenario: str, horizon: int, arch: str = "default") -> Path:
    """``surrogates/<scenario>-N<h>-<arch>``: where ``mpcq train-surrogate`` writes a model."""
    return SURROGATES / f"{scenario}-N{horizon}-{arch}"


def dqn_path(scenario: str) -> Path:
    """``surrogates/<scenario>-dqn``: where ``mpcq train-dqn`` writes a model."""
    return SURROGATES / f"{scenario}-dqn"


def results_dir(name: str) -> Path:
    """``benchmarks/results/<name>``: the default report folder of a command."""
    return RESULTS / name


def bench_dir(horizons: list[int] | tuple[int, ...]) -> Path:
    """``benchmarks/results/bench-N<h1>-<h2>...``: ``mpcq bench``'s default report folder."""
    return results_dir("bench-N" + "-".join(map(str, horizons)))
