"""Datasets of optimal moves: closed-loop MPC emulations written as typed Parquet with provenance.

A dataset row is one step of one closed-loop emulation: the state pair ``(x_qs, x_ref)``, the
features, and the MPC's optimal first move (``label``, its alphabet index, and ``pattern``). Rows
are produced in *chunks* of trajectories; every trajectory draws its initial point, dropout masks and
perturbations from its own seeded generator, so the rows depend only on the configuration and the
seed, never on how many workers (or which Dask cluster) produced them.

Examples
--------
>>> import tempfile, pathlib, mpcq.dataset as ds
>>> out = pathlib.Path(tempfile.mkdtemp()) / "tiny.parquet"
>>> _ = ds.generate(ds.GenerationConfig(n=60, steps=20), out, workers=1)
>>> table, meta = ds.load_dataset(out, scenario="paper", horizon=3)
>>> table.num_rows, meta["horizon"], meta["alphabet"]["size"]
(60, 3, 25)
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.errors import MpcqInputError
from mpcq.features import alphabet_enumerable
from mpcq.io import atomic_path
from mpcq.scenario import Scenario, load_scenario
from mpcq.simulate import PAPER_TEST_PROTOCOL

#: Version of the column layout and metadata; bumped on any incompatible change.
SCHEMA_VERSION = 1
#: Parquet schema-metadata key holding the provenance JSON.
META_KEY = b"mpcq"
#: Trajectories per chunk (a chunk is one task and one part file).
CHUNK_TRAJECTORIES = 64
#: Above this many rows the output is a directory of part files instead of one file.
SINGLE_FILE_ROWS = 2_000_000
#: ``mpcq generate``'s default --perturb for the train split: half the rows off the closed-loop
#: path, so a policy learns what to do once it has erred (0 for the test split).
DEFAULT_TRAIN_PERTURB = 0.02
#: The test split's defaults: the paper's closed-loop test, 12 unit-circle starts × 70 steps = 840 rows.
TEST_N, TEST_STEPS = PAPER_TEST_PROTOCOL.samples, PAPER_TEST_PROTOCOL.steps
#: The train split's defaults (``mpcq generate``): 10 000 rows, 50 steps per trajectory.
TRAIN_N, TRAIN_STEPS = 10_000, 50

FEATURES = {
    "x_qs": "quantised state x_qs(k)",
    "x_ref": "state of the system to emulate x(k)",
    "e": "error x(k) - x_qs(k)",
    "v": "direction of the system to emulate (Phi - I) x(k) / h = (x(k+1) - x(k)) / h",
    "u_prev": "pattern applied at step k-1 (0 at k = 0), for scenarios with switching terms or step limits",
    "reference": "output reference r_0..r_N flattened, for tracking scenarios (which have no x_ref, e, v)",
    "prev_label": "label of the move applied at step k-1 (the zero direction at k = 0)",
    "mask": "channels available at step k (held over the horizon by the MPC), when dropout is on",
}
LABEL_DEFINITION = (
    "full-alphabet index of the MPC's optimal first move u_0 (among optimal sequences the "
    "lexicographically smallest label sequence, for the alphabet solvers)"
)
NO_LABEL_DEFINITION = (
    "-1 throughout: the scenario's patterns cannot be enumerated (m > 13), so the target is the "
    "pattern column, the optimal first move u_0 itself (status optimal; no tie rule)"
)


@dataclass(frozen=True)
class GenerationConfig:
    """Everything that determines a dataset's rows.

    Attributes
    ----------
    n : int
        Number of rows (default :data:`TRAIN_N` for the train split, :data:`TEST_N` for the test one).
    scenario : str
        Built-in name or TOML path (the resolved scenario is recorded, not the path).
    horizon : int
        MPC horizon N.
    solver : str
        MPC solver used for the labels.
    seed : int
        Seed of the initial points, dropout masks and perturbations.
    split : str
        ``train``: initial points uniform in the unit disk (ball); ``test``: points evenly spaced
        on the unit circle with a seeded phase (uniform on the sphere for n > 2), the paper's test
        protocol; its generators are separate from the training split's for the same seed.
    steps : int
        Closed-loop steps per trajectory (rows per trajectory, doubled with ``perturb``; default
        :data:`TRAIN_STEPS` or :data:`TEST_STEPS`).
    perturb : float
        If > 0, every on-path row is followed by an off-path row: ``x_qs`` pushed by Gaussian noise
        ``N(0, s² I)`` with ``s`` uniform in ``[perturb, 4·perturb]`` and labelled by the solver (the
        trajectory itself stays on path).
        Default :data:`DEFAULT_TRAIN_PERTURB` for the train split, 0 for the test split.
    dropout : int
        Channels dropped at random at every step (the mask is recorded).
    time_limit : float or None
        Seconds per solve; a solve that hits it is not optimal and its row is not labelled.
    keep_unsolved : bool
        Keep rows whose solve was not optimal (label -1, with their status) instead of dropping them.
    """

    n: int | None = None
    scenario: str = "paper"
    horizon: int = 3
    solver: str = "exact"
    seed: int = 0
    split: str = "train"
    steps: int | None = None
    perturb: float | None = None
    dropout: int = 0
    time_limit: float | None = None
    keep_unsolved: bool = False
    scenario_data: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.split not in ("train", "test"):
            raise MpcqInputError(f"--split must be train or test, got '{self.split}'")
        test = self.split == "test"
        for key, train_default, test_default in (
            ("n", TRAIN_N, TEST_N),
            ("steps", TRAIN_STEPS, TEST_STEPS),
            ("perturb", DEFAULT_TRAIN_PERTURB, 0.0),
        ):
            if getattr(self, key) is None:
                object.__setattr__(self, key, test_default if test else train_default)
        if not isinstance(self.n, int) or self.n < 1:
            raise MpcqInputError(f"--n must be a positive integer, got {self.n!r}")
        if not isinstance(self.steps, int) or self.steps < 1:
            raise MpcqInputError(f"--steps must be a positive integer, got {self.steps!r}")
        if not (math.isfinite(self.perturb) and self.perturb >= 0):
            raise MpcqInputError(f"--perturb must be a standard deviation >= 0, got {self.perturb}")
        if self.dropout < 0:
            raise MpcqInputError(f"--dropout must be >= 0, got {self.dropout}")
        if not self.scenario_data:
            sc = load_scenario(self.scenario)
            object.__setattr__(self, "scenario_data", sc.to_dict())
        m = len((self.scenario_data.get("B") or self.scenario_data["Bd"])[0])
        if self.dropout >= m:
            raise MpcqInputError(f"cannot drop {self.dropout} of {m} channels every step")

    @property
    def rows_per_trajectory(self) -> int:
        return self.steps * (2 if self.perturb > 0 else 1)

    @property
    def trajectories(self) -> int:
        return math.ceil(self.n / self.rows_per_trajectory)

    @property
    def chunks(self) -> int:
        return math.ceil(self.trajectories / CHUNK_TRAJECTORIES)

    def scenario_object(self) -> Scenario:
        return Scenario.from_dict(self.scenario_data)

    def fingerprint(self) -> str:
        """Hash of everything that determines the rows (for ``--resume``)."""
        payload = {k: v for k, v in asdict(self).items() if k != "scenario"}
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def train_split_config(scenario: str = "paper", horizon: int = 3, **fields: Any) -> GenerationConfig:
    """``mpcq generate``'s training split: :data:`TRAIN_N` rows, :data:`TRAIN_STEPS` steps per
    trajectory from starts in the unit disk, every step also off the path (:data:`DEFAULT_TRAIN_PERTURB`)."""
    return GenerationConfig(scenario=scenario, horizon=horizon, split="train", **fields)


def test_split_config(scenario: str = "paper", horizon: int = 3, **fields: Any) -> GenerationConfig:
    """The paper's test protocol: :data:`TEST_N` rows from unit-circle starts, :data:`TEST_STEPS` each."""
    return GenerationConfig(scenario=scenario, horizon=horizon, split="test", **fields)


# ---------------------------------------------------------------------- schema
def arrow_schema(n: int, m: int, *, dropout: bool, perturb: bool, tracking: int = 0, switching: bool = False):
    """The Arrow schema of a dataset (fixed-size lists for vectors).

    ``tracking``: the length ``(N+1)·p`` of the ``reference`` column of a tracking scenario (which
    has no ``x_ref``, ``e`` or ``v``); ``switching``: add the ``u_prev`` column.
    """
    import pyarrow as pa

    vec = pa.list_(pa.float64(), n)
    fields = [pa.field("trajectory", pa.int64()), pa.field("step", pa.int32()), pa.field("x_qs", vec)]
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
    if dropout:
        fields.append(pa.field("mask", pa.list_(pa.bool_(), m)))
    if perturb:
        fields.append(pa.field("perturbed", pa.bool_()))
    return pa.schema(fields)


def _fixed(values: np.ndarray, typ):
    import pyarrow as pa

    flat = pa.array(np.ascontiguousarray(values).ravel(), type=typ.value_type)
    return pa.FixedSizeListArray.from_arrays(flat, typ.list_size)


# ---------------------------------------------------------------------- generation
_MPC_CACHE: dict[str, Any] = {}


def _mpc_for(config: GenerationConfig):
    from mpcq.mpc import MPC

    key = config.fingerprint()
    if key not in _MPC_CACHE:
        _MPC_CACHE.clear()
        _MPC_CACHE[key] = MPC(
            config.scenario_object(), config.horizon, config.solver, time_limit=config.time_limit
        )
    return _MPC_CACHE[key]


def _trajectory_rng(config: GenerationConfig, trajectory: int, stream: int) -> np.random.Generator:
    """Trajectory ``trajectory``'s own generator: stream 0 draws its initial point, stream 1 the
    dropout masks and perturbations of its steps."""
    return np.random.default_rng([config.seed, 0 if config.split == "train" else 1, trajectory, stream])


def initial_points(config: GenerationConfig, trajectories: np.ndarray) -> np.ndarray:
    """Initial points of the given trajectories (see ``GenerationConfig.split``); for
    ``npc-drive``, its steady state at electrical angles spread like the unit-circle starts."""
    from mpcq.converter import is_drive, operating_points

    n = len(config.scenario_data.get("A") or config.scenario_data["Ad"])
    if config.split == "test" and (n == 2 or is_drive(config.scenario_object())):
        phase = np.random.default_rng([config.seed, 1]).uniform(0, 2 * np.pi)
        angles = phase + 2 * np.pi * np.asarray(trajectories) / config.trajectories
        if n != 2:
            return operating_points(angles)
        return np.column_stack([np.cos(angles), np.sin(angles)])
    if is_drive(config.scenario_object()):
        angles = [_trajectory_rng(config, int(t), 0).uniform(0, 2 * np.pi) for t in trajectories]
        return operating_points(np.array(angles))
    out = np.empty((len(trajectories), n))
    for i, t in enumerate(trajectories):
        rng = _trajectory_rng(config, int(t), 0)
        d = rng.normal(size=n)
        d /= np.linalg.norm(d)  # uniform on the sphere: the test split in n > 2
        out[i] = d if config.split == "test" else d * rng.random() ** (1.0 / n)  # uniform in the ball
    return out


#: Off-path rows use noise scales spread uniformly over [σ, PERTURB_SPREAD·σ]: small pushes teach the
#: boundaries near the path, large ones what to do after a policy has drifted several grid steps.
PERTURB_SPREAD = 4.0


def _offset(rng: np.random.Generator, n: int) -> np.ndarray:
    """A standard normal vector scaled by a factor drawn uniformly from [1, PERTURB_SPREAD]."""
    return rng.normal(size=n) * rng.uniform(1.0, PERTURB_SPREAD)


def generate_chunk(config: GenerationConfig, chunk: int):
    """The rows of one chunk of trajectories as a pyarrow Table, plus the count of dropped rows."""
    import pyarrow as pa

    mpc = _mpc_for(config)
    sc = mpc.scenario
    n, m = sc.n, sc.m
    first = chunk * CHUNK_TRAJECTORIES
    ids = np.arange(first, min(first + CHUNK_TRAJECTORIES, config.trajectories))
    B, T = len(ids), config.steps
    rngs = [_trajectory_rng(config, int(t), 1) for t in ids]
    start_points = initial_points(config, ids)
    x_qs = start_points.copy()
    # a tracking scenario has no system to emulate: its rows hold the (constant) reference instead
    x_ref = None if sc.tracking else start_points
    reference = tracking_reference(sc, config.horizon) if sc.tracking else None
    # past the alphabet (m > 13) rows have no labels: the pattern column is the target
    zero = sc.alphabet().zero_label if alphabet_enumerable(sc) else -1
    prev = np.full(B, zero, dtype=np.int32)
    u_prev = np.zeros((B, m), np.int8)  # u_{-1} = 0 (DESIGN.md §5's default)
    variants = 2 if config.perturb > 0 else 1
    shape = (T, variants, B)
    cols = {
        "x_qs": np.zeros((*shape, n)),
        "x_ref": np.zeros((*shape, n)),
        "u_prev": np.zeros((*shape, m), np.int8),
        "prev_label": np.zeros(shape, np.int32),
        "label": np.zeros(shape, np.int32),
        "pattern": np.zeros((*shape, m), np.int8),
        "cost": np.zeros(shape),
        "status": np.empty(shape, dtype=object),
        "solve_time": np.zeros(shape),
        "nodes": np.zeros(shape, np.int64),
        "mask": np.ones((*shape, m), bool),
    }
    for k in range(T):
        masks = None
        if config.dropout:
            masks = np.ones((B, m), bool)
            for b, rng in enumerate(rngs):
                masks[b, rng.choice(m, size=config.dropout, replace=False)] = False
        states = [x_qs]
        if variants == 2:
            states.append(x_qs + config.perturb * np.array([_offset(rng, n) for rng in rngs]))
        for v, xq in enumerate(states):
            sol = mpc.solve_batch(
                xq, x_ref, available=masks, u_prev=u_prev if sc.switching else None, reference=reference
            )
            cols["x_qs"][k, v] = xq
            if x_ref is not None:
                cols["x_ref"][k, v] = x_ref
            cols["u_prev"][k, v] = u_prev
            cols["prev_label"][k, v] = prev
            cols["label"][k, v] = sol.first
            cols["pattern"][k, v] = sol.u[:, 0]
            cols["cost"][k, v] = sol.cost
            cols["status"][k, v] = sol.status
            cols["solve_time"][k, v] = sol.solve_time / B  # the batch's wall time, shared out
            cols["nodes"][k, v] = sol.nodes
            if masks is not None:
                cols["mask"][k, v] = masks
            if v == 0:
                applied = sol.u[:, 0]
                prev = sol.first.astype(np.int32)
        x_qs = x_qs @ sc.Ad.T + applied @ sc.Bd.T + sc.wvec
        u_prev = applied.astype(np.int8)
        if x_ref is not None:
            x_ref = x_ref @ sc.Phi.T
    # order rows by trajectory, then step, then on-path before perturbed
    flat = {
        key: np.moveaxis(val, 2, 0).reshape(B * T * variants, *val.shape[3:]) for key, val in cols.items()
    }
    traj = np.repeat(ids, T * variants)
    step = np.tile(np.repeat(np.arange(T, dtype=np.int32), variants), B)
    # rows past n (the last trajectory may be cut short) are not part of the dataset
    start = first * config.rows_per_trajectory
    keep_rows = max(0, min(len(traj), config.n - start))
    optimal = flat["status"] == "optimal"
    dropped = int((~optimal[:keep_rows]).sum())
    keep = np.zeros(len(traj), bool)
    keep[:keep_rows] = True
    if not config.keep_unsolved:
        keep &= optimal
    flat["label"] = np.where(optimal, flat["label"], -1)
    schema = arrow_schema(
        n,
        m,
        dropout=bool(config.dropout),
        perturb=variants == 2,
        tracking=0 if reference is None else reference.size,
        switching=sc.switching,
    )
    arrays = {
        "trajectory": pa.array(traj[keep]),
        "step": pa.array(step[keep]),
        "x_qs": _fixed(flat["x_qs"][keep], schema.field("x_qs").type),
    }
    if reference is None:
        e = flat["x_ref"] - flat["x_qs"]
        v_dir = flat["x_ref"] @ ((sc.Phi - np.eye(n)) / sc.h).T
        arrays["x_ref"] = _fixed(flat["x_ref"][keep], schema.field("x_ref").type)
        arrays["e"] = _fixed(e[keep], schema.field("e").type)
        arrays["v"] = _fixed(v_dir[keep], schema.field("v").type)
    else:
        refs = np.broadcast_to(reference.ravel(), (int(keep.sum()), reference.size))
        arrays["reference"] = _fixed(refs, schema.field("reference").type)
    if sc.switching:
        arrays["u_prev"] = _fixed(flat["u_prev"][keep], schema.field("u_prev").type)
    arrays |= {
        "prev_label": pa.array(flat["prev_label"][keep]),
        "label": pa.array(flat["label"][keep]),
        "pattern": _fixed(flat["pattern"][keep], schema.field("pattern").type),
        "cost": pa.array(flat["cost"][keep]),
        "status": pa.array(flat["status"][keep].astype(str)),
        "solve_time": pa.array(flat["solve_time"][keep]),
        "nodes": pa.array(flat["nodes"][keep]),
    }
    if config.dropout:
        arrays["mask"] = _fixed(flat["mask"][keep], schema.field("mask").type)
    if variants == 2:
        arrays["perturbed"] = pa.array(np.tile(np.arange(variants) == 1, B * T)[keep])
    table = pa.Table.from_arrays([arrays[f.name] for f in schema], schema=schema)
    return table, dropped


def tracking_reference(sc: Scenario, horizon: int) -> np.ndarray:
    """The reference ``r_0..r_N`` (N+1, p) of a tracking scenario's dataset rows: zero, the output
    origin (npc-drive's output is the current error ``i_s − i_ref``: its reference oscillator lives
    in the state). Other references are a scenario's own affair (``mpc.solve(reference=...)``)."""
    return np.zeros((horizon + 1, sc.p))


def metadata(
    config: GenerationConfig,
    *,
    rows: int | None = None,
    dropped: int | None = None,
    command: str | None = None,
) -> dict:
    """The provenance record stored under the ``mpcq`` schema-metadata key."""
    from mpcq import __version__

    sc = config.scenario_object()
    mpc = _mpc_for(config)
    return {
        "schema": f"mpcq-dataset/{SCHEMA_VERSION}",
        "schema_version": SCHEMA_VERSION,
        "kind": "mpcq-dataset",
        "package_version": __version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command,
        "scenario": sc.to_dict(),
        "scenario_fingerprint": sc.fingerprint,
        "horizon": config.horizon,
        "weights": {"P": sc.P.tolist(), "Q": sc.Q.tolist(), "R": sc.R.tolist()},
        "alphabet": alphabet_record(sc),
        "solver": {"name": config.solver, "method": mpc.method, "time_limit": config.time_limit},
        "seed": config.seed,
        "split": config.split,
        "steps": config.steps,
        "perturb": config.perturb,
        "dropout": config.dropout,
        "initial_points": _initial_points_text(config, sc),
        "reference": (
            "zero over the horizon (the output origin; see the reference column)" if sc.tracking else None
        ),
        "features": FEATURES,
        "label": LABEL_DEFINITION if alphabet_enumerable(sc) else NO_LABEL_DEFINITION,
        "rows": rows,
        "dropped_not_optimal": dropped,
        "keep_unsolved": config.keep_unsolved,
        "config_fingerprint": config.fingerprint(),
    }


def alphabet_record(sc: Scenario) -> dict:
    """The alphabet as a dataset records it; past the alphabet (m > 13 ternary channels)
    ``{"enumerable": False, "size": None, "pattern_count": "3^m as a decimal string"}``."""
    if not alphabet_enumerable(sc):
        return {"enumerable": False, "size": None, "pattern_count": str(sc.pattern_count)}
    al = sc.alphabet()
    return {
        "enumerable": True,
        "size": len(al),
        "directions": al.directions.tolist(),
        "patterns": al.patterns.tolist(),
        "costs": al.costs.tolist(),
        "zero_label": al.zero_label,
    }


def _initial_points_text(config: GenerationConfig, sc: Scenario) -> str:
    from mpcq.converter import is_drive

    if is_drive(sc):
        spread = "uniform" if config.split == "train" else "evenly spaced with a seeded phase"
        return f"the drive's steady state at electrical angles {spread}"
    if config.split == "train":
        return "uniform in the unit disk"
    return "evenly spaced on the unit circle, seeded phase"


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


def _chunk_task(config: GenerationConfig, chunk: int, parts: str) -> tuple[int, int, int]:
    """Make one chunk and write it as its own part file (runs in a worker process or on Dask)."""
    table, dropped = generate_chunk(config, chunk)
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


def parts_dir(out: Path) -> Path:
    """Where an unfinished run keeps its part files (beside the output)."""
    return out.parent / f".{out.name}.parts"


def generate(
    config: GenerationConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    command: str | None = None,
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
    """
    out = Path(out)
    start = time.perf_counter()
    parts = parts_dir(out)
    manifest = parts / "manifest.json"
    fingerprint = config.fingerprint()
    if parts.exists():
        if not resume:
            raise MpcqInputError(
                f"an unfinished run left {parts}: pass --resume to continue it, or delete that "
                "folder to start over"
            )
        try:
            previous = json.loads(manifest.read_text())["config_fingerprint"]
        except (OSError, ValueError, KeyError):
            previous = None
        if previous != fingerprint:
            raise MpcqInputError(
                f"{parts} holds parts of a different configuration; --resume needs the same "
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
            workers = workers or auto_workers(config)
            dropped += _run_local(config, todo, parts, min(workers, len(todo)), done, advance)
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


def _run_local(config, todo, parts, workers, done, advance) -> int:
    dropped = 0
    if workers <= 1:
        for chunk in todo:
            _, rows, d = _chunk_task(config, chunk, str(parts))
            done[chunk] = (rows, d)
            dropped += d
            advance()
        return dropped
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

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


def row_context(table, horizon: int) -> dict[str, np.ndarray]:
    """The general-class keywords of every row: ``u_prev`` (B, m) int8 where the dataset has the
    column, ``reference`` (B, N+1, p) for a tracking scenario's dataset; empty for the paper's shape."""
    out: dict[str, np.ndarray] = {}
    if "u_prev" in table.column_names:
        out["u_prev"] = vectors(table, "u_prev").astype(np.int8)
    if "reference" in table.column_names:
        flat = vectors(table, "reference")
        out["reference"] = flat.reshape(len(flat), horizon + 1, -1)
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
