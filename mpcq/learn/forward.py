"""The forward pass of an :class:`~mpcq.learn.mlp.MLPPolicy` as one folded plan and one compiled kernel.

Every feature of :mod:`mpcq.learn.features` but the quantised direction is linear in ``z = [x_qs, x_ref]``,
and ``qdir``/``qres`` are linear in ``z`` and the nearest alphabet direction ``d*``. With the
standardisation folded in as well, the first layer's pre-activation is

    a1 = z @ Wz + Dq[k*] + u_prev @ Wu + vec(Bd) @ Wb + b1,    k* = argmin_k ‖z @ S − d_k‖²

(the ``u_prev`` term only where the policy uses the previous pattern, the ``Bd`` term only where
it uses the step's model), so the whole feature map
becomes a few small matrices and a table with one row per direction (:class:`ForwardPlan`). The
same plan drives the numba kernel behind ``MLPPolicy.act`` (features, network and masked argmax in
one call) and the ONNX graph of :mod:`mpcq.deploy.onnx`; its network (:func:`network`) is also
the per-channel policies' (:mod:`mpcq.learn.heads_kernel`). The kernel is compiled on its first
use and cached on disk (as the solvers' are).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from mpcq.common.checks import as_state, normalise_mask, state_vector, unit_vector
from mpcq.common.compiled import compile_entry

if TYPE_CHECKING:  # the policy class is built on this module
    from mpcq.learn.mlp import MLPPolicy

__all__ = [
    "CompiledForward",
    "ForwardPlan",
    "compiled_act",
    "compiled_forward",
    "forward_plan",
    "network",
    "pack_layers",
    "screen_state",
]

#: relative agreement the folded plan must reach with the policy's own feature map
PLAN_RTOL = 1e-9


@dataclass(frozen=True)
class ForwardPlan:
    """An MLP policy's forward pass with its features and standardisation folded into layer one.

    Attributes
    ----------
    Wz : ndarray (2n, H1)
        ``z = [x_qs, x_ref]`` to the first pre-activation.
    S : ndarray (2n, n)
        ``z`` to the step whose nearest direction the quantised features use.
    dirs : ndarray (Kd, n)
        The alphabet directions searched (``Kd = 0`` when no quantised feature is used).
    Dq : ndarray (Kd, H1)
        Each direction's contribution to the first pre-activation.
    b1 : ndarray (H1,)
    rest : list of (ndarray (in, out), ndarray (out,))
        The later layers, weights transposed; ReLU before each.
    Wu : ndarray (m, H1) or None
        The previous pattern's contribution, for a policy with the ``u_prev`` feature.
    Wb : ndarray (n·m, H1) or None
        The step's input matrix's contribution (row-major), for a policy with the ``Bd`` feature.
    """

    Wz: np.ndarray
    S: np.ndarray
    dirs: np.ndarray
    Dq: np.ndarray
    b1: np.ndarray
    rest: list
    Wu: np.ndarray | None = None
    Wb: np.ndarray | None = None

    @property
    def grid(self) -> bool:
        """Whether a nearest direction is searched."""
        return len(self.dirs) > 0

    def first_layer(
        self,
        x_qs: np.ndarray,
        x_ref: np.ndarray,
        u_prev: np.ndarray | None = None,
        Bd: np.ndarray | None = None,
    ) -> np.ndarray:
        """The first pre-activation (B, H1) for states (B, n) (and previous patterns (B, m), input
        matrices (B, n, m) where used), numpy: the part of the network the plan folds (the later
        layers are the policy's)."""
        z = np.concatenate([x_qs, x_ref], axis=1)
        h = z @ self.Wz + self.b1
        if self.Wu is not None:
            h = h + (np.zeros((len(z), len(self.Wu))) if u_prev is None else u_prev) @ self.Wu
        if self.Wb is not None:
            h = h + np.asarray(Bd, float).reshape(len(z), -1) @ self.Wb
        if self.grid:
            step = z @ self.S
            dist = ((step[:, None, :] - self.dirs[None, :, :]) ** 2).sum(axis=2)
            h = h + self.Dq[np.argmin(dist, axis=1)]
        return h

    def transformed(self, T: np.ndarray) -> ForwardPlan:
        """The plan of ``z -> policy(z @ T)``: a linear change of the input coordinates, absorbed."""
        return ForwardPlan(T @ self.Wz, T @ self.S, self.dirs, self.Dq, self.b1, self.rest, self.Wu, self.Wb)


def forward_plan(policy: MLPPolicy) -> ForwardPlan | None:
    """The :class:`ForwardPlan` of an :class:`~mpcq.learn.mlp.MLPPolicy`, or ``None`` when its feature
    map is not of the folded form (a feature this plan does not know).

    The plan is checked against the policy's own feature map on seeded random states before it is
    returned, so a feature map that changes shape is caught here rather than giving other moves.
    """
    fmap, sc = policy._features, policy.scenario
    n, m = sc.n, sc.m
    known = {"qdir", "qres", "u_prev", "Bd", *getattr(fmap, "_order", [])}
    if any(name not in known for name in fmap.names) or not hasattr(fmap, "_matrix"):
        return None
    matrix, order, h = fmap._matrix, fmap._order, sc.h
    widths = fmap.widths()
    starts = np.concatenate([[0], np.cumsum(widths)]).astype(int)
    G, Q, U = np.zeros((2 * n, starts[-1])), np.zeros((n, starts[-1])), np.zeros((m, starts[-1]))
    M = np.zeros((n * m, starts[-1]))
    step = matrix[:, -n:] if fmap._grid else np.zeros((2 * n, n))
    eye = np.eye(n)
    for p, name in enumerate(fmap.names):
        cols = slice(starts[p], starts[p + 1])
        if name == "u_prev":
            U[:, cols] = np.eye(m)
        elif name == "Bd":
            M[:, cols] = np.eye(n * m)
        elif name == "qdir":
            Q[:, cols] = eye / h
        elif name == "qres":
            G[:, cols], Q[:, cols] = step / h, -eye / h
        else:
            i = order.index(name)
            G[:, cols] = matrix[:, i * n : (i + 1) * n]
    W1t, b1 = policy._first
    dirs = fmap._dirs if fmap._grid else np.zeros((0, n))
    plan = ForwardPlan(
        Wz=G @ W1t,
        S=step if fmap._grid else np.zeros((2 * n, 0)),
        dirs=np.ascontiguousarray(dirs, dtype=float),
        Dq=dirs @ Q @ W1t,
        b1=np.asarray(b1, float),
        rest=[(np.ascontiguousarray(W), np.asarray(b, float)) for W, b in policy._rest],
        Wu=U @ W1t if "u_prev" in fmap.names else None,
        Wb=M @ W1t if "Bd" in fmap.names else None,
    )
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (64, n))
    Xr = X + rng.normal(scale=0.1, size=(64, n))
    up = rng.integers(-1, 2, (64, m)).astype(float) if plan.Wu is not None else None
    bd = rng.normal(size=(64, n, m)) if plan.Wb is not None else None
    want = policy._features(X, Xr, up, bd) @ W1t + b1
    got = plan.first_layer(X, Xr, up, bd)
    if not np.allclose(got, want, rtol=PLAN_RTOL, atol=PLAN_RTOL * (1 + np.abs(want).max())):
        return None
    return plan


#: added to the label a decision returns when its state lies outside the support box
OUTSIDE = 1 << 40
#: the pieces of the decisions, inlined into their compiled entry points (numba compiles them on
#: first use and caches them on disk)
_inlined = njit(cache=True, inline="always")


@_inlined
def screen_state(xq, xr, box):  # pragma: no cover - compiled
    """-1 for a non-finite state pair, 1 when its linear features leave the support box (``box``:
    their matrix (2n rows), then the low and high rows; no columns: no box), else 0. Shared by the
    compiled decisions of this module and :mod:`mpcq.learn.heads_kernel`."""
    n = xq.shape[0]
    for i in range(n):
        if not (np.isfinite(xq[i]) and np.isfinite(xr[i])):
            return -1
    for j in range(box.shape[1]):
        f = 0.0
        for i in range(n):
            f += xq[i] * box[i, j] + xr[i] * box[n + i, j]
        if f < box[2 * n, j] or f > box[2 * n + 1, j]:
            return 1
    return 0


@_inlined
def network(xq, xr, first, grid, layers, dims):  # pragma: no cover - compiled
    """The network's outputs (K,) for one state pair: the one compiled forward pass of every
    learned policy (the label classifier here, the per-channel heads of :mod:`mpcq.learn.heads`).

    ``first`` stacks ``Wz`` (2n rows), ``Dq`` (Kd rows) and ``b1``; ``grid`` stacks ``S`` (2n rows)
    and the Kd directions of the quantised features (none: Kd = 0); ``layers[l]`` holds a later
    layer's transposed weights with its bias as the last row, padded to the widest layer; ``dims``
    are the widths (H1, ..., K).
    """
    n = xq.shape[0]
    H = dims[0]
    kd = grid.shape[0] - 2 * n
    h = first[2 * n + kd, :H].copy()
    for i in range(n):
        a, c = xq[i], xr[i]
        for j in range(H):
            h[j] += a * first[i, j] + c * first[n + i, j]
    if kd > 0:
        step = np.zeros(n)
        for k in range(n):
            s = 0.0
            for i in range(n):
                s += xq[i] * grid[i, k] + xr[i] * grid[n + i, k]
            step[k] = s
        best, arg = np.inf, 0
        for d in range(kd):
            dist = 0.0
            for k in range(n):
                diff = step[k] - grid[2 * n + d, k]
                dist += diff * diff
            if dist < best:  # strict: the first of tied directions, as np.argmin
                best, arg = dist, d
        for j in range(H):
            h[j] += first[2 * n + arg, j]
    active = np.empty(layers.shape[1], dtype=np.int64)
    for layer in range(layers.shape[0]):
        nin, nout = dims[layer], dims[layer + 1]
        # ReLU as a list of the positive units, built without a branch: a data-dependent branch
        # per unit mispredicts about half the time, which cost more than the arithmetic saved
        count = 0
        for i in range(nin):
            active[count] = i
            count += np.int64(h[i] > 0.0)
        out = layers[layer, nin, :nout].copy()
        t = 0
        while t + 4 <= count:  # four rows per pass over out: a quarter of its loads and stores
            i0, i1, i2, i3 = active[t], active[t + 1], active[t + 2], active[t + 3]
            a0, a1, a2, a3 = h[i0], h[i1], h[i2], h[i3]
            for j in range(nout):
                out[j] += (a0 * layers[layer, i0, j] + a1 * layers[layer, i1, j]) + (
                    a2 * layers[layer, i2, j] + a3 * layers[layer, i3, j]
                )
            t += 4
        while t < count:
            i = active[t]
            a = h[i]
            for j in range(nout):
                out[j] += a * layers[layer, i, j]
            t += 1
        h = out
    return h


def _decide(xq, xr, first, grid, layers, dims, blocked, box):  # pragma: no cover - compiled
    """Label of the best unblocked direction for one state pair; -1 for a non-finite input; the
    label plus :data:`OUTSIDE` when the state leaves the support box (``box`` stacks the linear
    features' matrix (2n rows) and their support's low and high rows; no columns: no box). Few
    arguments, because each one costs the dispatcher time."""
    screen = screen_state(xq, xr, box)
    if screen < 0:
        return -1
    outside = OUTSIDE if screen else 0
    h = network(xq, xr, first, grid, layers, dims)
    best, arg = -np.inf, -1
    for k in range(h.shape[0]):
        if not blocked[k] and (arg < 0 or h[k] > best):  # strict: the first maximum, as np.argmax
            best, arg = h[k], k
    return arg + outside


#: the one signature the kernel is compiled for (the arrays CompiledForward packs)
SIGNATURE = (
    "int64(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[:, :, ::1], "
    "int64[::1], boolean[::1], float64[:, ::1])"
)
_KERNEL: list = []


def _kernel():
    """The compiled kernel's entry point: with one fixed signature the call can skip numba's
    type dispatch (a microsecond here), so every argument must be exactly of that type."""
    if not _KERNEL:
        _KERNEL.append(compile_entry(_decide, SIGNATURE))
    return _KERNEL[0]


def pack_layers(width: int, rest: list) -> tuple[np.ndarray, np.ndarray]:
    """``(layers, dims)`` of :func:`network`: the layers after the first (transposed weights, bias)
    with the bias as the last row, padded to the widest; ``dims`` the widths from the first
    layer's ``width`` on."""
    widths = [width, *(len(b) for _, b in rest)]
    layers = np.zeros((len(rest), max(widths) + 1, max(widths)))
    for k, (Wt, b) in enumerate(rest):
        layers[k, : Wt.shape[0], : Wt.shape[1]] = Wt
        layers[k, Wt.shape[0], : len(b)] = b
    return layers, np.array(widths, dtype=np.int64)


class CompiledForward:
    """One policy's compiled decision: its plan packed once into the kernel's few arrays."""

    def __init__(self, plan: ForwardPlan) -> None:
        if not plan.rest:
            raise ValueError("the kernel takes plans with a hidden layer")
        _kernel()  # compiled (or loaded from the cache) now, not at the first decision
        n = plan.Wz.shape[0] // 2
        self._first = np.vstack([plan.Wz, plan.Dq, plan.b1[None, :]])
        # a previous pattern enters layer one linearly: folded into the bias row, per pattern; the
        # step's input matrix too, per decision (it moves continuously)
        self._Wu = plan.Wu
        self._Wb = plan.Wb
        self._with_prev: dict[bytes, np.ndarray] = {}
        self.zero_state = np.zeros(n)  #: x_ref for policies whose features do not use it
        self.shape = (n,)  #: the shape of a state
        self._grid = np.vstack([plan.S if plan.grid else np.zeros((2 * n, n)), plan.dirs])
        self._layers, self._dims = pack_layers(len(plan.b1), plan.rest)
        self.free = np.zeros(self._dims[-1], dtype=np.bool_)  #: the "nothing blocked" mask
        #: the support box the kernel checks (see :meth:`with_support`); none by default
        self.box = np.zeros((2 * n + 2, 0))

    def with_support(self, matrix: np.ndarray, low: np.ndarray, high: np.ndarray) -> CompiledForward:
        """Check the support box of the linear features ``[x_qs, x_ref] @ matrix`` in the kernel."""
        self.box = np.ascontiguousarray(np.vstack([matrix, low[None, :], high[None, :]]), dtype=float)
        return self

    def _first_for(self, u_prev: np.ndarray | None) -> np.ndarray:
        """Layer one with ``u_prev @ Wu`` added to its bias row (cached: few patterns occur)."""
        if self._Wu is None:
            return self._first
        prev = np.zeros(len(self._Wu)) if u_prev is None else u_prev
        key = prev.tobytes()
        first = self._with_prev.get(key)
        if first is None:
            first = self._first.copy()
            first[-1] += np.asarray(prev, float) @ self._Wu
            if len(self._with_prev) < 4096:
                self._with_prev[key] = first
        return first

    def __call__(
        self,
        xq: np.ndarray,
        xr: np.ndarray,
        blocked: np.ndarray,
        u_prev: np.ndarray | None = None,
        Bd: np.ndarray | None = None,
    ) -> int:
        """The label (``-1`` when an input is not finite); ``Bd`` the step's checked input matrix
        for a plan with the ``Bd`` term."""
        # the kernel is looked up, not kept, so a policy that has decided still pickles
        kernel = _KERNEL[0] if _KERNEL else _kernel()
        first = self._first if self._Wu is None else self._first_for(u_prev)
        if self._Wb is not None:
            first = first.copy()
            first[-1] += Bd.reshape(-1) @ self._Wb
        return kernel(xq, xr, first, self._grid, self._layers, self._dims, blocked, self.box)


def compiled_forward(policy: MLPPolicy) -> CompiledForward | None:
    """The policy's :class:`CompiledForward`, built on first use and kept on the policy; ``None``
    for a policy the kernel does not take (a feature map not of the folded form, no hidden layer)."""
    fast = policy.__dict__.get("_compiled_forward", _UNSET)
    if fast is _UNSET:
        plan = forward_plan(policy)
        fast = None if plan is None or not plan.rest else CompiledForward(plan)
        if fast is not None and getattr(policy, "_zbox", None) is not None:
            fast.with_support(*policy._zbox)
        policy._compiled_forward = fast
    return fast


_UNSET = object()


def compiled_act(
    policy: MLPPolicy,
    x_qs: Any,
    x_ref: Any,
    available: Any = None,
    u_prev: np.ndarray | None = None,
    Bd: np.ndarray | None = None,
) -> int | None:
    """``MLPPolicy.act`` in one compiled call: features, network and masked argmax; ``None`` when the
    policy has no compiled form. ``u_prev`` (m,) is the checked previous pattern of a switching
    scenario (its step limits block labels), ``Bd`` (n, m) the step's checked input matrix for a
    policy with that feature. Bad input raises the same one-line errors as the numpy path."""
    fast = policy.__dict__.get("_compiled_forward", _UNSET)
    if fast is _UNSET:
        fast = compiled_forward(policy)
    if fast is None or (x_ref is None and policy._features.uses_x_ref):
        return None  # the numpy path (or its error for a missing x_ref)
    xq, xr = x_qs, fast.zero_state if x_ref is None else x_ref
    if not (unit_vector(xq, fast.shape) and unit_vector(xr, fast.shape)):
        n = policy._n
        xq = state_vector(x_qs, n, "x_qs")
        xr = fast.zero_state if x_ref is None else state_vector(x_ref, n, "x_ref")
    blocked = fast.free
    if available is not None or u_prev is not None:
        mask = None if available is None else normalise_mask(available, policy.scenario.m)
        found = policy._unavailable(mask, u_prev)
        if found is not None:
            blocked = found
    label = fast(xq, xr, blocked, u_prev, Bd)
    if label < 0:  # a NaN or infinite entry: as_state says which
        as_state(x_qs, policy._n, "x_qs")
        if x_ref is not None:
            as_state(x_ref, policy._n, "x_ref")
    if label >= OUTSIDE:
        label -= OUTSIDE
        policy._note_outside()
    return int(label)
