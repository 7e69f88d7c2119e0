"""The receding-horizon problem of eq. 6 in the forms the solvers need.

For a scenario and a horizon ``N`` the MPC cost of a pattern sequence ``U = (u_0 … u_{N-1})`` is

    J(U) = Σ_{j<N} e_jᵀ Q e_j + u_jᵀ R u_j + e_Nᵀ P e_N,      e_j = ξ_j − ρ_j,

with ``ξ_{j+1} = Ad ξ_j + Bd u_j`` and ``ρ_{j+1} = Φ ρ_j``. Writing the error recursion directly,

    e_{j+1} = Ad e_j + w_j + Bd u_j,      w_j = (Ad − Φ) Φ^j ρ      (the drift; zero when Ad = Φ),

gives the *condensed* quadratic ``J = UᵀGU + 2fᵀU + c`` used by the MIQP/MILP/QP solvers, and the
stage-wise form used by the alphabet searches. ``j = 0``'s state term is a constant, kept in ``c``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from mpcq.common.checks import as_state, repeated, state_vector, within
from mpcq.common.compiled import compile_entry
from mpcq.common.errors import MpcqInputError
from mpcq.core.labels import breaks_step_limits, previous_patterns
from mpcq.core.scenario import DEFINITENESS_TOL, Scenario

__all__ = [
    "COST_LIMIT",
    "MODEL_LIMIT",
    "HorizonModel",
    "Instance",
    "difference_matrix",
    "general_condensed",
    "general_cost",
    "instance",
    "stage_model",
    "switching_effort",
]

#: The largest MPC cost ``J`` the solvers are handed: far below the float maximum (~1.8e308), so the
#: sums, bounds and tie tolerances they form on the way stay finite. See ``HorizonModel.state_limit``.
COST_LIMIT = 1e300


@dataclass(frozen=True, eq=False)
class HorizonModel:
    """Prediction matrices of one scenario over a horizon of ``N`` steps."""

    scenario: Scenario
    N: int

    def __post_init__(self) -> None:
        if not isinstance(self.N, (int, np.integer)) or isinstance(self.N, bool) or self.N < 1:
            raise MpcqInputError(f"the horizon must be an integer >= 1, got {self.N!r}")
        sc = self.scenario
        if sc.singular_R and not sc.allow_singular_R and not self.hessian_definite:
            raise MpcqInputError(
                f"scenario '{sc.name}': R is only positive semidefinite and the MPC's Hessian over "
                f"N={self.N} steps is singular (an input sequence with neither cost nor effect, e.g. "
                "a bridge's common mode): set `allow_singular_R` (allow_singular_R = true in the TOML "
                "file) to accept it, as the exact solvers do, or make R positive definite"
            )

    @cached_property
    def n(self) -> int:
        return self.scenario.n

    @cached_property
    def m(self) -> int:
        return self.scenario.m

    @cached_property
    def constant_affine(self) -> np.ndarray:
        """The affine terms ``g_j = w`` (N, n) of a solve without a disturbance preview, shared by
        those solves' instances (kept writeable so compiled kernels see one array type; never
        written)."""
        return np.tile(self.scenario.wvec, (self.N, 1))

    @cached_property
    def p(self) -> int:
        return self.scenario.p

    @cached_property
    def zero_prev(self) -> np.ndarray:
        """``u_prev = 0``, the default previous pattern (int64; never written)."""
        return np.zeros(self.m, dtype=np.int64)

    @cached_property
    def _checked_prev(self) -> dict:
        """``u_prev`` patterns already validated by :func:`instance` (few distinct ones occur)."""
        return {}

    # ------------------------------------------------------------------ stage-wise form
    @cached_property
    def phi_powers(self) -> np.ndarray:
        """``Φ^j`` for ``j = 0..N`` as an array (N+1, n, n)."""
        out = [np.eye(self.n)]
        for _ in range(self.N):
            out.append(self.scenario.Phi @ out[-1])
        return np.array(out)

    @cached_property
    def ad_powers(self) -> np.ndarray:
        """``Ad^j`` for ``j = 0..N`` as an array (N+1, n, n)."""
        out = [np.eye(self.n)]
        for _ in range(self.N):
            out.append(self.scenario.Ad @ out[-1])
        return np.array(out)

    @cached_property
    def drift_map(self) -> np.ndarray:
        """``(Ad − Φ) Φ^j`` for ``j < N``: ``w_j = drift_map[j] @ ρ``. Shape (N, n, n)."""
        diff = self.scenario.Ad - self.scenario.Phi
        return np.einsum("ab,jbc->jac", diff, self.phi_powers[: self.N])

    def drift(self, x_ref: np.ndarray) -> np.ndarray:
        """The drifts ``w_j`` (N, n) for a reference state ``x_ref``."""
        return self.drift_map @ x_ref

    @cached_property
    def weights(self) -> np.ndarray:
        """Error weights ``Q, …, Q, P`` for ``j = 0..N`` as (N+1, p, p)."""
        sc = self.scenario
        return np.array([sc.Q] * self.N + [sc.P])

    @cached_property
    def state_limit(self) -> float:
        """The largest ``|x|_∞`` of ``x_qs`` and ``x_ref`` that is safe: ``J`` stays below ``COST_LIMIT``.

        With ``|x_qs|_∞, |x_ref|_∞ ≤ s`` the input-free error ``z_j = Ad^j ξ − Φ^j ρ`` has
        ``‖z_j‖₂ ≤ √n s (‖Ad^j‖₂ + ‖Φ^j‖₂)``, so ``J(0) = Σ_j z_jᵀ W_j z_j ≤ κ s²`` with
        ``κ = n Σ_j ‖W_j‖₂ (‖Ad^j‖₂ + ‖Φ^j‖₂)²``. The optimum is at most ``J(0)``, and the sums and
        bounds the solvers form on the way are of the same order, so below the limit
        ``sqrt(COST_LIMIT / κ)`` (about 1e149 for the paper's scenario) they keep a factor of 1e8
        from overflowing; :class:`mpcq.MPC` refuses states beyond it.
        """
        with np.errstate(over="ignore", invalid="ignore"):
            # a tracking scenario has no Φ: its references are bounded like the states
            refs = np.eye(self.n)[None] if self.scenario.tracking else self.phi_powers
            stacks = (self.weights, self.ad_powers, refs)
            weight, ad, phi = (np.linalg.norm(stack, 2, axis=(1, 2)) for stack in stacks)
            weight = weight * np.linalg.norm(self.scenario.Cmat, 2) ** 2
            kappa = self.n * float(np.sum(weight * (ad + phi) ** 2))
            if not kappa > 0:  # zero weights: J is 0 for every state
                return float("inf") if kappa == 0 else 0.0
            return float(np.sqrt(COST_LIMIT / kappa))

    # ------------------------------------------------------------------ exact cost
    def cost(self, x_qs: np.ndarray, x_ref: np.ndarray, U: np.ndarray) -> np.ndarray | float:
        """``J`` of pattern sequence(s) ``U`` ((N, m) or (B, N, m)) by rolling the systems out."""
        sc = self.scenario
        U = np.asarray(U, dtype=float)
        single = U.ndim == 2
        U = U.reshape(-1, self.N, self.m)
        xi = np.broadcast_to(np.asarray(x_qs, float), (len(U), self.n)).copy()
        rho = np.asarray(x_ref, float).copy()
        total = np.zeros(len(U))
        for j in range(self.N):
            err = xi - rho
            total += np.einsum("bi,ij,bj->b", err, sc.Q, err)
            total += np.einsum("bi,ij,bj->b", U[:, j], sc.R, U[:, j])
            xi = xi @ sc.Ad.T + U[:, j] @ sc.Bd.T
            rho = sc.Phi @ rho
        err = xi - rho
        total += np.einsum("bi,ij,bj->b", err, sc.P, err)
        return float(total[0]) if single else total

    # ------------------------------------------------------------------ condensed form
    @cached_property
    def gamma(self) -> np.ndarray:
        """``Γ`` with ``e = z + Γ U`` stacked over ``j = 0..N``: shape ((N+1)n, Nm)."""
        n, m, N = self.n, self.m, self.N
        out = np.zeros(((N + 1) * n, N * m))
        for j in range(1, N + 1):
            for i in range(j):
                out[j * n : (j + 1) * n, i * m : (i + 1) * m] = self.ad_powers[j - 1 - i] @ self.scenario.Bd
        return out

    @cached_property
    def stacked_weight(self) -> np.ndarray:
        """Block-diagonal ``W = diag(Q, …, Q, P)`` (p × p blocks, on the outputs)."""
        p, N = self.scenario.p, self.N
        out = np.zeros(((N + 1) * p, (N + 1) * p))
        for j in range(N + 1):
            out[j * p : (j + 1) * p, j * p : (j + 1) * p] = self.weights[j]
        return out

    @cached_property
    def output_gamma(self) -> np.ndarray:
        """``(I ⊗ C) Γ``: the output errors are ``z + (I ⊗ C) Γ U`` (general class, docs/design.md §2)."""
        return np.kron(np.eye(self.N + 1), self.scenario.Cmat) @ self.gamma

    @cached_property
    def general_hessian(self) -> np.ndarray:
        """``G = ΓᵀCᵀWCΓ + I ⊗ R + Dᵀ(I ⊗ S)D`` (semidefinite; definite when R is)."""
        sc = self.scenario
        Gy = self.output_gamma
        g = Gy.T @ self.stacked_weight @ Gy + np.kron(np.eye(self.N), sc.R)
        if sc.S is not None:
            D = difference_matrix(self.N, self.m)
            g += D.T @ np.kron(np.eye(self.N), sc.S) @ D
        return (g + g.T) / 2

    @cached_property
    def hessian_definite(self) -> bool:
        """Whether :attr:`general_hessian` is positive definite (always, when ``R`` is): what the
        solvers that factor it need; with a semidefinite ``R`` it depends on the dynamics."""
        G = self.general_hessian
        scale = max(1.0, float(np.max(np.abs(G))))
        return bool(np.linalg.eigvalsh(G).min() > DEFINITENESS_TOL * scale)

    @cached_property
    def hessian(self) -> np.ndarray:
        """``G = ΓᵀWΓ + I_N ⊗ R`` (symmetric positive definite since R is)."""
        g = self.gamma.T @ self.stacked_weight @ self.gamma
        g += np.kron(np.eye(self.N), self.scenario.R)
        return (g + g.T) / 2

    def free_error(self, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """``z_j = Ad^j ξ − Φ^j ρ`` stacked for ``j = 0..N`` (the error with no input)."""
        return (self.ad_powers @ x_qs - self.phi_powers @ x_ref).ravel()

    def linear_term(self, x_qs: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, float]:
        """``(f, c)`` with ``J(U) = UᵀGU + 2fᵀU + c`` for the flattened ``U`` (length N·m)."""
        z = self.free_error(x_qs, x_ref)
        wz = self.stacked_weight @ z
        return self.gamma.T @ wz, float(z @ wz)


# ---------------------------------------------------------------------- the general class (docs/design.md §2)
class Instance(NamedTuple):
    """One solve of the general problem: the state, the output reference over the horizon, the
    previous pattern, the affine terms ``g_j = w_j + d_j`` of the dynamics and, for a model that
    moves (docs/design.md §7), the model of each stage.

    Build it with :func:`instance`, which validates and fills the defaults: every array is then a
    C-contiguous float64 one (``u_prev`` int64). A named tuple: built on every solve, it costs a
    fraction of a frozen dataclass.
    """

    x: np.ndarray  #: (n,) the state x_qs
    reference: np.ndarray  #: (N+1, p) r_0 .. r_N
    u_prev: np.ndarray  #: (m,) int, u_{-1}
    affine: np.ndarray  #: (N, n) g_j = w_j + d_j
    Ad: np.ndarray | None = None  #: (N, n, n) A_j of each stage; None: the scenario's
    Bd: np.ndarray | None = None  #: (N, n, m) B_j of each stage; None: the scenario's

    @property
    def moving(self) -> bool:
        """Whether the solve has its own ``Ad`` or ``Bd`` (a moving ``w`` is only an affine term)."""
        return self.Ad is not None or self.Bd is not None

    def stage_Ad(self, j: int, scenario: Scenario) -> np.ndarray:
        """``A_j``: this solve's, else the scenario's."""
        return scenario.Ad if self.Ad is None else self.Ad[j]

    def stage_Bd(self, j: int, scenario: Scenario) -> np.ndarray:
        """``B_j``: this solve's, else the scenario's."""
        return scenario.Bd if self.Bd is None else self.Bd[j]


def _general_matrix(value, shape: tuple[int, ...], name: str, fix: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MpcqInputError(f"{name} must be numbers of shape {shape}") from None
    if arr.shape != shape:
        raise MpcqInputError(f"{name} must have shape {shape}, got {arr.shape}; {fix}")
    if not np.all(np.isfinite(arr)):
        raise MpcqInputError(f"{name} contains NaN or infinite entries")
    return arr


def stage_model(value, shape: tuple[int, ...], N: int, name: str) -> np.ndarray:
    """A model array given for a solve, held (``shape``) or per stage (``(N, *shape)``), as the
    validated (N, *shape) C-contiguous, writeable float array (the compiled kernels take those)."""
    arr = _staged(value, shape, N, name)
    if not within(arr, MODEL_LIMIT):
        _refuse_model_values(arr, name)
    return arr


def _staged(value, shape: tuple[int, ...], N: int, name: str) -> np.ndarray:
    """:func:`stage_model` without its check of the values (:func:`instance` checks them all at once)."""
    staged = (N, *shape)
    arr = value
    if not (type(arr) is np.ndarray and arr.dtype is _FLOAT64):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise MpcqInputError(f"`{name}` must be numbers of shape {shape} or {staged}") from None
    held = arr.shape != staged
    if held and arr.shape != shape:
        raise MpcqInputError(
            f"`{name}` must have shape {shape} (held over the horizon) or {staged} (one per "
            f"stage of the N={N} horizon), got {arr.shape}"
        )
    if held:
        return repeated(arr, N)
    flags = arr.flags
    if flags.c_contiguous and flags.writeable:  # as a caller's own per-stage array usually is
        return arr
    return np.array(arr, order="C")


def _refuse_model_values(arr: np.ndarray, name: str) -> None:
    if not np.isfinite(arr).all():
        raise MpcqInputError(f"`{name}` contains NaN or infinite entries")
    raise MpcqInputError(
        f"`{name}` has entries up to {np.abs(arr).max():.3g}: the predictions would overflow; "
        f"scale the model so that every |entry| < {MODEL_LIMIT:.0e}"
    )


def _refuse_reference_values(ref: np.ndarray, limit: float) -> None:
    if not np.all(np.isfinite(ref)):
        raise MpcqInputError("reference contains NaN or infinite entries")
    raise MpcqInputError(
        f"reference is too large (entries up to {np.abs(ref).max():.3g}): the cost would "
        f"overflow; scale it so that every |entry| < {limit:.2g}"
    )


def _values_within(x, ref, Ad, Bd, w, state_limit, model_limit):
    """Whether ``x`` and ``ref`` are below ``state_limit`` and ``Ad``, ``Bd`` and ``w`` below
    ``model_limit`` in magnitude (False for NaN): one solve's values checked in one compiled call
    (a call per array cost a microsecond of a 20 µs solve)."""
    for arr, limit in ((x, state_limit), (ref.ravel(), state_limit), (w.ravel(), model_limit)):
        for v in arr:
            if not -limit < v < limit:
                return False
    for arr in (Ad.ravel(), Bd.ravel()):
        for v in arr:
            if not -model_limit < v < model_limit:
                return False
    return True


_FLOAT64 = np.dtype(np.float64)
_INT64 = np.dtype(np.int64)

#: The largest entry of a model passed to a solve: far below overflow over any horizon of the
#: few states a finite-control-set plant has (a scenario's own model is checked when it is built).
MODEL_LIMIT = 1e12


def instance(
    model: HorizonModel,
    x_qs: np.ndarray,
    x_ref: np.ndarray | None = None,
    *,
    reference=None,
    u_prev=None,
    disturbance=None,
    Ad=None,
    Bd=None,
    w=None,
) -> Instance:
    """The validated :class:`Instance` of one solve (docs/design.md §2 defaults: ``r_j = C Φ^j x_ref``,
    ``u_prev = 0``, no disturbance, the scenario's model; §7: ``Ad``, ``Bd`` and ``w`` held or per
    stage). ``x_qs`` is checked here (``x_ref`` by the caller); the shapes first, then every value
    of ``x_qs``, ``reference``, ``Ad``, ``Bd`` and ``w`` in one compiled pass, and only where that
    fails the per-array checks that say which is wrong (docs/design.md §7, the path of one solve)."""
    sc = model.scenario
    N, n, p = model.N, model.n, model.p
    limit = model.state_limit
    x = state_vector(x_qs, n, "x_qs")
    if reference is None:
        if sc.tracking:
            raise MpcqInputError(
                f"scenario '{sc.name}' has no system to emulate (no H): give a reference, a "
                f"({N + 1}, {p}) array r_0..r_N as `reference`"
            )
        if x_ref is None:
            raise MpcqInputError("give x_ref (the state of the system to emulate) or a reference")
        ref = (model.phi_powers @ x_ref) @ sc.Cmat.T
        checked_ref = _NONE_2D  # follows from x_ref, which the caller checked
    else:
        ref = reference
        if not (
            type(ref) is np.ndarray
            and ref.dtype is _FLOAT64
            and ref.shape == (N + 1, p)
            and ref.flags.c_contiguous
        ):
            ref = np.ascontiguousarray(
                _general_matrix(reference, (N + 1, p), "reference", f"one output (p={p}) per step r_0..r_N")
            )
        checked_ref = ref
    prev = _previous_pattern(model, u_prev)
    affine = model.constant_affine
    stages_w = None if w is None else _staged(w, (n,), N, "w")
    if stages_w is not None:
        affine = stages_w
    if disturbance is not None:
        affine = affine + _general_matrix(
            disturbance, (N, n), "disturbance", "one n-vector per step d_0..d_{N-1}"
        )
    stages_A = None if Ad is None else _staged(Ad, (n, n), N, "Ad")
    stages_B = None
    if Bd is not None:
        if not sc.pattern_labels:
            raise MpcqInputError(
                f"scenario '{sc.name}' labels its moves by their direction under its own Bd, which a "
                "moving Bd changes: build it with time_varying = true (labels by pattern) to pass `Bd`"
            )
        stages_B = _staged(Bd, (n, model.m), N, "Bd")
    check = _VALUES_WITHIN or _compile_values_within()
    if not check(
        x,
        checked_ref,
        _NONE_3D if stages_A is None else stages_A,
        _NONE_3D if stages_B is None else stages_B,
        _NONE_2D if stages_w is None else stages_w,
        limit,
        MODEL_LIMIT,
    ):
        as_state(x, n, "x_qs", limit)  # each raises its one line where it is the one at fault
        if not within(checked_ref, limit):
            _refuse_reference_values(checked_ref, limit)
        for name, arr in (("w", stages_w), ("Ad", stages_A), ("Bd", stages_B)):
            if arr is not None and not within(arr, MODEL_LIMIT):
                _refuse_model_values(arr, name)
    # Instance(...) without the named tuple's Python __new__
    return _NEW_TUPLE(Instance, (x, ref, prev, affine, stages_A, stages_B))


_NONE_2D, _NONE_3D = np.zeros((0, 0)), np.zeros((0, 0, 0))  # an argument not given
_NEW_TUPLE = tuple.__new__
_VALUES_WITHIN = None


def _compile_values_within():
    """:func:`_values_within` compiled on the first instance (numba stays out of ``import mpcq``)."""
    global _VALUES_WITHIN
    _VALUES_WITHIN = compile_entry(
        _values_within,
        "boolean(float64[::1], float64[:, ::1], float64[:, :, ::1], float64[:, :, ::1], float64[:, ::1], "
        "float64, float64)",
    )
    return _VALUES_WITHIN


def _previous_pattern(model: HorizonModel, u_prev) -> np.ndarray:
    """``u_prev`` (default 0) as validated int64 levels (:func:`~mpcq.core.labels.previous_patterns`),
    remembered per distinct pattern (few occur)."""
    if u_prev is None:
        return model.zero_prev
    raw = u_prev if type(u_prev) is np.ndarray else np.asarray(u_prev)
    # bytes alone where the dtype and shape are the usual ones (hashing a dtype costs more than the
    # bytes); the full key otherwise, so equal bytes of another dtype or shape are not confused
    usual = raw.dtype is _INT64 and raw.shape == (model.m,)
    key = raw.tobytes() if usual else (raw.dtype.str, raw.shape, raw.tobytes())
    known = model._checked_prev.get(key)
    if known is None:
        known = previous_patterns(model.scenario, raw)
        if len(model._checked_prev) < 4096:
            model._checked_prev[key] = known
    return known


def general_cost(model: HorizonModel, inst: Instance, U: np.ndarray) -> np.ndarray | float:
    """``J`` of docs/design.md §2 for pattern sequence(s) ``U`` ((N, m) or (B, N, m)) by rolling out;
    ``inf`` where a transition breaks a step limit."""
    sc = model.scenario
    U = np.asarray(U, dtype=float)
    single = U.ndim == 2
    U = U.reshape(-1, model.N, model.m)
    C = sc.Cmat
    x = np.broadcast_to(inst.x, (len(U), model.n)).copy()
    prev = np.broadcast_to(inst.u_prev.astype(float), (len(U), model.m))
    total = np.zeros(len(U))
    feasible = np.ones(len(U), bool)
    for j in range(model.N):
        err = x @ C.T - inst.reference[j]
        total += np.einsum("bi,ij,bj->b", err, sc.Q, err)
        u = U[:, j]
        total += np.einsum("bi,ij,bj->b", u, sc.R, u)
        delta = u - prev
        total += switching_effort(sc, delta)
        feasible &= ~breaks_step_limits(sc, delta)
        x = x @ inst.stage_Ad(j, sc).T + u @ inst.stage_Bd(j, sc).T + inst.affine[j]
        prev = u
    err = x @ C.T - inst.reference[model.N]
    total += np.einsum("bi,ij,bj->b", err, sc.P, err)
    total = np.where(feasible, total, np.inf)
    return float(total[0]) if single else total


def switching_effort(sc: Scenario, delta: np.ndarray) -> np.ndarray:
    """``ΔuᵀSΔu + s1ᵀ|Δu|`` over the last axis of ``delta`` (..., m)."""
    cost = np.zeros(delta.shape[:-1])
    if sc.S is not None:
        cost = cost + np.einsum("...i,ij,...j->...", delta, sc.S, delta)
    if sc.S1 is not None:
        cost = cost + np.abs(delta) @ sc.S1
    return cost


def general_condensed(model: HorizonModel, inst: Instance) -> tuple[np.ndarray, np.ndarray, float]:
    """``(G, f, c)`` with ``J(U) = UᵀGU + 2fᵀU + c + Σ_j s1ᵀ|Δu_j|`` for the flattened ``U`` (the
    squared switching term inside ``G`` and ``f``; the 1-norm term and the step limits are left to
    the solver). ``G`` is :attr:`HorizonModel.general_hessian`."""
    sc = model.scenario
    N, n, m = model.N, model.n, model.m
    # free response with the affine terms: x_j = Ad^j x + sum_{i<j} Ad^{j-1-i} g_i
    free = np.zeros((N + 1, n))
    free[0] = inst.x
    for j in range(N):
        free[j + 1] = sc.Ad @ free[j] + inst.affine[j]
    z = (free @ sc.Cmat.T - inst.reference).ravel()
    wz = model.stacked_weight @ z
    f = model.output_gamma.T @ wz
    c = float(z @ wz)
    if sc.S is not None:
        # Δu_0 = u_0 - u_prev: the u_prev part of Σ Δuᵀ S Δu is -2 u_prevᵀ S u_0 + u_prevᵀ S u_prev
        prev = inst.u_prev.astype(float)
        f[:m] -= sc.S @ prev
        c += float(prev @ sc.S @ prev)
    return model.general_hessian, f, c


def difference_matrix(N: int, m: int) -> np.ndarray:
    """``D`` with ``(D U)_j = u_j − u_{j−1}`` for ``j ≥ 1`` and ``u_0`` for ``j = 0`` (u_prev apart)."""
    return np.eye(N * m) - np.eye(N * m, k=-m)
