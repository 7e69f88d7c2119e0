"""Datasets on disk: the Arrow schema, Parquet with the provenance in its schema metadata, part
files, and reading back with the checks that refuse a dataset made for another problem."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario

__all__ = [
    "META_KEY",
    "SCHEMA_VERSION",
    "SINGLE_FILE_ROWS",
    "arrow_schema",
    "info",
    "load_dataset",
    "merge_datasets",
    "parts_dir",
    "read_metadata",
    "row_context",
    "vectors",
]

#: Version of the column layout and metadata; bumped on any incompatible change.
SCHEMA_VERSION = 1

#: Parquet schema-metadata key holding the provenance JSON.
META_KEY = b"mpcq"

#: Above this many rows the output is a directory of part files instead of one file.
SINGLE_FILE_ROWS = 2_000_000


# ---------------------------------------------------------------------- schema
def arrow_schema(
    n: int,
    m: int,
    *,
    dropout: bool,
    perturb: bool,
    tracking: int = 0,
    switching: bool = False,
    estimate: bool = False,
    moving: int = 0,
):
    """The Arrow schema of a dataset (fixed-size lists for vectors).

    ``tracking``: the length ``(N+1)·p`` of the ``reference`` column of a tracking scenario (which
    has no ``x_ref``, ``e`` or ``v``); ``switching``: add the ``u_prev`` column; ``estimate``: add
    the ``x_hat`` column (an observer's estimate of ``x_qs``, for a dataset made with measurements);
    ``moving``: the length ``N·n·m`` of the ``Bd`` column (each row's solve model, stage by stage)
    beside the ``angle`` column of a model that moves (``pmsm-drive``).
    """
    import pyarrow as pa

    vec = pa.list_(pa.float64(), n)
    fields = [pa.field("trajectory", pa.int64()), pa.field("step", pa.int32()), pa.field("x_qs", vec)]
    if estimate:
        fields.append(pa.field("x_hat", vec))
    if tracking:
        fields.append(pa.field("reference", pa.list_(pa.float64(), tracking)))
    else:
        fields += [pa.field("x_ref", vec), pa.field("e", vec), pa.field("v", vec)]
    if switching:
        fields.append(pa.field("u_prev", pa.list_(pa.int8(), m)))
    fields += [
        pa.field("prev_label", pa.int32()),
        pa.field("label", pa.int32()),
        pa.field("pattern", pa.list_(pa.int8(), m)),
        pa.field("cost", pa.float64()),
        pa.field("status", pa.string()),
        pa.field("solve_time", pa.float64()),
        pa.field("nodes", pa.int64()),
    ]
    if moving:
        fields += [pa.field("angle", pa.float64()), pa.field("Bd", pa.list_(pa.float64(), moving))]
    if dropout:
        fields.append(pa.field("mask", pa.list_(pa.bool_(), m)))
    if perturb:
        fields.append(pa.field("perturbed", pa.bool_()))
    return pa.schema(fields)


def _fixed(values: np.ndarray, typ):
    import pyarrow as pa

    flat = pa.array(np.ascontiguousarray(values).ravel(), type=typ.value_type)
    return pa.FixedSizeListArray.from_arrays(flat, typ.list_size)


def _with_meta(table, meta: dict):
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[META_KEY] = json.dumps(meta).encode()
    return table.replace_schema_metadata(schema_meta)


def _write_table(table, path: Path) -> None:
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def _part_name(chunk: int) -> str:
    return f"part-{chunk:06d}.parquet"


def parts_dir(out: Path) -> Path:
    """Where an unfinished run keeps its part files (beside the output)."""
    return out.parent / f".{out.name}.parts"


def _finalise(config, parts: Path, out: Path, meta: dict, rows: int) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = [parts / _part_name(c) for c in range(config.chunks)]
    if rows <= SINGLE_FILE_ROWS:
        table = pa.concat_tables([pq.read_table(f) for f in files])
        _write_table(_with_meta(table, meta), out)
        shutil.rmtree(parts)
        return
    # a partitioned dataset: the parts themselves, plus the full provenance in _metadata.json
    (parts / "manifest.json").unlink()
    with atomic_path(parts / "_mpcq.json") as tmp:
        tmp.write_text(json.dumps(meta, indent=1))
    if out.exists():
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    os.replace(parts, out)


# ---------------------------------------------------------------------- reading
def _read_meta(path: Path) -> dict:
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (OSError, ValueError) as err:
        raise MpcqInputError(f"{path} is not a readable Parquet file ({err})") from None
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise MpcqInputError(f"{path} is a Parquet file but not an mpcq dataset (no 'mpcq' metadata)")
    try:
        return json.loads(raw)
    except ValueError:
        raise MpcqInputError(f"{path}: its 'mpcq' metadata is not valid JSON") from None


def _num_rows(path: Path) -> int:
    import pyarrow.parquet as pq

    return pq.ParquetFile(path).metadata.num_rows


def read_metadata(path: str | Path) -> dict:
    """The provenance record of a dataset file or partitioned dataset folder."""
    path = Path(path)
    if not path.exists():
        raise MpcqInputError(f"dataset {path} does not exist; make one with `mpcq generate`")
    if path.is_dir():
        side = path / "_mpcq.json"
        if not side.exists():
            raise MpcqInputError(f"{path} is a folder but not an mpcq dataset (no _mpcq.json)")
        meta = json.loads(side.read_text())
    else:
        meta = _read_meta(path)
    if meta.get("kind") != "mpcq-dataset":
        raise MpcqInputError(f"{path} carries mpcq metadata but is not a dataset")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise MpcqInputError(
            f"{path} has dataset schema version {meta.get('schema_version')}, this mpcq reads "
            f"version {SCHEMA_VERSION}; regenerate it with `mpcq generate`"
        )
    return meta


def load_dataset(path: str | Path, *, scenario: Scenario | str | None = None, horizon: int | None = None):
    """Read a dataset: ``(pyarrow.Table, metadata)``, refusing one made for another problem.

    Parameters
    ----------
    scenario : Scenario or str, optional
        The scenario the caller expects; the dataset's scenario and alphabet must match it.
    horizon : int, optional
        The horizon the caller expects.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    meta = read_metadata(path)
    if scenario is not None:
        sc = load_scenario(scenario)
        if meta["scenario_fingerprint"] != sc.fingerprint:
            raise MpcqInputError(
                f"{path} was generated for scenario '{meta['scenario']['name']}', not for "
                f"'{sc.name}' (their matrices differ); generate a dataset for this scenario"
            )
        if meta["alphabet"].get("size") is not None and (
            meta["alphabet"]["size"] != len(sc.alphabet())
            or not np.allclose(meta["alphabet"]["directions"], sc.alphabet().directions, atol=1e-9)
        ):
            raise MpcqInputError(f"{path}: its direction alphabet differs from scenario '{sc.name}''s")
    if horizon is not None and meta["horizon"] != horizon:
        raise MpcqInputError(f"{path} holds labels for horizon N={meta['horizon']}, not N={horizon}")
    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as err:
        raise MpcqInputError(f"cannot read {path}: {err}") from None
    tracking = Scenario.from_dict(meta["scenario"]).tracking
    needed = {"trajectory", "step", "x_qs", "label"} | ({"reference"} if tracking else {"x_ref"})
    missing = needed - set(table.column_names)
    if missing:
        raise MpcqInputError(f"{path} lacks the columns {sorted(missing)}; regenerate it")
    return table, meta


def merge_datasets(paths: list[str | Path], out: str | Path) -> int:
    """Write the rows of several datasets of one problem into one Parquet file ``out`` (write, then
    rename); returns its rows.

    The first dataset's provenance is kept, with ``rows``, a ``sources`` list (each input's
    command, seed, driver, rows and config fingerprint) and a ``config_fingerprint`` of them all.
    Trajectory ids are renumbered so that no two inputs share one (a validation split by
    trajectory then never splits one). Inputs of another scenario, horizon or set of columns are
    refused in one line.
    """
    import pyarrow as pa

    if not paths:
        raise MpcqInputError("merge_datasets needs at least one dataset")
    tables, metas = [], []
    for path in paths:
        table, meta = load_dataset(path)
        if metas and (
            meta["scenario_fingerprint"] != metas[0]["scenario_fingerprint"]
            or meta["horizon"] != metas[0]["horizon"]
            or table.column_names != tables[0].column_names
        ):
            raise MpcqInputError(
                f"{path} cannot join {paths[0]}: another scenario, horizon or set of columns"
            )
        tables.append(table)
        metas.append(meta)
    offset, renumbered = 0, []
    for table in tables:
        ids = table.column("trajectory").to_numpy() + offset
        offset = int(ids.max()) + 1 if len(ids) else offset
        index = table.column_names.index("trajectory")
        renumbered.append(table.set_column(index, "trajectory", pa.array(ids)).replace_schema_metadata(None))
    merged = pa.concat_tables(renumbered)
    keys = ("command", "seed", "driver", "rows", "config_fingerprint")
    sources = [{key: meta.get(key) for key in keys} for meta in metas]
    fingerprint = hashlib.sha256(json.dumps([s["config_fingerprint"] for s in sources]).encode())
    meta = {
        **metas[0],
        "rows": merged.num_rows,
        "sources": sources,
        "config_fingerprint": fingerprint.hexdigest()[:16],
    }
    schema_meta = {k: v for k, v in (tables[0].schema.metadata or {}).items() if k != META_KEY}
    _write_table(_with_meta(merged.replace_schema_metadata(schema_meta), meta), Path(out))
    return merged.num_rows


def row_context(table, horizon: int) -> dict[str, np.ndarray]:
    """The general-class keywords of every row: ``u_prev`` (B, m) int8 where the dataset has the
    column, ``reference`` (B, N+1, p) for a tracking scenario's dataset, ``Bd`` (B, N, n, m) for a
    model that moves; empty for the paper's shape."""
    out: dict[str, np.ndarray] = {}
    if "u_prev" in table.column_names:
        out["u_prev"] = vectors(table, "u_prev").astype(np.int8)
    if "reference" in table.column_names:
        flat = vectors(table, "reference")
        out["reference"] = flat.reshape(len(flat), horizon + 1, -1)
    if "Bd" in table.column_names:  # a model that moves: each row's stages (B, N, n, m)
        flat, n = vectors(table, "Bd"), len(table.column("x_qs")[0])
        out["Bd"] = flat.reshape(len(flat), horizon, n, -1)
    return out


def vectors(table, column: str) -> np.ndarray:
    """A fixed-size-list column as a 2-D numpy array."""
    col = table.column(column).combine_chunks()
    return col.values.to_numpy(zero_copy_only=False).reshape(len(col), col.type.list_size)


def info(path: str | Path) -> dict:
    """Summary of a dataset for ``mpcq dataset info``: metadata, row counts, label histogram."""
    table, meta = load_dataset(path)
    labels = table.column("label").to_numpy()
    hist = np.bincount(labels[labels >= 0], minlength=meta["alphabet"].get("size") or 0)
    status = {}
    for s in table.column("status").to_pylist():
        status[s] = status.get(s, 0) + 1
    return {
        "meta": meta,
        "rows": table.num_rows,
        "trajectories": int(np.unique(table.column("trajectory").to_numpy()).size),
        "label_histogram": hist.tolist(),
        "status_counts": status,
        "columns": table.column_names,
    }
