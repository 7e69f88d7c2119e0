"""Compiled decisions of :class:`~mpcq.heads.ChannelPolicy`: network, per-channel argmax and the
level search of its ``decode="search"`` setting, in one numba call.

The search minimises the MPC's own cost over the whole sequence in the least-squares form of
:func:`mpcq.solvers.sphere.least_squares_form`,

    J(U) = const + ‖b + AU‖² + Σ_i d_i U_i²,    b = offset @ [x_qs, x_ref],

by single-variable level changes (the best level of each variable in turn, until a pass changes
nothing), started from the heads' first pattern with the tail at 0. Each change is priced in
``O(p)`` with the residual ``r = b + AU`` kept up to date (``p = N·n`` rows, 12 for ``n = 4``,
``N = 3``), so a pass over the ``N·m`` variables costs about what one layer of the network does.
It ends in a local minimum of ``J`` (no single level change lowers it), or after
:data:`MAX_PASSES` passes, a bound that keeps the decision's time bounded. :mod:`mpcq.heads` imports
this module (and numba) on a policy's first decision; the kernels are cached on disk after their
first compile.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq._mlp_kernel import compiled_screen

screen_state = compiled_screen()  # the support screen shared with mpcq._mlp_kernel

__all__ = ["MAX_PASSES", "OUTSIDE_FLAG", "channel_kernels", "least_squares_value"]

#: the bit the single-decision kernel sets when the state leaves the support box
OUTSIDE_FLAG = 2
#: passes of the level search at most (it stops at a local minimum, in a few passes in practice)
MAX_PASSES = 32


@njit(cache=True)
def _network(xq, xr, first, layers, dims):
    """The network's outputs for one state pair: ``first`` stacks ``Wz`` (2n rows) and ``b1``;
    ``layers[l]`` a later layer's transposed weights with its bias as the last row."""
    n = xq.shape[0]
    H = dims[0]
    h = first[2 * n, :H].copy()
    for i in range(n):
        a, c = xq[i], xr[i]
        for j in range(H):
            h[j] += a * first[i, j] + c * first[n + i, j]
    for layer in range(layers.shape[0]):
        nin, nout = dims[layer], dims[layer + 1]
        out = layers[layer, nin, :nout].copy()
        for i in range(nin):
            a = h[i]
            if a > 0.0:
                for j in range(nout):
                    out[j] += a * layers[layer, i, j]
        h = out
    return h


@njit(cache=True)
def _argmax_levels(scores, grid, allowed, mask, U):
    """``U[:m]`` = each channel's best allowed level (0 where ``mask`` drops it); the rest 0."""
    m, G = allowed.shape
    for i in range(U.shape[0]):
        U[i] = 0.0
    for c in range(m):
        if not mask[c]:
            continue
        best, arg = -np.inf, -1
        for g in range(G):
            # strict: the first maximum, as np.argmax
            if allowed[c, g] and (arg < 0 or scores[c * G + g] > best):
                best, arg = scores[c * G + g], g
        U[c] = grid[arg]


@njit(cache=True)
def _search(xq, xr, At, offset, norms, d, grid, allowed, mask, U, r):
    """Single-variable level search on ``J`` from ``U`` (in place); ``mask`` fixes the first
    step's dropped channels at 0. Returns the passes made."""
    L, p = At.shape
    m, G = allowed.shape
    n = xq.shape[0]
    for a in range(p):
        s = 0.0
        for i in range(n):
            s += offset[a, i] * xq[i] + offset[a, n + i] * xr[i]
        r[a] = s
    for i in range(L):
        if U[i] != 0.0:
            for a in range(p):
                r[a] += At[i, a] * U[i]
    passes = 0
    changed = True
    while changed and passes < MAX_PASSES:
        changed = False
        passes += 1
        for i in range(L):
            c = i % m
            if i < m and not mask[c]:
                continue
            u = U[i]
            g = 0.0
            for a in range(p):
                g += At[i, a] * r[a]
            best, level = 0.0, u
            for k in range(G):
                if not allowed[c, k]:
                    continue
                v = grid[k]
                step = v - u
                if step == 0.0:
                    continue
                # J(U + step e_i) - J(U), exactly
                change = 2.0 * g * step + norms[i] * step * step + d[i] * (v * v - u * u)
                if change < best - 1e-15:
                    best, level = change, v
            if level != u:
                step = level - u
                for a in range(p):
                    r[a] += At[i, a] * step
                U[i] = level
                changed = True
    return passes


def _decide(xq, xr, first, layers, dims, box, grid, allowed, mask, search, At, offset, diag, U, r):
    """One decision into ``U`` (N·m,): the heads' first pattern, then the level search when
    ``search``; returns -1 for a non-finite input, else :data:`OUTSIDE_FLAG` when the state leaves
    the support box (``box``: the linear features' matrix (2n rows), their low and high rows)."""
    screen = screen_state(xq, xr, box)
    if screen < 0:
        return -1
    flag = OUTSIDE_FLAG if screen else 0
    scores = _network(xq, xr, first, layers, dims)
    _argmax_levels(scores, grid, allowed, mask, U)
    if search:
        _search(xq, xr, At, offset, diag[0], diag[1], grid, allowed, mask, U, r)
    return flag


@njit(cache=True)
def least_squares_value(At, offset, d, xq, xr, U):
    """``‖b + AU‖² + Σ_i d_i U_i²`` for one sequence ``U`` (N·m,) (``J`` less ``e_0ᵀQe_0``)."""
    L, p = At.shape
    n = xq.shape[0]
    total = 0.0
    for a in range(p):
        s = 0.0
        for i in range(n):
            s += offset[a, i] * xq[i] + offset[a, n + i] * xr[i]
        for i in range(L):
            s += At[i, a] * U[i]
        total += s * s
    for i in range(L):
        total += d[i] * U[i] * U[i]
    return total


@njit(cache=True)
def _decode_batch(scores, Xq, Xr, grid, allowed, masks, search, At, offset, diag, out):
    """:func:`_decide`'s decoding for precomputed scores (B, m·G): sequences into ``out`` (B, N·m)."""
    r = np.zeros(At.shape[1])
    for b in range(scores.shape[0]):
        _argmax_levels(scores[b], grid, allowed, masks[b], out[b])
        if search:
            _search(Xq[b], Xr[b], At, offset, diag[0], diag[1], grid, allowed, masks[b], out[b], r)


_SIG_DECIDE = (
    "int64(float64[::1], float64[::1], float64[:, ::1], float64[:, :, ::1], int64[::1], float64[:, ::1], "
    "float64[::1], boolean[:, ::1], boolean[::1], boolean, float64[:, ::1], float64[:, ::1], "
    "float64[:, ::1], float64[::1], float64[::1])"
)
_KERNELS: list = []


def channel_kernels() -> tuple:
    """``(decide, decode_batch)``, compiled on first use. ``decide`` has one fixed signature and is
    called through its entry point, which skips numba's type dispatch (microseconds of a decision
    of about twenty), so its arguments must be exactly of that type."""
    if not _KERNELS:
        decide = njit(_SIG_DECIDE, cache=True)(_decide)
        overload = decide.overloads.get(decide.signatures[0])
        _KERNELS.extend([getattr(overload, "entry_point", decide), _decode_batch])
    return tuple(_KERNELS)
