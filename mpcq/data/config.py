"""What determines a dataset's rows: :class:`GenerationConfig`, the splits' defaults and the
documented columns."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.core.scenarios.pmsm_drive import PMSM, is_pmsm_drive
from mpcq.loop.observer import Observer
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL

__all__ = [
    "CHUNK_TRAJECTORIES",
    "DEFAULT_TRAIN_PERTURB",
    "PMSM_TRAIN_PERTURB",
    "FEATURES",
    "LABEL_DEFINITION",
    "NO_LABEL_DEFINITION",
    "TEST_N",
    "TEST_STEPS",
    "TRAIN_N",
    "TRAIN_STEPS",
    "GenerationConfig",
    "test_split_config",
    "tracking_reference",
    "train_split_config",
]

#: Trajectories per chunk (a chunk is one task and one part file).
CHUNK_TRAJECTORIES = 64

#: ``mpcq generate``'s default --perturb for the train split: half the rows off the closed-loop
#: path, so a policy learns what to do once it has erred (0 for the test split).
DEFAULT_TRAIN_PERTURB = 0.02

#: The train split's default --perturb for ``pmsm-drive``, whose states are currents in A (its
#: closed loop ripples by about 3 A RMS at N = 3; 0.02 A would change no label).
PMSM_TRAIN_PERTURB = 2.0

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
    "angle": "the electrical rotor angle θ(k) at the step (rad; pmsm-drive, whose Bd turns with it)",
    "Bd": "the row's solve model: the input matrices Bd(θ(k) + j ω τ), j = 0..N-1, flattened "
    "(pmsm-drive; the surrogate feature Bd is the first stage)",
    "x_hat": "a Kalman filter's estimate of x_qs(k) from y = Cm x_qs + v (datasets made with "
    "`measure`); the label is still the MPC's move at the true x_qs(k)",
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
        Default :data:`DEFAULT_TRAIN_PERTURB` for the train split (:data:`PMSM_TRAIN_PERTURB` A for
        ``pmsm-drive``), 0 for the test split.
    dropout : int
        Channels dropped at random at every step (the mask is recorded).
    time_limit : float or None
        Seconds per solve; a solve that hits it is not optimal and its row is not labelled.
    keep_unsolved : bool
        Keep rows whose solve was not optimal (label -1, with their status) instead of dropping them.
    measure : tuple of rows, optional
        ``Cm`` (p_m, n): rows also carry ``x_hat``, a steady-state Kalman filter's estimate of
        ``x_qs`` from ``y = Cm x_qs + v`` (docs/design.md §9), started from the trajectory's start
        and run beside it (which the MPC still drives from the true state, its label): a policy trained on
        ``x_hat`` learns the move that is best for the state behind the estimate.
    measurement_noise : float
        Variance of each measurement's noise ``v`` (> 0 with ``measure``; the filter's ``V``).
    process_noise : float
        Variance of the noise added to each state after each step (the filter's ``W``).
    driver : str, optional
        Who moves the trajectories (DAgger, :mod:`mpcq.learn.dagger`): a policy's identity (its
        description and checkpoint fingerprint), recorded and fingerprinted; the policy itself is
        handed to :func:`~mpcq.data.runners.generate`. Every row is still labelled by the MPC; only
        the move applied to the trajectory is the driver's. None: the MPC drives.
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
    measure: tuple[tuple[float, ...], ...] | None = None
    measurement_noise: float = 0.0
    process_noise: float = 0.0
    driver: str | None = None
    scenario_data: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.split not in ("train", "test"):
            raise MpcqInputError(f"`split` must be train or test, got '{self.split}'")
        if not self.scenario_data:
            sc = load_scenario(self.scenario)
            object.__setattr__(self, "scenario_data", sc.to_dict())
        test = self.split == "test"
        moving = is_pmsm_drive(self.scenario_object())
        for key, train_default, test_default in (
            ("n", TRAIN_N, TEST_N),
            ("steps", TRAIN_STEPS, TEST_STEPS),
            ("perturb", PMSM_TRAIN_PERTURB if moving else DEFAULT_TRAIN_PERTURB, 0.0),
        ):
            if getattr(self, key) is None:
                object.__setattr__(self, key, test_default if test else train_default)
        if not isinstance(self.n, int) or self.n < 1:
            raise MpcqInputError(f"`n` must be a positive integer, got {self.n!r}")
        if not isinstance(self.steps, int) or self.steps < 1:
            raise MpcqInputError(f"`steps` must be a positive integer, got {self.steps!r}")
        if not (math.isfinite(self.perturb) and self.perturb >= 0):
            raise MpcqInputError(f"`perturb` must be a standard deviation >= 0, got {self.perturb}")
        if self.dropout < 0:
            raise MpcqInputError(f"`dropout` must be >= 0, got {self.dropout}")
        m = len((self.scenario_data.get("B") or self.scenario_data["Bd"])[0])
        if self.dropout >= m:
            raise MpcqInputError(f"cannot drop {self.dropout} of {m} channels every step")
        for key in ("measurement_noise", "process_noise"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise MpcqInputError(f"`{key}` must be a variance >= 0, got {value!r}")
        if self.measure is not None:
            rows = np.atleast_2d(np.asarray(self.measure, dtype=float))
            object.__setattr__(self, "measure", tuple(tuple(float(v) for v in row) for row in rows))
            if not self.measurement_noise > 0:
                raise MpcqInputError(
                    "`measure` needs `measurement_noise` > 0 (the variance of v in y = Cm x + v)"
                )
            self.observer()  # refuses a Cm of the wrong width or an unobservable pair in one line
        elif self.measurement_noise:
            raise MpcqInputError("`measurement_noise` needs `measure` (the rows of Cm)")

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

    def observer(self) -> Observer | None:
        """The Kalman filter of the ``x_hat`` column (None without ``measure``)."""
        if self.measure is None:
            return None
        W = self.process_noise
        return Observer.kalman(self.scenario_object(), self.measure, W, self.measurement_noise)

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


def tracking_reference(sc: Scenario, horizon: int) -> np.ndarray:
    """The reference ``r_0..r_N`` (N+1, p) of a tracking scenario's dataset rows: zero, the output
    origin (npc-drive's output is the current error ``i_s − i_ref``: its reference oscillator lives
    in the state), and ``pmsm-drive``'s dq current references. Other references are a scenario's
    own affair (``mpc.solve(reference=...)``)."""
    if is_pmsm_drive(sc):
        return np.tile([PMSM.i_d_ref, PMSM.i_q_ref], (horizon + 1, 1))
    return np.zeros((horizon + 1, sc.p))
