"""Closed-loop emulation: a policy steers the quantised system along the system to emulate.

At every step the reference advances by ``x_ref ← Φ x_ref`` and the quantised system by
``x_qs ← Ad x_qs + Bd u`` with ``u`` the pattern the policy chose. A policy is an
:class:`mpcq.MPC` (its optimal first pattern is applied) or any object with
``act(x_qs, x_ref, available=None) -> label``, whose label is applied with its cheapest available
pattern.

Examples
--------
>>> import numpy as np, mpcq
>>> sc = mpcq.load_scenario("paper")
>>> traj = mpcq.simulate(sc, mpcq.MPC(sc, horizon=2), x0=[1.0, 0.0], steps=5)
>>> traj.x_qs.shape, traj.labels.shape
((6, 2), (5,))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcq.checks import as_state
from mpcq.errors import MpcqInputError
from mpcq.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class ChannelDropout:
    """Random channel dropout: ``count`` channels per step, or each channel with probability ``p``.

    Examples
    --------
    >>> mask = ChannelDropout(count=1).sample(np.random.default_rng(0), 4)
    >>> int((~mask).sum())
    1
    """

    count: int = 0
    p: float = 0.0

    def __post_init__(self) -> None:
        if self.count < 0:
            raise MpcqInputError(f"dropout count must be >= 0, got {self.count}")
        if not 0.0 <= self.p < 1.0:
            raise MpcqInputError(f"dropout probability must be in [0, 1), got {self.p}")
        if self.count and self.p:
            raise MpcqInputError("give a dropout count or a probability, not both")

    @property
    def active(self) -> bool:
        return bool(self.count or self.p)

    def sample(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """A mask of available channels (True = available)."""
        mask = np.ones(m, dtype=bool)
        if self.count:
            if self.count >= m:
                raise MpcqInputError(f"cannot drop {self.count} of {m} channels every step")
            mask[rng.choice(m, size=self.count, replace=False)] = False
        elif self.p:
            mask &= rng.random(m) >= self.p
        return mask


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    x_ref, x_qs : ndarray (T+1, n)
        The emulated LTI trajectory and the quantised one (``x_ref`` is None for a tracking
        scenario, whose run follows ``reference`` instead).
    labels : ndarray (T,)
        Direction labels applied.
    patterns : ndarray (T, m) int8
        Patterns applied.
    masks : ndarray (T, m) bool or None
        Available channels per step (``None`` without dropout).
    status : list of str
        Solver status per step (``"policy"`` for a learned policy).
    """

    x_ref: np.ndarray
    x_qs: np.ndarray
    labels: np.ndarray
    patterns: np.ndarray
    masks: np.ndarray | None
    status: list
    #: (T+1, p) the output reference r_k followed, for a tracking scenario (None otherwise)
    reference: np.ndarray | None = None
    #: (p, n) the output matrix the reference is compared through (with ``reference``)
    C: np.ndarray | None = None

    @property
    def errors(self) -> np.ndarray:
        """``e = x_ref − x_qs`` per step, (T+1, n); for a tracking run ``r_k − C x_qs(k)``, (T+1, p)."""
        if self.reference is not None:
            return self.reference - self.x_qs @ self.C.T
        return self.x_ref - self.x_qs

    @property
    def tracking_cost(self) -> float:
        """``Σ_k ‖e_k‖²`` over the run (k = 1..T, after each move)."""
        return float(np.sum(self.errors[1:] ** 2))


def _held(u_prev: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The move when step limits admit no sequence: every channel holds its level, a dropped one
    goes to 0."""
    return u_prev if mask is None else np.where(mask, u_prev, 0).astype(np.int8)


def _as_dropout(dropout: Any) -> ChannelDropout:
    if dropout is None or isinstance(dropout, ChannelDropout):
        return dropout or ChannelDropout()
    if isinstance(dropout, (int, np.integer)) and not isinstance(dropout, bool):
        return ChannelDropout(count=int(dropout))
    if isinstance(dropout, float):
        return ChannelDropout(p=dropout)
    raise MpcqInputError(f"dropout must be a channel count (int) or a probability (float), got {dropout!r}")


def simulate(
    scenario: Scenario | str,
    policy: Any,
    x0: Any,
    steps: int,
    *,
    x_qs0: Any = None,
    dropout: Any = None,
    seed: int = 0,
    reference: Any = None,
) -> Trajectory:
    """Run ``policy`` closed loop for ``steps`` steps from ``x0``.

    A tracking scenario (no ``H``) follows ``reference`` instead of an emulated system: ``x0`` is
    then its initial state, and at step ``k`` the controller sees ``r_k .. r_{k+N}``.

    Parameters
    ----------
    scenario : Scenario or str
    policy : MPC or object with ``act(x_qs, x_ref, available=None) -> int``
    x0 : array (n,)
        Initial state of the system to emulate (and of the quantised one unless ``x_qs0``).
    steps : int
    x_qs0 : array (n,), optional
        A different initial quantised state.
    dropout : int, float or ChannelDropout, optional
        Channels dropped at random each step (int: how many; float: probability per channel).
    seed : int
        Seed of the dropout draws.
    reference : array (steps + N, p) or callable, optional
        A tracking scenario's output reference: ``r_0 .. r_{steps+N-1}`` as rows (``N`` the
        controller's horizon), or ``reference(k) -> (p,)``. Required for a tracking scenario.
    """
    from mpcq.mpc import MPC

    sc = load_scenario(scenario)
    if sc.tracking or reference is not None:
        return _simulate_tracking(sc, policy, x0, steps, reference, dropout, seed)
    x_ref = as_state(x0, sc.n, "x0")
    x_qs = x_ref.copy() if x_qs0 is None else as_state(x_qs0, sc.n, "x_qs0")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise MpcqInputError(f"steps must be a positive integer, got {steps!r}")
    drop = _as_dropout(dropout)
    rng = np.random.default_rng(seed)
    refs, states, labels, patterns, masks, status = [x_ref], [x_qs], [], [], [], []
    warm = None
    u_prev = np.zeros(sc.m, dtype=np.int8)  # switching terms measure the first move from it
    for _ in range(steps):
        mask = drop.sample(rng, sc.m) if drop.active else None
        if isinstance(policy, MPC):
            # the receding-horizon incumbent: last solution shifted by one step, then "do nothing"
            # (with switching terms: hold the last pattern, a transition every step limit allows)
            extra = {"u_prev": u_prev} if sc.switching else {}
            sol = policy.solve(x_qs, x_ref, available=mask, warm_start=warm, **extra)
            status.append(sol.status)
            if sol.status == "infeasible":  # the step limits cannot follow a dropout: channels hold or drop
                pattern = _held(u_prev, mask)
                label = int(sc.alphabet().label_of_pattern(pattern))
                warm = None
            else:
                pattern, label = sol.u[0], sol.first
                tail = sol.u[-1:] if sc.switching else np.zeros((1, sc.m), dtype=np.int8)
                warm = np.vstack([sol.u[1:], tail])
        elif not getattr(policy, "has_labels", True):
            # past the alphabet a policy gives patterns (DESIGN.md §5's act_pattern), no labels
            pattern = np.asarray(policy.act_pattern(x_qs, x_ref, available=mask), dtype=np.int8)
            if mask is not None and np.any(pattern[~mask] != 0):
                raise ValueError("the policy used a dropped channel")
            label = -1
            status.append("policy")
        else:
            # a learned policy of a switching scenario measures its move from u_prev too
            extra = {"u_prev": u_prev} if sc.switching else {}
            label = int(policy.act(x_qs, x_ref, available=mask, **extra))
            al = sc.alphabet(mask)
            if not al.contains(label):
                raise ValueError(f"the policy chose direction {label}, unavailable under the mask")
            pattern = al.patterns[al.position(label)]
            status.append("policy")
        x_qs = sc.Ad @ x_qs + sc.Bd @ pattern
        if sc.w is not None:
            x_qs = x_qs + sc.w
        x_ref = sc.Phi @ x_ref
        u_prev = np.asarray(pattern, dtype=np.int8)
        refs.append(x_ref)
        states.append(x_qs)
        labels.append(label)
        patterns.append(np.asarray(pattern, dtype=np.int8))
        masks.append(np.ones(sc.m, bool) if mask is None else mask)
    return Trajectory(
        x_ref=np.array(refs),
        x_qs=np.array(states),
        labels=np.array(labels, dtype=np.int64),
        patterns=np.array(patterns, dtype=np.int8),
        masks=np.array(masks) if drop.active else None,
        status=status,
    )


def _reference_rows(sc: Scenario, reference: Any, count: int) -> np.ndarray:
    """``r_0 .. r_{count-1}`` (count, p) from an array or a callable, checked."""
    if reference is None:
        raise MpcqInputError(
            f"scenario '{sc.name}' is a tracking scenario (no H to emulate): give simulate() a "
            f"reference, ({count}, {sc.p}) rows r_k or a function k -> r_k"
        )
    rows = np.array([reference(k) for k in range(count)], dtype=float) if callable(reference) else None
    if rows is None:
        rows = np.asarray(reference, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != sc.p or len(rows) < count:
        raise MpcqInputError(
            f"reference must hold at least {count} rows of {sc.p} outputs (steps + horizon), got {rows.shape}"
        )
    if not np.all(np.isfinite(rows)):
        raise MpcqInputError("reference contains NaN or infinite entries")
    return rows[:count]


def _simulate_tracking(sc, policy, x0, steps, reference, dropout, seed) -> Trajectory:
    """:func:`simulate` of a tracking run: the controller follows the reference window of each
    step with ``u_prev`` carried along; records the output reference beside the states."""
    from mpcq.alphabet import MAX_PATTERNS
    from mpcq.mpc import MPC

    x_qs = as_state(x0, sc.n, "x0")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise MpcqInputError(f"steps must be a positive integer, got {steps!r}")
    N = policy.horizon
    refs = _reference_rows(sc, reference, steps + N)
    drop = _as_dropout(dropout)
    rng = np.random.default_rng(seed)
    states, labels, patterns, masks, status = [x_qs], [], [], [], []
    u_prev = np.zeros(sc.m, dtype=np.int8)
    for k in range(steps):
        mask = drop.sample(rng, sc.m) if drop.active else None
        window = refs[k : k + N + 1] if N + 1 + k <= len(refs) else refs[-(N + 1) :]
        if isinstance(policy, MPC):
            sol = policy.solve(x_qs, None, available=mask, reference=window, u_prev=u_prev)
            status.append(sol.status)
            pattern = _held(u_prev, mask) if sol.status == "infeasible" else sol.u[0]
        else:
            pattern = policy.act_pattern(x_qs, None, available=mask, reference=window, u_prev=u_prev)
            status.append("policy")
        pattern = np.asarray(pattern, dtype=np.int8)
        enumerable = sc.pattern_count <= MAX_PATTERNS
        labels.append(int(sc.alphabet().label_of_pattern(pattern)) if enumerable else -1)
        x_qs = sc.Ad @ x_qs + sc.Bd @ pattern + sc.wvec
        u_prev = pattern
        states.append(x_qs)
        patterns.append(pattern)
        masks.append(np.ones(sc.m, bool) if mask is None else mask)
    return Trajectory(
        x_ref=None,
        x_qs=np.array(states),
        labels=np.array(labels, dtype=np.int64),
        patterns=np.array(patterns, dtype=np.int8),
        masks=np.array(masks) if drop.active else None,
        status=status,
        reference=refs[: steps + 1],
        C=sc.Cmat,
    )


@dataclass(frozen=True)
class ClosedLoopProtocol:
    """How closed loops are tested: ``starts`` points evenly on the unit circle (``n = 2``; seeded
    points uniform on the unit sphere for ``n > 2``, see :func:`start_points`), ``steps`` steps from
    each; start ``i`` draws its dropout masks from ``seed + i``, so every controller sees the same.

    :data:`PAPER_TEST_PROTOCOL` is the paper's: 12 starts × 70 steps (its 840 test samples);
    :data:`SPHERE_TEST_PROTOCOL` the one for ``n > 2`` scenarios (8 starts × 40 steps).

    Examples
    --------
    >>> import mpcq
    >>> runs = ClosedLoopProtocol(starts=2, steps=5).run(mpcq.MPC("paper", 2), "paper")
    >>> len(runs), runs[0].x_qs.shape
    (2, (6, 2))
    """

    starts: int = 12
    steps: int = 70
    seed: int = 0

    def __post_init__(self) -> None:
        if self.starts < 1 or self.steps < 1:
            raise MpcqInputError(f"a closed-loop test needs starts and steps >= 1, got {self}")

    @property
    def samples(self) -> int:
        """States visited: ``starts × steps``."""
        return self.starts * self.steps

    def run(self, controller: Any, scenario: Scenario | str, dropout: Any = 0) -> list[Trajectory]:
        """Closed-loop runs of ``controller`` (a policy or an MPC) from the protocol's starts."""
        sc = load_scenario(scenario)
        return [
            simulate(sc, controller, x0, self.steps, dropout=dropout, seed=self.seed + i)
            for i, x0 in enumerate(start_points(self.starts, sc.n, self.seed))
        ]


#: The paper's closed-loop test: 12 unit-circle starts × 70 steps, seed 0.
PAPER_TEST_PROTOCOL = ClosedLoopProtocol()
#: The closed-loop test of scenarios with ``n > 2`` states (issue 14's): 8 unit-sphere starts × 40 steps.
SPHERE_TEST_PROTOCOL = ClosedLoopProtocol(starts=8, steps=40)


def default_protocol(sc: Scenario) -> ClosedLoopProtocol:
    """The closed-loop test for ``sc``: the paper's on the plane, :data:`SPHERE_TEST_PROTOCOL` above it."""
    return PAPER_TEST_PROTOCOL if sc.n == 2 else SPHERE_TEST_PROTOCOL


def start_points(count: int, n: int = 2, seed: int = 0) -> np.ndarray:
    """``count`` closed-loop starts on the unit sphere of R^n: evenly spaced on the circle for
    ``n = 2`` (:func:`unit_circle_points`), seeded uniform draws (normalised Gaussians) above.

    >>> start_points(4, 2).round(3).tolist()
    [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [-0.0, -1.0]]
    >>> bool(np.allclose(np.linalg.norm(start_points(3, 4, seed=1), axis=1), 1.0))
    True
    """
    if n == 2:
        return unit_circle_points(count)
    if n < 2:
        return np.array([[1.0 if i % 2 == 0 else -1.0] for i in range(count)])
    d = np.random.default_rng(seed).normal(size=(count, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def unit_circle_points(count: int, phase: float = 0.0) -> np.ndarray:
    """``count`` points evenly spaced on the unit circle (the paper's test initial points)."""
    angles = phase + 2 * np.pi * np.arange(count) / count
    return np.column_stack([np.cos(angles), np.sin(angles)])


def trajectory_frame(trajectories: list[Trajectory]):
    """Trajectories as a pandas DataFrame: one row per step, vectors as flat ``name_i`` columns."""
    import pandas as pd

    frames = []
    for tid, traj in enumerate(trajectories):
        steps = len(traj.labels)
        cols: dict[str, Any] = {"trajectory": np.full(steps + 1, tid), "step": np.arange(steps + 1)}
        for name, arr in (("x_ref", traj.x_ref), ("x_qs", traj.x_qs), ("e", traj.errors)):
            for i in range(arr.shape[1]):
                cols[f"{name}_{i}"] = arr[:, i]
        # the move taken *from* step k; the final state has none
        cols["label"] = np.append(traj.labels, -1)
        for i in range(traj.patterns.shape[1]):
            cols[f"pattern_{i}"] = np.append(traj.patterns[:, i], 0).astype(np.int8)
        if traj.masks is not None:
            for i in range(traj.masks.shape[1]):
                cols[f"mask_{i}"] = np.append(traj.masks[:, i], True)
        cols["status"] = traj.status + [""]
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def check_format(fmt: str) -> None:
    """Trajectories are written as ``parquet`` or ``csv``."""
    if fmt not in ("parquet", "csv"):
        raise MpcqInputError(f"--format must be parquet or csv, got '{fmt}'")


@dataclass(frozen=True)
class SimulationReport:
    """``mpcq simulate``: a controller's closed loops from unit-circle starts (Fig. 2(a)), or
    unit-sphere ones above 2-D."""

    scenario: str
    title: str
    trajectories: list

    def rows(self) -> list[dict]:
        """Per start: the start, Σ‖e‖², max ‖e‖ and how many steps were not solved to optimality."""
        return [
            {
                "start": traj.x_ref[0].tolist(),
                "tracking_cost": traj.tracking_cost,
                "max_error": float(np.linalg.norm(traj.errors, axis=1).max()),
                # a learned policy's steps ("policy") are not solves
                "not_optimal": int(sum(s not in ("optimal", "policy") for s in traj.status)),
                "time_limit": int(sum(s == "time_limit" for s in traj.status)),
            }
            for traj in self.trajectories
        ]

    def to_markdown(self) -> str:
        steps = len(self.trajectories[0].labels)
        lines = [
            f"Closed loop ({self.title}), {steps} steps from {len(self.trajectories)} points on the unit "
            + ("circle:" if self.trajectories[0].x_qs.shape[1] == 2 else "sphere:"),
            "",
            "| start | Σ‖e‖² | max ‖e‖ | not optimal |",
            "|---|---|---|---|",
        ]
        for row in self.rows():
            start = " ".join(f"{v:+.3f}" for v in row["start"])
            lines.append(
                f"| {start} | {row['tracking_cost']:.4f} | {row['max_error']:.4f} | {row['not_optimal']} |"
            )
        return "\n".join(lines) + "\n"

    def write(self, out: Any, fmt: str = "parquet") -> list:
        """``trajectories.<fmt>`` (parquet or csv) and ``emulation.png`` into ``out`` (above 2-D the
        figure shows the error norms over time and the first two coordinates)."""
        from pathlib import Path

        from mpcq.io import atomic_path
        from mpcq.plots import plot_emulation

        check_format(fmt)
        out = Path(out)
        frame = trajectory_frame(self.trajectories)
        data_path = out / f"trajectories.{fmt}"
        with atomic_path(data_path) as tmp:
            if fmt == "parquet":
                frame.to_parquet(tmp, index=False)
            else:
                frame.to_csv(tmp, index=False)
        return [data_path, plot_emulation(self.trajectories, out / "emulation.png", title=self.title)]


def simulate_unit_circle(
    scenario: Scenario | str,
    controller: Any,
    *,
    points: int = 8,
    steps: int = 100,
    dropout: Any = None,
    seed: int = 0,
    progress: Any = None,
) -> SimulationReport:
    """``controller`` (an MPC or a policy) in closed loop from ``points`` starts evenly on the unit
    circle (2-D; seeded on the unit sphere above, :func:`start_points` with ``seed``); start ``i``
    draws its dropout from ``seed + i``. ``progress(done, total)`` after each start."""
    sc = load_scenario(scenario)
    if points < 1:
        raise MpcqInputError(f"--points must be >= 1, got {points}")
    if sc.tracking:
        raise MpcqInputError(
            f"scenario '{sc.name}' tracks an output reference: run mpcq.simulate(..., reference=...) "
            "from Python, or `mpcq simulate --scenario npc-drive` for the drive"
        )
    drop = _as_dropout(dropout)
    trajs = []
    for i, x0 in enumerate(start_points(points, sc.n, seed)):
        trajs.append(simulate(sc, controller, x0, steps, dropout=drop, seed=seed + i))
        if progress is not None:
            progress(i + 1, points)
    name = getattr(controller, "solver_name", type(controller).__name__)
    horizon = f"N={controller.horizon}, " if getattr(controller, "horizon", 0) else ""
    extra = f", dropout {drop.count or drop.p}" if drop.active else ""
    return SimulationReport(sc.name, f"{sc.name}: {horizon}{name}{extra}", trajs)
