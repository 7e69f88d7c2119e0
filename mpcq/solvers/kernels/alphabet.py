"""Compiled inner loops of the ``exact`` solver (numba, cached on disk after the first compile).

Everything here works on plain arrays so one compiled function serves every scenario. The
alphabet search keeps its whole state in a workspace of arrays, so a solve can be run in slices of
a few hundred nodes and stopped between slices when a time limit is reached. A single decision is
one call of :func:`solve_one`'s entry point (fixed signature, the constants and the workspace packed
in a few arrays, the search inlined into it), which also writes the answer's patterns.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq.common.compiled import entry_point
from mpcq.solvers.kernels.lq import affine_cost_to_go

__all__ = [
    "DEPTH",
    "IVAL",
    "NCAND",
    "NODES",
    "OVERFLOW",
    "SIGNATURE",
    "conclude",
    "finish",
    "lattice_dp",
    "lattice_many",
    "lexicographic_search",
    "model_constants",
    "pick",
    "prepare",
    "resume",
    "run_one",
    "search",
    "seed_incumbent",
    "sequence_cost",
    "solve_many",
    "solve_one",
    "split_model",
    "split_tables",
    "split_workspace",
    "step_tables",
    "workspace",
]

# integer workspace slots
DEPTH, NODES, NCAND, OVERFLOW = 0, 1, 2, 3

#: The search's parts are inlined into the entry points: a compiled call passing many arrays costs
#: more (about 10 ns an array, counting its references) than the work of a node.
_inlined = njit(cache=True, inline="always")


@_inlined
def _quad(x, M):
    n = x.shape[0]
    total = 0.0
    for a in range(n):
        row = 0.0
        for b in range(n):
            row += M[a, b] * x[b]
        total += x[a] * row
    return total


@_inlined
def _tie(best):
    return 1e-9 * (1.0 + abs(best))


@_inlined
def prepare(x_qs, x_ref, drift_map, T, Kc, Lm, Ad, err0, w, s, c):
    """Fill the error ``err0``, the drifts ``w`` and the affine part ``(s, c)`` of the LQ bound
    (:func:`~mpcq.solvers.kernels.lq.affine_cost_to_go` in the error form: ``g = w``, ``r = 0``)."""
    N, n = w.shape
    for i in range(n):
        err0[i] = x_qs[i] - x_ref[i]
    for j in range(N):
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += drift_map[j, a, b] * x_ref[b]
            w[j, a] = acc
    affine_cost_to_go(Ad, T, Kc, Lm, w, s, c, None, None, None, None)


@_inlined
def _offer(total, seq, last, ival, fval, cand_cost, cand_seq):
    """Record a leaf: keep every sequence within the tie tolerance of the best cost found."""
    N = cand_seq.shape[1]
    if total < fval[0]:
        fval[0] = total
        limit = total + _tie(total)
        kept = 0
        for r in range(ival[NCAND]):
            if cand_cost[r] <= limit:
                cand_cost[kept] = cand_cost[r]
                for j in range(N):
                    cand_seq[kept, j] = cand_seq[r, j]
                kept += 1
        ival[NCAND] = kept
    if total <= fval[0] + _tie(fval[0]):
        r = ival[NCAND]
        if r < cand_cost.shape[0]:
            cand_cost[r] = total
            for j in range(N - 1):
                cand_seq[r, j] = seq[j]
            cand_seq[r, N - 1] = last
            ival[NCAND] = r + 1
        else:
            ival[OVERFLOW] = 1


@_inlined
def _expand(j, err, acc, Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order, grad, limit, kept):
    """Value of every child of a node at depth ``j``: cost so far plus the LQ bound of the tail.

    With ``b = Ad e + w_j`` and ``V(x) = xᵀSx + 2sᵀx + c`` the child of direction ``d`` is worth
    ``acc + eᵀQe + V(b) + 2(Sb + s)ᵀd + [dᵀSd + cost(d)]``; the bracket is precomputed (``dS``).
    At the last step ``S = P, s = 0, c = 0`` and the value is the exact cost of the leaf.

    Children whose value exceeds ``limit`` (the incumbent plus the tie tolerance) are dropped: the
    incumbent only improves, so :func:`search` would cut them when it reached them. The others are
    left in ``vals``/``order`` (``kept[j]`` of them) in label order, unsorted: the search selects
    the least one at each visit, as few are visited before a cut (cheaper than sorting all of them).
    """
    n = err.shape[0]
    K = cnt[j]
    for a in range(n):
        t = w[j, a]
        for b in range(n):
            t += Ad[a, b] * err[b]
        base[j, a] = t
    head = acc + _quad(err, Q) + _quad(base[j], S[j + 1]) + c[j + 1]
    for a in range(n):
        t = s[j + 1, a]
        for b in range(n):
            t += S[j + 1, a, b] * base[j, b]
        grad[a] = t
        head += 2.0 * s[j + 1, a] * base[j, a]
    count = 0
    for k in range(K):
        lin = 0.0
        for a in range(n):
            lin += grad[a] * D[j, k, a]
        v = head + 2.0 * lin + dS[j, k]
        if v - 1e-12 * (1.0 + abs(v)) > limit:  # the search's own cut, with its slack
            continue
        vals[j, count] = v
        order[j, count] = k
        count += 1
    kept[j] = count


@_inlined
def _select(j, r, vals, order, kept):
    """Move the least child among ``r..kept[j]-1`` (ties: the smaller label) to slot ``r``: the
    children are visited in the order of a stable sort by value."""
    best, kb, at = vals[j, r], order[j, r], r
    for q in range(r + 1, kept[j]):
        v = vals[j, q]
        if v < best or (v == best and order[j, q] < kb):
            best, kb, at = v, order[j, q], q
    vals[j, at] = vals[j, r]
    order[j, at] = order[j, r]
    vals[j, r] = best
    order[j, r] = kb


@_inlined
def _limit(fval):
    return fval[0] + _tie(fval[0])


@_inlined
def search(
    err0,
    Ad,
    Q,
    w,
    S,
    s,
    c,
    D,
    dcost,
    dS,
    cnt,
    budget,
    ival,
    fval,
    err,
    acc,
    pos,
    seq,
    base,
    vals,
    order,
    cand_cost,
    cand_seq,
    kept,
    grad,
):
    """Run (or resume) the depth-first search for at most ``budget`` more nodes; True when done.

    Start with ``ival[DEPTH] = -2`` (not started). Children are visited in order of their bound
    and cut once the bound exceeds the best cost plus the tie tolerance (and a 1e-12 slack).
    """
    N, n = w.shape
    stop = ival[NODES] + budget
    if ival[DEPTH] == -2:
        err[0, :] = err0
        acc[0] = 0.0
        pos[0] = 0
        ival[DEPTH] = 0
        ival[NODES] += 1
        _expand(0, err0, 0.0, Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order, grad, _limit(fval), kept)
    while ival[DEPTH] >= 0:
        j = ival[DEPTH]
        if j == N - 1:  # children are leaves: the least first, then the others that tie with it
            if kept[j] > 0:
                _select(j, 0, vals, order, kept)
                for r in range(kept[j]):
                    if vals[j, r] <= _limit(fval):
                        _offer(vals[j, r], seq, order[j, r], ival, fval, cand_cost, cand_seq)
            ival[DEPTH] = j - 1
            continue
        if ival[NODES] >= stop:
            return False
        r = pos[j]
        if r >= kept[j]:
            ival[DEPTH] = j - 1
            continue
        _select(j, r, vals, order, kept)
        bound = vals[j, r]
        if bound - 1e-12 * (1.0 + abs(bound)) > _limit(fval):
            ival[DEPTH] = j - 1
            continue
        k = order[j, r]
        pos[j] = r + 1
        seq[j] = k
        child = j + 1
        for a in range(n):
            err[child, a] = base[j, a] + D[j, k, a]
        acc[child] = acc[j] + _quad(err[j], Q) + dcost[j, k]
        pos[child] = 0
        ival[DEPTH] = child
        ival[NODES] += 1
        _expand(
            child, err[child], acc[child], Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order, grad,
            _limit(fval), kept,
        )  # fmt: skip
    return True


@_inlined
def sequence_cost(err0, Ad, Q, P, w, D, dcost, positions):
    """``J`` of a direction sequence given by its positions in the per-step alphabets."""
    N, n = w.shape
    err = err0.copy()
    nxt = np.empty(n)
    total = 0.0
    for j in range(N):
        k = positions[j]
        total += _quad(err, Q) + dcost[j, k]
        for a in range(n):
            t = w[j, a] + D[j, k, a]
            for b in range(n):
                t += Ad[a, b] * err[b]
            nxt[a] = t
        err[:] = nxt
    return total + _quad(err, P)


@_inlined
def seed_incumbent(total, positions, ival, fval, cand_cost, cand_seq):
    """Offer a known sequence (e.g. the shifted previous solution) before the search starts."""
    N = positions.shape[0]
    _offer(total, positions[: N - 1], positions[N - 1], ival, fval, cand_cost, cand_seq)


@_inlined
def pick(ival, fval, cand_cost, cand_seq):
    """Index of the lexicographically smallest candidate within the tie tolerance of the best."""
    N = cand_seq.shape[1]
    limit = fval[0] + _tie(fval[0])
    winner = -1
    for r in range(ival[NCAND]):
        if cand_cost[r] > limit:
            continue
        if winner < 0:
            winner = r
            continue
        for j in range(N):
            if cand_seq[r, j] != cand_seq[winner, j]:
                if cand_seq[r, j] < cand_seq[winner, j]:
                    winner = r
                break
    return winner


@njit(cache=True)
def lexicographic_search(err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, target, out):
    """The lexicographically smallest sequence with cost <= ``target`` (fallback on many ties).

    Depth-first in label order, cutting children whose bound exceeds ``target``; the first leaf
    found is the answer. Writes positions to ``out`` and returns its cost (inf if none).
    """
    N, n = w.shape
    err = np.empty((N + 1, n))
    acc = np.zeros(N + 1)
    pos = np.zeros(N, dtype=np.int64)
    seq = np.zeros(N, dtype=np.int64)
    err[0, :] = err0
    depth = 0
    nxt = np.empty(n)
    while depth >= 0:
        j = depth
        if pos[j] >= cnt[j]:
            pos[j] = 0
            depth -= 1
            continue
        k = pos[j]
        pos[j] += 1
        q = _quad(err[j], Q)
        for a in range(n):
            t = w[j, a] + D[j, k, a]
            for b in range(n):
                t += Ad[a, b] * err[j, b]
            nxt[a] = t
        here = acc[j] + q + dcost[j, k]
        seq[j] = k
        if j == N - 1:
            total = here + _quad(nxt, P)
            if total <= target:
                out[:] = seq
                return total
            continue
        lin = 0.0
        for a in range(n):
            lin += s[j + 1, a] * nxt[a]
        bound = here + _quad(nxt, S[j + 1]) + 2.0 * lin + c[j + 1]
        if bound - 1e-12 * (1.0 + abs(bound)) > target:
            continue
        err[j + 1, :] = nxt
        acc[j + 1] = here
        pos[j + 1] = 0
        depth = j + 1
    return np.inf


@_inlined
def _reset(ival, fval):
    ival[DEPTH] = -2
    ival[NODES] = 0
    ival[NCAND] = 0
    ival[OVERFLOW] = 0
    fval[0] = np.inf


@_inlined
def finish(err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, ival, fval, cand_cost, cand_seq, out_pos):
    """Write the chosen sequence's positions to ``out_pos`` and return its cost."""
    if ival[NCAND] == 0:  # no leaf reached (out of time at once): the caller falls back
        return np.inf
    if ival[OVERFLOW] == 1:
        return lexicographic_search(
            err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, fval[0] + _tie(fval[0]), out_pos
        )
    r = pick(ival, fval, cand_cost, cand_seq)
    out_pos[:] = cand_seq[r]
    return cand_cost[r]


# ---------------------------------------------------------------------- packed arguments
# Each array handed to a compiled function from Python costs its dispatcher time (tens of ns), so
# the entry points take the constants and the workspace packed in a few arrays. Each split below is
# one plain-slicing function, compiled for the kernels and called as is from Python, so the two
# sides cannot disagree on a layout.


def model_constants(drift_map, T, Kc, Lm, S, Ad, Q, P) -> np.ndarray:
    """The per-model constants stacked in one (5N + 4, n, n) array (see :func:`split_model`)."""
    return np.ascontiguousarray(np.concatenate([drift_map, T, Kc, Lm, S, Ad[None], Q[None], P[None]]))


def split_model(M, N):
    """``(drift_map, T, Kc, Lm, S, Ad, Q, P)`` of :func:`model_constants`."""
    return (
        M[:N], M[N : 2 * N], M[2 * N : 3 * N], M[3 * N : 4 * N], M[4 * N : 5 * N + 1], M[5 * N + 1],
        M[5 * N + 2], M[5 * N + 3],
    )  # fmt: skip


def step_tables(dcost, dS, cnt, idle, labels) -> tuple[np.ndarray, np.ndarray]:
    """One set of per-step alphabets as ``(DC, PI)``: the float tables ``dcost``, ``dS`` (N, kmax)
    stacked, and the integers ``cnt`` (N,), ``idle`` (N,: each step's position of the zero
    pattern) and ``labels`` (the first step's full-alphabet labels) in a row (see :func:`split_tables`)."""
    DC = np.ascontiguousarray(np.concatenate([dcost, dS]), dtype=np.float64)
    PI = np.concatenate([cnt, idle, labels]).astype(np.int64)
    return DC, PI


def split_tables(DC, PI, N):
    """``(dcost, dS, cnt, idle, labels)`` of :func:`step_tables`."""
    return DC[:N], DC[N:], PI[:N], PI[N : 2 * N], PI[2 * N :]


def workspace(N: int, n: int, kmax: int, candidates: int) -> tuple:
    """A search workspace ``(E, F, vals, IW, order, cand_seq)`` (see :func:`split_workspace`)."""
    return (
        np.zeros((4 * N + 4, n)),
        np.zeros(2 * N + 3 + candidates),
        np.zeros((N, kmax)),
        np.zeros(IVAL + 4 * N, dtype=np.int64),
        np.zeros((N, kmax), dtype=np.int64),
        np.zeros((candidates, N), dtype=np.int64),
    )


#: integer slots of the workspace's header (DEPTH, NODES, NCAND, OVERFLOW and spare ones)
IVAL = 8


def split_workspace(E, F, IW, N):
    """The named parts of :func:`workspace`'s ``E``, ``F`` and ``IW``: ``(err0, w, s, err, base, grad,
    c, acc, fval, cand_cost, ival, pos, seq, kept, out)``."""
    return (
        E[0], E[1 : N + 1], E[N + 1 : 2 * N + 2], E[2 * N + 2 : 3 * N + 3], E[3 * N + 3 : 4 * N + 3],
        E[4 * N + 3], F[: N + 1], F[N + 1 : 2 * N + 2], F[2 * N + 2 : 2 * N + 3], F[2 * N + 3 :],
        IW[:IVAL], IW[IVAL : IVAL + N], IW[IVAL + N : IVAL + 2 * N], IW[IVAL + 2 * N : IVAL + 3 * N],
        IW[IVAL + 3 * N : IVAL + 4 * N],
    )  # fmt: skip


# inlined where they are used, so the views cost nothing (a call would count references on each)
_split_model = njit(cache=True, inline="always")(split_model)
_split_tables = njit(cache=True, inline="always")(split_tables)
_split_workspace = njit(cache=True, inline="always")(split_workspace)


@_inlined
def run_one(x_qs, x_ref, M, D, DC, PI, E, F, vals, IW, order, cand_seq, warm_pos, budget):
    """One solve in one call: set up, seed with ``warm_pos`` (if its first entry is >= 0), search
    up to ``budget`` nodes and, when the search completed, pick the answer (positions in ``out``).

    Returns the chosen cost, or NaN when the budget ran out first (resume with :func:`resume`).
    """
    N = D.shape[0]
    drift_map, T, Kc, Lm, S, Ad, Q, P = _split_model(M, N)
    dcost, dS, cnt, _, _ = _split_tables(DC, PI, N)
    err0, w, s, err, base, grad, c, acc, fval, cand_cost, ival, pos, seq, kept, out = _split_workspace(
        E, F, IW, N
    )
    prepare(x_qs, x_ref, drift_map, T, Kc, Lm, Ad, err0, w, s, c)
    _reset(ival, fval)
    if warm_pos[0] >= 0:
        seed_incumbent(
            sequence_cost(err0, Ad, Q, P, w, D, dcost, warm_pos), warm_pos, ival, fval, cand_cost, cand_seq
        )
    if not resume(M, D, DC, PI, E, F, vals, IW, order, cand_seq, budget):
        return np.nan
    return finish(err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, ival, fval, cand_cost, cand_seq, out)


@_inlined
def resume(M, D, DC, PI, E, F, vals, IW, order, cand_seq, budget):
    """:func:`search` on the packed arguments: at most ``budget`` more nodes; True when done."""
    N = D.shape[0]
    _, _, _, _, S, Ad, Q, _ = _split_model(M, N)
    dcost, dS, cnt, _, _ = _split_tables(DC, PI, N)
    err0, w, s, err, base, grad, c, acc, fval, cand_cost, ival, pos, seq, kept, _ = _split_workspace(
        E, F, IW, N
    )
    return search(
        err0, Ad, Q, w, S, s, c, D, dcost, dS, cnt, budget, ival, fval, err, acc, pos, seq, base, vals,
        order, cand_cost, cand_seq, kept, grad,
    )  # fmt: skip


@_inlined
def conclude(M, D, DC, PI, pat, E, F, vals, IW, order, cand_seq, total, u):
    """After a search that stopped (``total`` is NaN) or ended: the answer's patterns in ``u`` (N, m)
    and ``(cost, nodes, first label)``. A search stopped before its first leaf does nothing (every
    step's zero pattern)."""
    N = D.shape[0]
    _, _, _, _, S, Ad, Q, P = _split_model(M, N)
    dcost, _, cnt, idle, labels = _split_tables(DC, PI, N)
    err0, w, s, _, _, _, c, _, fval, cand_cost, ival, _, _, _, out = _split_workspace(E, F, IW, N)
    if np.isnan(total):
        total = finish(err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, ival, fval, cand_cost, cand_seq, out)
    if not np.isfinite(total):
        out[:] = idle
        total = sequence_cost(err0, Ad, Q, P, w, D, dcost, out)
    for j in range(N):
        for i in range(u.shape[1]):
            u[j, i] = pat[j, out[j], i]
    return total, ival[NODES], labels[out[0]]


#: the one signature :func:`solve_one` is compiled for (the arrays ``AlphabetBranchAndBound`` packs)
SIGNATURE = (
    "Tuple((float64, int64, int64))(float64[::1], float64[::1], float64[:, :, ::1], float64[:, :, ::1], "
    "float64[:, ::1], int64[::1], int8[:, :, ::1], float64[:, ::1], float64[::1], float64[:, ::1], "
    "int64[::1], int64[:, ::1], int64[:, ::1], int64[::1], int64, int8[:, ::1])"
)


def _solve_one(x_qs, x_ref, M, D, DC, PI, pat, E, F, vals, IW, order, cand_seq, warm_pos, budget, u):
    """:func:`run_one` and, when the search ended, :func:`conclude`: ``(cost, nodes, first label)``
    with the patterns in ``u``; ``(NaN, nodes, -1)`` when the budget ran out first."""
    total = run_one(x_qs, x_ref, M, D, DC, PI, E, F, vals, IW, order, cand_seq, warm_pos, budget)
    if np.isnan(total):
        return total, IW[NODES], -1
    return conclude(M, D, DC, PI, pat, E, F, vals, IW, order, cand_seq, total, u)


#: compiled at import (or loaded from the cache): the one body of the search that is compiled
_compiled_solve_one = njit(SIGNATURE, cache=True)(_solve_one)


def solve_one():
    """The compiled :func:`_solve_one`'s entry point (:func:`mpcq.common.compiled.entry_point`):
    every argument must be exactly of its signature's type (C-contiguous, those dtypes; the caller
    guarantees it)."""
    return entry_point(_compiled_solve_one)


@njit(cache=True)
def solve_many(X, Xr, M, D, DC, PI, pat, E, F, vals, IW, order, cand_seq, U, out_cost, out_nodes):
    """Solve a batch of instances sharing one set of per-step alphabets, with no time limit: the
    patterns in ``U`` (B, N, m), the costs and node counts in ``out_cost``, ``out_nodes``."""
    no_warm = np.full(D.shape[0], -1, dtype=np.int64)
    for i in range(X.shape[0]):
        out_cost[i], out_nodes[i], _ = _compiled_solve_one(
            X[i], Xr[i], M, D, DC, PI, pat, E, F, vals, IW, order, cand_seq, no_warm, 1 << 62, U[i]
        )


# ---------------------------------------------------------------------- lattice dynamic programming
@njit(cache=True)
def lattice_dp(err0, w, Q, P, Bas, Z, dcost, cnt, reach, V, out_pos):
    """Exact dynamic programming over the lattice of reachable errors (``Ad = I``, lattice alphabet).

    With ``Ad = I`` and every direction a lattice vector ``Bas @ z`` (``z`` integer), the error after
    ``j`` steps is ``e_0 + Σ_{i<j} w_i + Bas @ n`` for an integer ``n`` with ``|n_a| <= reach_a · j``,
    so the cost-to-go is a table over those ``n``: ``V_N(n) = eᵀPe``, ``V_j(n) = eᵀQe +
    min_k [cost_k + V_{j+1}(n + z_k)]``. The forward pass then picks at each step the first position
    (label order) whose exact completion stays within ``J* + tie(J*)``: the lexicographically smallest
    sequence within the tie tolerance, the canonical answer. ``V`` is a (N+1, size) workspace.
    Writes positions to ``out_pos``; returns ``(J*, states evaluated)``.
    """
    N, n = w.shape
    off = np.zeros((N + 1, n))  # e_0 + cumulative drift
    for a in range(n):
        off[0, a] = err0[a]
    for j in range(N):
        for a in range(n):
            off[j + 1, a] = off[j, a] + w[j, a]
    side = np.empty((N + 1, n), dtype=np.int64)
    stride = np.empty((N + 1, n), dtype=np.int64)
    size = np.empty(N + 1, dtype=np.int64)
    for j in range(N + 1):
        total = 1
        for a in range(n - 1, -1, -1):
            side[j, a] = 2 * reach[a] * j + 1
            stride[j, a] = total
            total *= side[j, a]
        size[j] = total
    coord = np.empty(n, dtype=np.int64)
    e = np.empty(n)
    shift = np.empty(Z.shape[1], dtype=np.int64)
    states = 0
    for j in range(N, -1, -1):
        W = P if j == N else Q
        if j < N:
            for k in range(cnt[j]):
                t = 0
                for a in range(n):
                    t += Z[j, k, a] * stride[j + 1, a]
                shift[k] = t
        for idx in range(size[j]):
            rem = idx
            for a in range(n):
                coord[a] = rem // stride[j, a] - reach[a] * j
                rem = rem % stride[j, a]
            for a in range(n):
                t = off[j, a]
                for b in range(n):
                    t += Bas[a, b] * coord[b]
                e[a] = t
            val = _quad(e, W)
            if j < N:
                base = 0
                for a in range(n):
                    base += (coord[a] + reach[a] * (j + 1)) * stride[j + 1, a]
                best = np.inf
                for k in range(cnt[j]):
                    v = dcost[j, k] + V[j + 1, base + shift[k]]
                    if v < best:
                        best = v
                val += best
            V[j, idx] = val
        states += size[j]
    # forward: the first position in label order that can still finish within the target
    target = V[0, 0] + _tie(V[0, 0])
    acc = 0.0
    for a in range(n):
        coord[a] = 0
    for j in range(N):
        for a in range(n):
            t = off[j, a]
            for b in range(n):
                t += Bas[a, b] * coord[b]
            e[a] = t
        acc += _quad(e, Q)
        base = 0
        for a in range(n):
            base += (coord[a] + reach[a] * (j + 1)) * stride[j + 1, a]
        chosen = -1
        for k in range(cnt[j]):
            t = 0
            for a in range(n):
                t += Z[j, k, a] * stride[j + 1, a]
            if acc + dcost[j, k] + V[j + 1, base + t] <= target:
                chosen = k
                break
        if chosen < 0:  # rounding left no position within the target: take the cheapest
            best = np.inf
            for k in range(cnt[j]):
                t = 0
                for a in range(n):
                    t += Z[j, k, a] * stride[j + 1, a]
                v = dcost[j, k] + V[j + 1, base + t]
                if v < best:
                    best = v
                    chosen = k
        out_pos[j] = chosen
        acc += dcost[j, chosen]
        for a in range(n):
            coord[a] += Z[j, chosen, a]
    return V[0, 0], states


@njit(cache=True)
def lattice_many(X, Xr, drift_map, T, Kc, Lm, Ad, Q, P, S, Bas, Z, dcost, cnt, reach, V, out_pos,
                 out_cost, out_nodes, err0, w, s, c, D):  # fmt: skip
    """:func:`lattice_dp` for a batch sharing one set of per-step alphabets; costs are each
    sequence's ``J`` (:func:`sequence_cost`)."""
    for i in range(X.shape[0]):
        prepare(X[i], Xr[i], drift_map, T, Kc, Lm, Ad, err0, w, s, c)
        _, states = lattice_dp(err0, w, Q, P, Bas, Z, dcost, cnt, reach, V, out_pos[i])
        out_cost[i] = sequence_cost(err0, Ad, Q, P, w, D, dcost, out_pos[i])
        out_nodes[i] = states
