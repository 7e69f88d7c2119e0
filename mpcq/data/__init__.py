"""Layer ``data``: datasets of optimal moves, closed-loop MPC emulations written as typed Parquet
with provenance.

A dataset row is one step of one closed-loop emulation: the state pair ``(x_qs, x_ref)``, the
features, and the MPC's optimal first move (``label``, its alphabet index, and ``pattern``). Rows
are produced in *chunks* of trajectories; every trajectory draws its initial point, dropout masks and
perturbations from its own seeded generator, so the rows depend only on the configuration and the
seed, never on how many workers (or which Dask cluster) produced them.

Modules: :mod:`~mpcq.data.config` (what determines the rows), :mod:`~mpcq.data.generation` (the
rows of a chunk, by the closed-loop engine), :mod:`~mpcq.data.store` (Parquet with provenance,
reading back) and :mod:`~mpcq.data.runners` (in-process, worker processes, Dask; resumable).

Examples
--------
>>> import tempfile, pathlib, mpcq.data as ds
>>> out = pathlib.Path(tempfile.mkdtemp()) / "tiny.parquet"
>>> _ = ds.generate(ds.GenerationConfig(n=60, steps=20), out, workers=1)
>>> table, meta = ds.load_dataset(out, scenario="paper", horizon=3)
>>> table.num_rows, meta["horizon"], meta["alphabet"]["size"]
(60, 3, 25)
"""

from mpcq.data.config import (
    DEFAULT_TRAIN_PERTURB,
    FEATURES,
    PMSM_TRAIN_PERTURB,
    TEST_N,
    TEST_STEPS,
    TRAIN_N,
    TRAIN_STEPS,
    GenerationConfig,
    test_split_config,
    tracking_reference,
    train_split_config,
)
from mpcq.data.generation import generate_chunk, initial_points
from mpcq.data.runners import GenerationReport, auto_workers, generate
from mpcq.data.store import (
    SCHEMA_VERSION,
    info,
    load_dataset,
    merge_datasets,
    parts_dir,
    read_metadata,
    row_context,
    vectors,
)

__all__ = [
    "DEFAULT_TRAIN_PERTURB",
    "PMSM_TRAIN_PERTURB",
    "FEATURES",
    "SCHEMA_VERSION",
    "TEST_N",
    "TEST_STEPS",
    "TRAIN_N",
    "TRAIN_STEPS",
    "GenerationConfig",
    "GenerationReport",
    "auto_workers",
    "generate",
    "generate_chunk",
    "info",
    "initial_points",
    "load_dataset",
    "merge_datasets",
    "parts_dir",
    "read_metadata",
    "row_context",
    "test_split_config",
    "tracking_reference",
    "train_split_config",
    "vectors",
]
