"""Compiled inner loops of the ``exact`` solver (numba, cached on disk after the first compile).

Everything here works on plain arrays so one compiled function serves every scenario. The
alphabet search keeps its whole state in a workspace of arrays, so a solve can be run in slices of
a few thousand nodes and stopped between slices when a time limit is reached.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# integer workspace slots
DEPTH, NODES, NCAND, OVERFLOW = 0, 1, 2, 3


@njit(cache=True)
def _quad(x, M):
    n = x.shape[0]
    total = 0.0
    for a in range(n):
        row = 0.0
        for b in range(n):
            row += M[a, b] * x[b]
        total += x[a] * row
    return total


@njit(cache=True)
def _tie(best):
    return 1e-9 * (1.0 + abs(best))


@njit(cache=True)
def prepare(x_qs, x_ref, drift_map, T, Kc, Lm, Ad, err0, w, s, c):
    """Fill the error ``err0``, the drifts ``w`` and the affine part ``(s, c)`` of the LQ bound."""
    N, n = w.shape
    for i in range(n):
        err0[i] = x_qs[i] - x_ref[i]
    for j in range(N):
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += drift_map[j, a, b] * x_ref[b]
            w[j, a] = acc
    for i in range(n):
        s[N, i] = 0.0
    c[N] = 0.0
    tvec = np.empty(n)
    inner = np.empty(n)
    for j in range(N - 1, -1, -1):
        # t = K_j s_{j+1};  c' = c_{j+1} - s_{j+1}' Lm_j s_{j+1}
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Kc[j, a, b] * s[j + 1, b]
            tvec[a] = acc
        cprime = c[j + 1] - _quad(s[j + 1], Lm[j])
        # inner = T_j w_j + t ; s_j = Ad' inner ; c_j = w'T w + 2 w't + c'
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += T[j, a, b] * w[j, b]
            inner[a] = acc + tvec[a]
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Ad[b, a] * inner[b]
            s[j, a] = acc
        wt = 0.0
        for a in range(n):
            wt += w[j, a] * tvec[a]
        c[j] = _quad(w[j], T[j]) + 2.0 * wt + cprime


@njit(cache=True)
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


@njit(cache=True)
def _expand(j, err, acc, Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order):
    """Value of every child of a node at depth ``j``: cost so far plus the LQ bound of the tail.

    With ``b = Ad e + w_j`` and ``V(x) = xᵀSx + 2sᵀx + c`` the child of direction ``d`` is worth
    ``acc + eᵀQe + V(b) + 2(Sb + s)ᵀd + [dᵀSd + cost(d)]``; the bracket is precomputed (``dS``).
    At the last step ``S = P, s = 0, c = 0`` and the value is the exact cost of the leaf. The
    children are left in ``order`` sorted by value (stable, so ties keep label order).
    """
    n = err.shape[0]
    K = cnt[j]
    for a in range(n):
        t = w[j, a]
        for b in range(n):
            t += Ad[a, b] * err[b]
        base[j, a] = t
    head = acc + _quad(err, Q) + _quad(base[j], S[j + 1]) + c[j + 1]
    grad = np.empty(n)
    for a in range(n):
        t = s[j + 1, a]
        for b in range(n):
            t += S[j + 1, a, b] * base[j, b]
        grad[a] = t
        head += 2.0 * s[j + 1, a] * base[j, a]
    for k in range(K):
        lin = 0.0
        for a in range(n):
            lin += grad[a] * D[j, k, a]
        v = head + 2.0 * lin + dS[j, k]
        # insertion sort: K is small and the result must be stable
        r = k
        while r > 0 and vals[j, r - 1] > v:
            vals[j, r] = vals[j, r - 1]
            order[j, r] = order[j, r - 1]
            r -= 1
        vals[j, r] = v
        order[j, r] = k


@njit(cache=True)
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
        _expand(0, err0, 0.0, Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order)
    while ival[DEPTH] >= 0:
        j = ival[DEPTH]
        if j == N - 1:  # children are leaves: offer the ones that tie with or beat the best
            for r in range(cnt[j]):
                if vals[j, r] > fval[0] + _tie(fval[0]):
                    break
                _offer(vals[j, r], seq, order[j, r], ival, fval, cand_cost, cand_seq)
            ival[DEPTH] = j - 1
            continue
        if ival[NODES] >= stop:
            return False
        r = pos[j]
        if r >= cnt[j]:
            ival[DEPTH] = j - 1
            continue
        bound = vals[j, r]
        if bound - 1e-12 * (1.0 + abs(bound)) > fval[0] + _tie(fval[0]):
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
        _expand(child, err[child], acc[child], Ad, Q, w, S, s, c, D, dS, cnt, base, vals, order)
    return True


@njit(cache=True)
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


@njit(cache=True)
def seed_incumbent(total, positions, ival, fval, cand_cost, cand_seq):
    """Offer a known sequence (e.g. the shifted previous solution) before the search starts."""
    N = positions.shape[0]
    _offer(total, positions[: N - 1], positions[N - 1], ival, fval, cand_cost, cand_seq)


@njit(cache=True)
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


@njit(cache=True)
def _reset(ival, fval):
    ival[DEPTH] = -2
    ival[NODES] = 0
    ival[NCAND] = 0
    ival[OVERFLOW] = 0
    fval[0] = np.inf


@njit(cache=True)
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


@njit(cache=True)
def run_one(
    x_qs,
    x_ref,
    drift_map,
    T,
    Kc,
    Lm,
    Ad,
    Q,
    P,
    S,
    D,
    dcost,
    dS,
    cnt,
    warm_pos,
    budget,
    err0,
    w,
    s,
    c,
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
    out_pos,
):
    """One solve in one call: set up, seed with ``warm_pos`` (if its first entry is >= 0), search
    up to ``budget`` nodes and, when the search completed, pick the answer.

    Returns the chosen cost, or NaN when the budget ran out first (resume with :func:`search`).
    """
    prepare(x_qs, x_ref, drift_map, T, Kc, Lm, Ad, err0, w, s, c)
    _reset(ival, fval)
    if warm_pos[0] >= 0:
        seed_incumbent(
            sequence_cost(err0, Ad, Q, P, w, D, dcost, warm_pos), warm_pos, ival, fval, cand_cost, cand_seq
        )
    if not search(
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
    ):
        return np.nan
    return finish(err0, Ad, Q, P, w, S, s, c, D, dcost, cnt, ival, fval, cand_cost, cand_seq, out_pos)


@njit(cache=True)
def solve_many(
    X,
    Xr,
    drift_map,
    T,
    Kc,
    Lm,
    Ad,
    Q,
    P,
    S,
    D,
    dcost,
    dS,
    cnt,
    out_pos,
    out_cost,
    out_nodes,
    err0,
    w,
    s,
    c,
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
):
    """Solve a batch of instances sharing one set of per-step alphabets, with no time limit."""
    no_warm = np.full(D.shape[0], -1, dtype=np.int64)
    for i in range(X.shape[0]):
        out_cost[i] = run_one(
            X[i],
            Xr[i],
            drift_map,
            T,
            Kc,
            Lm,
            Ad,
            Q,
            P,
            S,
            D,
            dcost,
            dS,
            cnt,
            no_warm,
            1 << 62,
            err0,
            w,
            s,
            c,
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
            out_pos[i],
        )
        out_nodes[i] = ival[NODES]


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
