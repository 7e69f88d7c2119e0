"""Making a whole dataset: chunks run in-process, on worker processes or on a Dask cluster, written as
part files as they finish, resumable, and renamed into place when all are done."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.policy import PatternPolicy
from mpcq.data.config import GenerationConfig
from mpcq.data.generation import generate_chunk, metadata
from mpcq.data.store import (
    _finalise,
    _num_rows,
    _part_name,
    _read_meta,
    _with_meta,
    _write_table,
    parts_dir,
)

__all__ = [
    "IN_PROCESS_ROWS",
    "GenerationReport",
    "auto_workers",
    "generate",
]


def _chunk_task(config: GenerationConfig, chunk: int, parts: str, driver=None) -> tuple[int, int, int]:
    """Make one chunk and write it as its own part file (runs in a worker process or on Dask)."""
    table, dropped = generate_chunk(config, chunk, driver)
    _write_table(_with_meta(table, metadata(config)), Path(parts) / _part_name(chunk))
    return chunk, table.num_rows, dropped


@dataclass
class GenerationReport:
    """What :func:`generate` did."""

    path: Path
    rows: int
    dropped: int
    seconds: float
    chunks_reused: int


def generate(
    config: GenerationConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    command: str | None = None,
    driver: PatternPolicy | None = None,
) -> GenerationReport:
    """Generate the dataset of ``config`` into ``out`` (one Parquet file, or a directory of parts).

    Chunks are written as part files in a hidden folder beside ``out`` as they complete; the output
    appears (by one rename) only when every chunk is done, and the folder is then removed. After an
    interruption, ``resume=True`` keeps the finished parts and makes only the missing ones.

    Parameters
    ----------
    workers : int, optional
        Worker processes on this machine; 1 runs in-process. Default (:func:`auto_workers`): one
        per core, except small jobs on the compiled ``exact`` solver, which run in-process.
    scheduler : str, optional
        A Dask scheduler address (``"tcp://host:8786"``), or ``"local"`` for a LocalCluster: each
        chunk becomes a Dask task that writes its own part file (workers need the shared folder).
    progress : callable(rows_done, rows_total), optional
    driver : PatternPolicy, optional
        The policy ``config.driver`` names, whose moves the trajectories follow (DAgger); such a
        run is in-process (the policy is not shipped to workers).
    """
    if (driver is None) != (config.driver is None):
        raise MpcqInputError(
            "a driven dataset needs both `driver` (the policy) and config.driver (its identity)"
        )
    if driver is not None and (scheduler is not None or (workers or 1) > 1):
        raise MpcqInputError("a driven dataset is generated in-process: leave out `workers` and `scheduler`")
    out = Path(out)
    start = time.perf_counter()
    parts = parts_dir(out)
    manifest = parts / "manifest.json"
    fingerprint = config.fingerprint()
    if parts.exists():
        if not resume:
            raise MpcqInputError(
                f"an unfinished run left {parts}: pass `resume=True` to continue it, or delete that "
                "folder to start over"
            )
        try:
            previous = json.loads(manifest.read_text())["config_fingerprint"]
        except (OSError, ValueError, KeyError):
            previous = None
        if previous != fingerprint:
            raise MpcqInputError(
                f"{parts} holds parts of a different configuration; `resume=True` needs the same "
                "options and seed as the interrupted run (or delete the folder)"
            )
    else:
        parts.mkdir(parents=True)
        with atomic_path(manifest) as tmp:
            tmp.write_text(
                json.dumps(
                    {
                        "config_fingerprint": fingerprint,
                        "config": {k: v for k, v in asdict(config).items() if k != "scenario_data"},
                    },
                    indent=1,
                )
            )
    for stale in parts.glob("*.part"):  # temporary files of a killed writer
        stale.unlink()
    done: dict[int, tuple[int, int]] = {}
    for chunk in range(config.chunks):
        path = parts / _part_name(chunk)
        if path.exists():
            try:
                info = _read_meta(path)
                rows = _num_rows(path)
                if info.get("config_fingerprint") == fingerprint:
                    done[chunk] = (rows, -1)
                    continue
            except MpcqInputError:
                pass
            path.unlink()  # unreadable or foreign part: make it again
    reused = len(done)
    todo = [c for c in range(config.chunks) if c not in done]
    total_rows = config.n

    def advance() -> None:
        if progress is not None:
            progress(sum(r for r, _ in done.values()), total_rows)

    advance()
    dropped = 0
    if todo:
        if scheduler is not None:
            dropped += _run_dask(config, todo, parts, scheduler, done, advance)
        else:
            workers = 1 if driver is not None else workers or auto_workers(config)
            dropped += _run_local(config, todo, parts, min(workers, len(todo)), done, advance, driver)
    rows = sum(_num_rows(parts / _part_name(c)) for c in range(config.chunks))
    meta = metadata(config, rows=rows, dropped=dropped if not reused else None, command=command)
    _finalise(config, parts, out, meta, rows)
    return GenerationReport(
        path=out, rows=rows, dropped=dropped, seconds=time.perf_counter() - start, chunks_reused=reused
    )


#: With the compiled batch solver, jobs up to this many rows finish in-process before worker
#: processes would have started (each imports numpy, numba and mpcq: about a second).
IN_PROCESS_ROWS = 50_000


def auto_workers(config: GenerationConfig) -> int:
    """Default worker count: in-process for small jobs on the compiled solver, else one per core."""
    if config.solver == "exact" and config.time_limit is None and config.n <= IN_PROCESS_ROWS:
        return 1
    return os.cpu_count() or 1


def _run_local(config, todo, parts, workers, done, advance, driver=None) -> int:
    dropped = 0
    if workers <= 1:
        for chunk in todo:
            _, rows, d = _chunk_task(config, chunk, str(parts), driver)
            done[chunk] = (rows, d)
            dropped += d
            advance()
        return dropped

    # spawn: workers start clean, whatever threads this process runs (e.g. a progress display)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_chunk_task, config, chunk, str(parts)) for chunk in todo]
        try:
            for fut in as_completed(futures):
                chunk, rows, d = fut.result()
                done[chunk] = (rows, d)
                dropped += d
                advance()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return dropped


def _run_dask(config, todo, parts, scheduler, done, advance) -> int:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as err:
            raise MpcqInputError(f"cannot reach the Dask scheduler at {scheduler}: {err}") from None
    dropped = 0
    try:
        futures = client.map(_chunk_task, [config] * len(todo), todo, [str(parts)] * len(todo), pure=False)
        for fut in as_completed(futures):
            chunk, rows, d = fut.result()
            done[chunk] = (rows, d)
            dropped += d
            advance()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return dropped
