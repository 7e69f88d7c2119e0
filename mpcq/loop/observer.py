"""Observers behind the quantised controller (docs/design.md §9; the paper's future work).

The state is rarely measured whole: ``y_k = Cm x_k + v_k`` with ``Cm`` (p_m, n), not the tracking
output ``C``. An :class:`Observer` keeps an estimate in filter form around each solve:

* :meth:`Observer.correct` (measurement update) ``x̂ = x̂⁻ + L (y − Cm x̂⁻)``, the estimate the next
  solve uses;
* :meth:`Observer.predict` (time update) ``x̂⁻ ← A x̂ + B u + w`` with the applied pattern, and the
  step's own model where it moves (docs/design.md §7);
* :meth:`Observer.update` both, the time update with the last pattern and then the measurement
  update with the next ``y``, in one compiled call (the step between two solves).

:meth:`Observer.kalman` takes the steady-state Kalman gain ``L = P⁻ Cmᵀ (Cm P⁻ Cmᵀ + V)⁻¹`` with
``P⁻`` the stabilising solution of the discrete algebraic Riccati equation for process noise ``W``
and measurement noise ``V``; :meth:`Observer.luenberger` places the poles of the estimate error's
map ``(I − L Cm) A`` where asked. ``disturbance`` augments the model with a constant disturbance
``d`` on the dynamics, ``x⁺ = A x + B u + w + G d`` (``"state"``: ``G = I``; or a matrix ``G``
(n, n_d), at most as many disturbances as measurements), estimated with the state: handed to the
solves as their disturbance preview :meth:`Observer.preview`, it makes tracking offset-free under a
constant disturbance.

Examples
--------
>>> import numpy as np, mpcq
>>> sc = mpcq.load_scenario("chain3")  # observable from its first state
>>> obs = Observer.kalman(sc, [[1.0, 0.0, 0.0]], W=1e-4 * np.eye(3), V=[[1e-3]])
>>> obs.gain.shape, obs.correct([0.1]).shape
((3, 1), (3,))
>>> obs.predict(np.zeros(sc.m, np.int8))
>>> obs.update(np.zeros(sc.m, np.int8), [0.12]).shape  # the same two in one call
(3,)
>>> Observer.kalman(mpcq.load_scenario("paper"), [[1.0, 0.0]], W=1e-4, V=1e-3)
Traceback (most recent call last):
...
mpcq.common.errors.MpcqInputError: (Ad, Cm) is not observable from these 1 measurements: ...
"""

from __future__ import annotations

import importlib
from functools import cache
from typing import Any

import numpy as np
import scipy.linalg

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import stage_model
from mpcq.core.scenario import Scenario

__all__ = ["Observer", "covariance", "observable"]

#: what the compiled updates read y and u as (the checks on every call, as module names: cheaper)
_ARRAY, _FLOAT, _LEVELS = np.ndarray, np.dtype(np.float64), np.dtype(np.int8)
#: the estimates correct returns are rows of blocks of this many (one allocation per block)
_ROWS = 256


def _matrix(value: Any, shape: tuple[int, ...] | None, name: str) -> np.ndarray:
    try:
        arr = np.atleast_2d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise MpcqInputError(f"`{name}` must be a matrix of numbers") from None
    if shape is not None and arr.shape != shape:
        raise MpcqInputError(f"`{name}` must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MpcqInputError(f"`{name}` contains NaN or infinite entries")
    return arr


def covariance(value: Any, size: int, name: str) -> np.ndarray:
    """A noise covariance (``size`` × ``size``, symmetric semidefinite; a number or a vector is its
    diagonal of variances), checked with a one-line error naming ``name``.

    >>> covariance(0.25, 2, "V").tolist()
    [[0.25, 0.0], [0.0, 0.25]]
    """
    return _definite(value, size, name, strict=False)


def _definite(value: Any, size: int, name: str, strict: bool) -> np.ndarray:
    """A symmetric (semi)definite ``size × size`` weight; a vector is its diagonal."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim <= 1:
        arr = np.diag(np.broadcast_to(arr, (size,)).astype(float))
    arr = _matrix(arr, (size, size), name)
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12 * (1 + np.abs(arr).max())):
        raise MpcqInputError(f"`{name}` must be symmetric")
    low = float(np.linalg.eigvalsh(arr).min())
    scale = max(1.0, float(np.abs(arr).max()))
    if (strict and not low > 1e-12 * scale) or low < -1e-12 * scale:
        kind = "positive definite" if strict else "positive semidefinite"
        raise MpcqInputError(
            f"`{name}` must be {kind} (least eigenvalue {low:.3g}); e.g. a positive diagonal"
        )
    return (arr + arr.T) / 2


def observable(A: np.ndarray, Cm: np.ndarray) -> bool:
    """Whether ``(A, Cm)`` is observable: the observability matrix has rank n.

    >>> observable(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]]))
    True
    """
    n = A.shape[0]
    blocks, row = [], Cm
    for _ in range(n):
        blocks.append(row)
        row = row @ A
    return int(np.linalg.matrix_rank(np.vstack(blocks))) == n


class Observer:
    """A steady-state observer of a scenario's state from ``y = Cm x + v``, in filter form.

    Build it with :meth:`kalman` or :meth:`luenberger`.

    Attributes
    ----------
    scenario : Scenario
    Cm : ndarray (p_m, n)
        The measurement matrix.
    gain : ndarray (n_a, p_m)
        The filter gain ``L`` (``n_a = n``, or ``2n`` with a state disturbance).
    kind : str
        ``"kalman"`` or ``"luenberger"``.
    disturbance : ndarray (n, n_d) or None
        ``G`` of the constant disturbance ``G d`` on the dynamics estimated too (None: none).
    covariance : ndarray (n_a, n_a) or None
        The Kalman filter's steady prior covariance ``P⁻`` (None for a Luenberger observer).
    """

    def __init__(
        self,
        scenario: Scenario,
        Cm: np.ndarray,
        gain: np.ndarray,
        kind: str,
        disturbance: np.ndarray | None,
        x0: Any = None,
        covariance: np.ndarray | None = None,
    ) -> None:
        self.scenario = scenario
        self.Cm = Cm
        self.gain = np.ascontiguousarray(gain, dtype=float)
        self.kind = kind
        self.disturbance = disturbance
        self.covariance = covariance
        self._n = scenario.n
        A, Cmeas = _augmented(scenario.Ad, Cm, disturbance)
        self._step = _time_update(A, scenario.Bd, scenario.wvec)  # [A | B | g]
        kernels = _kernels()
        # the model, the gain, the prior and the posterior in one vector, so that an update is one
        # compiled call (mpcq.loop.observer_kernels); the views below read the estimates from it
        self._work = kernels.pack(Cmeas, self.gain, self._step)
        size, start = len(A), kernels.HEADER
        self._prior = self._work[start : start + size]
        self._posterior = self._work[start + size : start + 2 * size]
        self._rows = np.empty((_ROWS, self._n))  # where correct writes the estimates it returns
        self._sizes = (Cm.shape[0], scenario.m)  # (p_m, m), checked on every call
        self._correct, self._predict_with = kernels.correct, kernels.predict_with
        self._predict, self._predict_levels = kernels.predict, kernels.predict_levels
        self._predict_correct = kernels.predict_correct
        self._predict_levels_correct = kernels.predict_levels_correct
        self._x0 = None if x0 is None else _matrix(x0, (1, self._n), "x0")[0]
        self.reset()

    # ------------------------------------------------------------------ construction
    @classmethod
    def kalman(
        cls,
        scenario: Scenario,
        Cm: Any,
        W: Any,
        V: Any,
        x0: Any = None,
        *,
        disturbance: Any = None,
        disturbance_noise: Any = None,
    ) -> Observer:
        """The steady-state Kalman filter for process noise covariance ``W`` (n × n, or its
        diagonal) and measurement noise covariance ``V`` (p_m × p_m, definite).

        With a ``disturbance`` (``"state"`` or ``G``), ``disturbance_noise`` (n_d × n_d, default
        ``1e-2`` of ``W``'s mean diagonal) is the random walk the disturbance is modelled with (its
        size sets how fast the estimate follows it).
        """
        Cm = _measurement(scenario, Cm)
        disturbance = _disturbance(scenario, disturbance)
        p = Cm.shape[0]
        W = _definite(W, scenario.n, "W", strict=False)
        V = _definite(V, p, "V", strict=True)
        A, Ca = _augmented(scenario.Ad, Cm, disturbance)
        Wa = W
        if disturbance is not None:
            nd = disturbance.shape[1]
            if disturbance_noise is None:
                Wd = 1e-2 * max(float(np.mean(np.diag(W))), 1e-12) * np.eye(nd)
            else:
                Wd = _definite(disturbance_noise, nd, "disturbance_noise", strict=False)
            Wa = scipy.linalg.block_diag(W, Wd)
        _check_observable(A, Ca, disturbance)
        try:
            P = scipy.linalg.solve_discrete_are(A.T, Ca.T, Wa, V)
        except (np.linalg.LinAlgError, ValueError) as err:
            raise MpcqInputError(
                f"no stabilising Kalman filter for this Cm, W and V ({err}); give W weight on every "
                "state the measurements cannot see settle"
            ) from None
        gain = np.linalg.solve(Ca @ P @ Ca.T + V, Ca @ P).T
        return cls(scenario, Cm, gain, "kalman", disturbance, x0, covariance=(P + P.T) / 2)

    @classmethod
    def luenberger(
        cls,
        scenario: Scenario,
        Cm: Any,
        poles: Any,
        x0: Any = None,
        *,
        disturbance: Any = None,
    ) -> Observer:
        """The filter gain that places the eigenvalues of the estimate error's map ``(I − L Cm) A``
        at ``poles`` (n of them, or n + n_d with a disturbance; inside the unit disk; complex ones
        in conjugate pairs)."""
        Cm = _measurement(scenario, Cm)
        disturbance = _disturbance(scenario, disturbance)
        A, Ca = _augmented(scenario.Ad, Cm, disturbance)
        size = len(A)
        try:
            wanted = np.asarray(poles, dtype=complex).ravel()
        except (TypeError, ValueError):
            raise MpcqInputError(f"`poles` must be {size} numbers") from None
        if wanted.shape != (size,) or not np.all(np.isfinite(wanted)):
            raise MpcqInputError(
                f"`poles` must be {size} finite numbers (one per estimated state), got {wanted.shape}"
            )
        if not np.all(np.abs(wanted) < 1):
            raise MpcqInputError("`poles` must lie inside the unit disk (a stable estimate error)")
        _check_observable(A, Ca, disturbance)
        # the error map (I − L Ca) A = A − L (Ca A): a pole placement on the pair (A, Ca A)
        import scipy.signal  # scipy.signal is heavy to import and only this needs it

        try:
            placed = scipy.signal.place_poles(A.T, (Ca @ A).T, wanted)
        except (ValueError, np.linalg.LinAlgError) as err:
            raise MpcqInputError(f"the poles cannot be placed with this Cm ({err})") from None
        return cls(scenario, Cm, np.real(placed.gain_matrix.T), "luenberger", disturbance, x0)

    # ------------------------------------------------------------------ use
    @property
    def x_hat(self) -> np.ndarray:
        """The state estimate (n,): the corrected one after :meth:`correct`, else the prior."""
        return self._current()[: self._n].copy()

    @property
    def d_hat(self) -> np.ndarray | None:
        """The estimated disturbance ``d`` (n_d,) (None without a disturbance model)."""
        if self.disturbance is None:
            return None
        return self._current()[self._n :].copy()

    def preview(self, horizon: int) -> np.ndarray | None:
        """The solve's ``disturbance`` preview (N, n): ``G d̂`` held over the horizon (None without a
        disturbance model)."""
        d = self.d_hat
        return None if d is None else np.tile(self.disturbance @ d, (horizon, 1))

    def with_prior(self, x0: Any) -> Observer:
        """The same observer (gain and model) starting from the prior ``x0`` (n,) instead."""
        return Observer(self.scenario, self.Cm, self.gain, self.kind, self.disturbance, x0, self.covariance)

    def reset(self, x0: Any = None) -> None:
        """Start again from the prior ``x0`` (n,) (default: the one it was built with, else 0; the
        disturbance estimate from 0)."""
        self._prior[:] = self._posterior[:] = 0.0
        start = self._x0 if x0 is None else _matrix(x0, (1, self._n), "x0")[0]
        if start is not None:
            self._prior[: self._n] = self._posterior[: self._n] = start
        self._work[_kernels().CORRECTED] = 0.0  # holding a prior

    def _current(self) -> np.ndarray:
        """The posterior after :meth:`correct`, else the prior (a view)."""
        return self._posterior if self._work[_kernels().CORRECTED] else self._prior

    def correct(self, y: Any) -> np.ndarray:
        """The measurement update with ``y`` (p_m,); returns the estimate (n,) for the next solve."""
        # the compiled call reads y as float64 1-D without looking (any other array is converted)
        if type(y) is not _ARRAY or y.dtype is not _FLOAT or y.ndim != 1:
            y = _matrix(y, (1, self._sizes[0]), "y")[0]
        # one compiled call, which checks the size and finiteness too (a refused y changes nothing)
        rows = self._rows
        row = self._correct(self._work, y, rows)
        if row < 0 or row == _ROWS - 1:
            self._settle(row, y, None)
        return rows[row]

    def update(self, u: Any, y: Any) -> np.ndarray:
        """:meth:`predict` with the applied pattern ``u`` (m,), then :meth:`correct` with the next
        measurement ``y`` (p_m,), in one compiled call (the loop's step from one solve to the next,
        for little more than the cost of one of them); returns the estimate (n,). A refused ``u`` or
        ``y`` changes nothing. Where the model moves, call :meth:`predict` with it, then :meth:`correct`."""
        if type(y) is not _ARRAY or y.dtype is not _FLOAT or y.ndim != 1:
            y = _matrix(y, (1, self._sizes[0]), "y")[0]
        rows = self._rows
        if type(u) is _ARRAY and u.dtype is _LEVELS and u.ndim == 1:
            row = self._predict_levels_correct(self._work, u, y, rows)
        else:
            if type(u) is not _ARRAY or u.dtype is not _FLOAT or u.ndim != 1:
                u = _pattern(u)
            row = self._predict_correct(self._work, u, y, rows)
        if row < 0 or row == _ROWS - 1:
            self._settle(row, y, u)
        return rows[row]

    def _settle(self, row: int, y: np.ndarray, u: Any) -> None:
        """After a compiled update that wrote the estimates' block's last row, or none: the refusal
        for a negative ``row``, else a new block (the estimates returned keep the full one alive).
        Off the common path, so the common path pays one comparison."""
        if row < 0:
            self._refuse(row, y, u)
        self._rows = np.empty((_ROWS, self._n))

    def _refuse(self, code: int, y: np.ndarray | None, u: Any) -> None:
        """The one-line refusal for a compiled update's ``code``."""
        kernels = _kernels()
        if code == kernels.WRONG_PATTERN:
            m = self._sizes[1]
            raise MpcqInputError(f"`u` must be the applied pattern, {m} levels, got shape {np.shape(u)}")
        if code == kernels.WRONG_SIZE:
            raise MpcqInputError(f"`y` must be {self._sizes[0]} measurements, got shape {y.shape}")
        raise MpcqInputError("`y` contains NaN or infinite entries")

    def predict(self, u: Any, Ad: Any = None, Bd: Any = None, w: Any = None) -> None:
        """The time update with the applied pattern ``u`` (m,) and, where the model moves, this step's
        ``Ad`` (n, n), ``Bd`` (n, m), ``w`` (n,) (docs/design.md §7; None: the scenario's)."""
        # from the posterior, or (two predictions in a row) from the last prior
        moved = Ad is not None or Bd is not None or w is not None
        if not moved and type(u) is _ARRAY and u.dtype is _LEVELS and u.ndim == 1:
            refused = self._predict_levels(self._work, u)  # a pattern as the solvers return it
        else:
            if type(u) is not _ARRAY or u.dtype is not _FLOAT or u.ndim != 1:
                u = _pattern(u)
            if moved:
                refused = self._predict_with(self._work, self._moved(Ad, Bd, w), u)
            else:
                refused = self._predict(self._work, u)
        if refused:
            self._refuse(refused, None, u)

    def _moved(self, Ad: Any, Bd: Any, w: Any) -> np.ndarray:
        """``[A | B | g]`` with this step's ``Ad``, ``Bd``, ``w`` where given."""
        n, m = self._n, self._sizes[1]
        step = self._step.copy()
        size = len(step)
        if Ad is not None:
            step[:n, :n] = stage_model(Ad, (n, n), 1, "Ad")[0]
        if Bd is not None:
            step[:n, size : size + m] = stage_model(Bd, (n, m), 1, "Bd")[0]
        if w is not None:
            step[:n, -1] = stage_model(w, (n,), 1, "w")[0]
        return step


def _pattern(u: Any) -> np.ndarray:
    """The applied pattern as the float vector the compiled time update takes."""
    try:
        return np.asarray(u, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MpcqInputError("`u` must be the applied pattern, a vector of levels") from None


@cache
def _kernels():
    """The compiled updates (:mod:`mpcq.loop.observer_kernels`), imported with numba when the first
    observer is built, so ``import mpcq`` stays light."""
    return importlib.import_module("mpcq.loop.observer_kernels")


def _measurement(scenario: Scenario, Cm: Any) -> np.ndarray:
    arr = _matrix(Cm, None, "Cm")
    if arr.shape[1] != scenario.n:
        raise MpcqInputError(
            f"`Cm` must have n={scenario.n} columns (one per state of '{scenario.name}'), got {arr.shape}"
        )
    return arr


def _disturbance(scenario: Scenario, disturbance: Any) -> np.ndarray | None:
    """``G`` (n, n_d) of the disturbance model: None, ``"state"`` (the identity) or a matrix."""
    if disturbance is None:
        return None
    if isinstance(disturbance, str):
        if disturbance != "state":
            raise MpcqInputError(
                f"`disturbance` must be None, 'state' or a matrix G (n, n_d), got {disturbance!r}"
            )
        return np.eye(scenario.n)
    G = _matrix(disturbance, None, "disturbance")
    if G.shape[0] != scenario.n:
        raise MpcqInputError(f"`disturbance` G must have n={scenario.n} rows, got shape {G.shape}")
    return G


def _augmented(Ad: np.ndarray, Cm: np.ndarray, G: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The estimated model: ``(A, Cm)``, or with a disturbance ``([[A, G], [0, I]], [Cm, 0])``."""
    if G is None:
        return Ad, Cm
    n, nd = G.shape
    A = np.block([[Ad, G], [np.zeros((nd, n)), np.eye(nd)]])
    return A, np.hstack([Cm, np.zeros((Cm.shape[0], nd))])


def _time_update(A: np.ndarray, Bd: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``[A | B | g]`` of the estimated model's time update (zero input rows for a disturbance)."""
    size, n, m = len(A), len(Bd), Bd.shape[1]
    step = np.zeros((size, size + m + 1))
    step[:, :size] = A
    step[:n, size : size + m] = Bd
    step[:n, -1] = w
    return step


def _check_observable(A: np.ndarray, Ca: np.ndarray, disturbance: np.ndarray | None) -> None:
    if not observable(A, Ca):
        what = "(Ad, Cm)" if disturbance is None else "the state with its disturbance model"
        raise MpcqInputError(
            f"{what} is not observable from these {Ca.shape[0]} measurements: some states (or "
            "disturbances) never show in y; measure more outputs (rows of Cm)"
        )
