"""The rows of a chunk of trajectories: the exact MPC's closed loops, run in lockstep by the closed-loop
engine (:class:`~mpcq.loop.rollout.LoopState`), with seeded starts, dropout and off-path states."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.version import __version__
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.npc_drive import is_drive, operating_points
from mpcq.core.scenarios.pmsm_drive import PMSM, is_pmsm_drive, pmsm_model
from mpcq.data.config import (
    CHUNK_TRAJECTORIES,
    FEATURES,
    LABEL_DEFINITION,
    NO_LABEL_DEFINITION,
    GenerationConfig,
    tracking_reference,
)
from mpcq.data.store import SCHEMA_VERSION, _fixed, arrow_schema
from mpcq.loop.mpc import MPC
from mpcq.loop.observer import Observer
from mpcq.loop.plant import Plant
from mpcq.loop.rollout import LoopState, plans_ahead, shifted_plan
from mpcq.solvers.status import OPTIMAL

__all__ = [
    "PERTURB_SPREAD",
    "PMSM_START_SPREAD",
    "alphabet_record",
    "generate_chunk",
    "initial_points",
    "metadata",
    "rotor_angles",
]

# ---------------------------------------------------------------------- generation
_MPC_CACHE: dict[str, Any] = {}


def _mpc_for(config: GenerationConfig) -> MPC:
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
    ``npc-drive``, its steady state at electrical angles spread like the unit-circle starts; for
    ``pmsm-drive``, the reference currents (test) or within about :data:`PMSM_START_SPREAD` A of
    them (train)."""
    n = len(config.scenario_data.get("A") or config.scenario_data["Ad"])
    if is_pmsm_drive(config.scenario_object()):
        target = np.array([PMSM.i_d_ref, PMSM.i_q_ref])
        if config.split == "test":
            return np.tile(target, (len(trajectories), 1))
        return np.array([target + PMSM_START_SPREAD * _trajectory_rng(config, int(t), 0).normal(size=2)
                         for t in trajectories])  # fmt: skip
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


#: Spread (A, standard deviation per axis) of ``pmsm-drive``'s training starts around its references.
PMSM_START_SPREAD = 10.0


def rotor_angles(config: GenerationConfig, trajectories: np.ndarray) -> np.ndarray:
    """``pmsm-drive``: each trajectory's electrical angle at its first step, uniform (train) or evenly
    spaced with a seeded phase (test); the rotor then turns by ``ω τ`` per step."""
    if config.split == "test":
        phase = np.random.default_rng([config.seed, 1, 4]).uniform(0, 2 * np.pi)
        return phase + 2 * np.pi * np.asarray(trajectories) / config.trajectories
    return np.array([_trajectory_rng(config, int(t), 4).uniform(0, 2 * np.pi) for t in trajectories])


#: Off-path rows use noise scales spread uniformly over [σ, PERTURB_SPREAD·σ]: small pushes teach the
#: boundaries near the path, large ones what to do after a policy has drifted several grid steps.
PERTURB_SPREAD = 4.0


def _offset(rng: np.random.Generator, n: int) -> np.ndarray:
    """A standard normal vector scaled by a factor drawn uniformly from [1, PERTURB_SPREAD]."""
    return rng.normal(size=n) * rng.uniform(1.0, PERTURB_SPREAD)


def _driven(
    driver: PatternPolicy, loop: LoopState, masks, reference, switching: bool, plans: list | None
) -> np.ndarray:
    """The driver's patterns (B, m) for the loops' states, as each trajectory's closed loop would
    decide them: a driver that plans searches from its trajectory's previous plan shifted (as
    :class:`~mpcq.loop.rollout.PlanController` does; ``plans``, one per trajectory, None before the
    first step, updated in place), any other decides each state alone (``plans`` None)."""
    out = np.zeros_like(loop.u_prev)
    for b in range(len(out)):
        x_ref = None if loop.x_ref is None else loop.x_ref[b]
        mask = None if masks is None else masks[b]
        if plans is not None:
            plan = np.asarray(driver.act_sequence(loop.x_qs[b], x_ref, mask, warm_start=plans[b]), np.int8)
            plans[b] = shifted_plan(plan)
            out[b] = plan[0]
            continue
        out[b] = driver.act_pattern(
            loop.x_qs[b], x_ref, mask, u_prev=loop.u_prev[b] if switching else None, reference=reference
        )
    return out


def generate_chunk(config: GenerationConfig, chunk: int, driver: PatternPolicy | None = None):
    """The rows of one chunk of trajectories as a pyarrow Table, plus the count of dropped rows.

    ``driver`` (with ``config.driver`` naming it) moves the trajectories instead of the MPC; the rows
    keep the MPC's labels."""
    import pyarrow as pa

    if (driver is None) != (config.driver is None):
        raise MpcqInputError(
            "a driven dataset needs both `driver` (the policy) and config.driver (its identity)"
        )
    mpc = _mpc_for(config)
    sc = mpc.scenario
    n, m = sc.n, sc.m
    first = chunk * CHUNK_TRAJECTORIES
    ids = np.arange(first, min(first + CHUNK_TRAJECTORIES, config.trajectories))
    B, T = len(ids), config.steps
    rngs = [_trajectory_rng(config, int(t), 1) for t in ids]
    starts = initial_points(config, ids)
    # B closed loops in lockstep; a tracking scenario has no system to emulate: its rows hold the
    # (constant) reference instead
    loop = LoopState(Plant(sc), starts.copy(), None if sc.tracking else starts)
    reference = tracking_reference(sc, config.horizon) if sc.tracking else None
    # pmsm-drive: each trajectory at its own rotor angle, its solves predicting with their stages
    angles = rotor_angles(config, ids) if is_pmsm_drive(sc) else None
    if driver is not None and angles is not None:
        raise MpcqInputError("a driver policy cannot move pmsm-drive's trajectories yet (its model turns)")
    # as in PlanController: plans only where a step needs none of the general class's keywords
    planned = driver is not None and plans_ahead(driver) and not sc.switching and reference is None
    plans: list | None = [None] * B if planned else None
    turn = PMSM.omega * PMSM.tau
    # past the alphabet (m > 13) rows have no labels: the pattern column is the target
    zero = sc.alphabet().zero_label if sc.enumerable else -1
    prev = np.full(B, zero, dtype=np.int32)
    variants = 2 if config.perturb > 0 else 1
    # with measurements, a Kalman filter beside each trajectory, from its start (an emulation's
    # x_qs(0) = x(0), which the rows show; a prior of 0 would teach a policy to read the start off
    # x_ref instead of the estimate), the noise of each from streams of its own
    observer = config.observer()
    observers = [] if observer is None else [observer.with_prior(x0) for x0 in starts]
    measure_rngs = [_trajectory_rng(config, int(t), 2) for t in ids] if observers else []
    process_rngs = [_trajectory_rng(config, int(t), 3) for t in ids] if config.process_noise else []
    shape = (T, variants, B)
    cols = {
        "x_qs": np.zeros((*shape, n)),
        "x_hat": np.zeros((*shape, n)),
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
        "angle": np.zeros(shape),
        "Bd": np.zeros((*shape, config.horizon * n * m)),
    }
    for k in range(T):
        masks = None
        if config.dropout:
            masks = np.ones((B, m), bool)
            for b, rng in enumerate(rngs):
                masks[b, rng.choice(m, size=config.dropout, replace=False)] = False
        states = [loop.x_qs]
        offsets = np.zeros((B, n))
        if variants == 2:
            offsets = config.perturb * np.array([_offset(rng, n) for rng in rngs])
            states.append(loop.x_qs + offsets)
        if observers:
            x_hat = _corrected(observers, measure_rngs, loop.x_qs, config.measurement_noise)
            cols["x_hat"][k, 0] = x_hat
            if variants == 2:  # the perturbed state keeps the estimate's error
                cols["x_hat"][k, 1] = x_hat + offsets
        # u_{-1} = 0 (docs/design.md §2's default) before the first move
        u_prev = loop.u_prev if sc.switching else None
        model = {}
        if angles is not None:
            now = angles + turn * k
            stages = now[:, None] + turn * np.arange(config.horizon)  # (B, N)
            model["Bd"] = pmsm_model(PMSM, stages.ravel()).reshape(B, config.horizon, n, m)
            cols["angle"][k] = now
            cols["Bd"][k] = model["Bd"].reshape(B, -1)
        for v, xq in enumerate(states):
            sol = mpc.solve_batch(
                xq, loop.x_ref, available=masks, u_prev=u_prev, reference=reference, **model
            )
            cols["x_qs"][k, v] = xq
            if loop.x_ref is not None:
                cols["x_ref"][k, v] = loop.x_ref
            cols["u_prev"][k, v] = loop.u_prev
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
        if driver is not None:
            applied = _driven(driver, loop, masks, reference, sc.switching, plans)
            prev = np.asarray(sc.alphabet().label_of_pattern(applied) if sc.enumerable else prev, np.int32)
        if observers:
            for obs, pattern in zip(observers, applied, strict=True):
                obs.predict(pattern)
        loop.advance(applied, None if angles is None else (sc.Ad, model["Bd"][:, 0], sc.w))
        if process_rngs:
            scale = np.sqrt(config.process_noise)
            loop.x_qs = loop.x_qs + scale * np.array([rng.standard_normal(n) for rng in process_rngs])
    # order rows by trajectory, then step, then on-path before perturbed
    flat = {
        key: np.moveaxis(val, 2, 0).reshape(B * T * variants, *val.shape[3:]) for key, val in cols.items()
    }
    traj = np.repeat(ids, T * variants)
    step = np.tile(np.repeat(np.arange(T, dtype=np.int32), variants), B)
    # rows past n (the last trajectory may be cut short) are not part of the dataset
    start = first * config.rows_per_trajectory
    keep_rows = max(0, min(len(traj), config.n - start))
    optimal = flat["status"] == OPTIMAL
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
        estimate=bool(observers),
        moving=0 if angles is None else config.horizon * n * m,
    )
    arrays = {
        "trajectory": pa.array(traj[keep]),
        "step": pa.array(step[keep]),
        "x_qs": _fixed(flat["x_qs"][keep], schema.field("x_qs").type),
    }
    if observers:
        arrays["x_hat"] = _fixed(flat["x_hat"][keep], schema.field("x_hat").type)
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
    if angles is not None:
        arrays["angle"] = pa.array(flat["angle"][keep])
        arrays["Bd"] = _fixed(flat["Bd"][keep], schema.field("Bd").type)
    if config.dropout:
        arrays["mask"] = _fixed(flat["mask"][keep], schema.field("mask").type)
    if variants == 2:
        arrays["perturbed"] = pa.array(np.tile(np.arange(variants) == 1, B * T)[keep])
    table = pa.Table.from_arrays([arrays[f.name] for f in schema], schema=schema)
    return table, dropped


def _corrected(
    observers: list[Observer], rngs: list[np.random.Generator], x_qs: np.ndarray, variance: float
) -> np.ndarray:
    """Each trajectory's estimate (B, n) after measuring ``y = Cm x_qs + v``, ``v ~ N(0, variance·I)``."""
    Cm = observers[0].Cm
    y = x_qs @ Cm.T + np.sqrt(variance) * np.array([rng.standard_normal(len(Cm)) for rng in rngs])
    return np.array([obs.correct(row) for obs, row in zip(observers, y, strict=True)])


def metadata(
    config: GenerationConfig,
    *,
    rows: int | None = None,
    dropped: int | None = None,
    command: str | None = None,
) -> dict:
    """The provenance record stored under the ``mpcq`` schema-metadata key."""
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
        "label": LABEL_DEFINITION if sc.enumerable else NO_LABEL_DEFINITION,
        "rows": rows,
        "dropped_not_optimal": dropped,
        "keep_unsolved": config.keep_unsolved,
        "measurement": _measurement_record(config),
        "process_noise": config.process_noise,
        "driver": config.driver,
        "config_fingerprint": config.fingerprint(),
    }


def _measurement_record(config: GenerationConfig) -> dict | None:
    """What the ``x_hat`` column was estimated from (None without measurements)."""
    observer = config.observer()
    if observer is None:
        return None
    return {
        "Cm": observer.Cm.tolist(),
        "measurement_noise": config.measurement_noise,
        "observer": "steady-state Kalman filter from each trajectory's start, W = process_noise, "
        "V = measurement_noise",
        "gain": observer.gain.tolist(),
    }


def alphabet_record(sc: Scenario) -> dict:
    """The alphabet as a dataset records it; past the alphabet (m > 13 ternary channels)
    ``{"enumerable": False, "size": None, "pattern_count": "3^m as a decimal string"}``."""
    if not sc.enumerable:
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
    if is_pmsm_drive(sc):
        where = "at" if config.split == "test" else f"within N(0, {PMSM_START_SPREAD:g}² A²) of"
        angle = "evenly spaced with a seeded phase" if config.split == "test" else "uniform"
        return f"{where} the dq current references, rotor angles {angle}, turning by ω τ per step"
    if is_drive(sc):
        spread = "uniform" if config.split == "train" else "evenly spaced with a seeded phase"
        return f"the drive's steady state at electrical angles {spread}"
    if config.split == "train":
        return "uniform in the unit disk"
    return "evenly spaced on the unit circle, seeded phase"
