"""Compiled depth-first branch and bound for the general problem class (docs/design.md §2).

State-space form: at depth ``j`` the node holds ``x_j`` and the exact cost of steps ``< j``; a child
(a label of step ``j``'s label set) adds the state term ``(C x_j − r_j)ᵀQ(C x_j − r_j)``, its input
cost ``uᵀRu``, its transition cost from the parent's pattern (``ΔuᵀSΔu + s1ᵀ|Δu|``, infinite where
a step limit forbids it) and is bounded below by the unconstrained LQ cost-to-go
``V_{j+1}(x) = xᵀS_{j+1}x + 2s_{j+1}ᵀx + c_{j+1}`` of the stage costs without switching terms, over
``u ∈ R^m``: admissible because the levels lie in R^m and the dropped terms are nonnegative. At the
last step ``V_N`` is the terminal cost itself, so a leaf's bound is its cost.

Two passes make the answer canonical: pass 0 visits children in bound order and finds ``J*``;
pass 1 visits them in label order, cuts every subtree whose bound exceeds ``J* + tol`` and stops
at the first leaf within it, which is the lexicographically smallest optimal label sequence (the
answer ``enumerate`` gives). The whole search state lives in a workspace, so a solve with a time
limit runs in slices of nodes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "BEST",
    "DEPTH",
    "DONE",
    "FOUND",
    "LIMIT",
    "NODES",
    "PASS",
    "prepare",
    "search",
    "solve_once",
    "start",
]

# integer workspace slots
DEPTH, NODES, PASS, DONE, FOUND = 0, 1, 2, 3, 4
# float workspace slots
BEST, LIMIT = 0, 1


@njit(cache=True)
def prepare(Ad, C, Q, P, T, Kc, Lm, ref, g, sv, sc):
    """The affine part ``(s_j, c_j)`` of the LQ cost-to-go for one reference and affine terms."""
    N = g.shape[0]
    n = Ad.shape[0]
    p = C.shape[0]
    # V_N(x) = (Cx - r)'P(Cx - r): s_N = -C'P r_N, c_N = r_N'P r_N
    Pr = np.zeros(p)
    for a in range(p):
        for b in range(p):
            Pr[a] += P[a, b] * ref[N, b]
    for a in range(n):
        acc = 0.0
        for b in range(p):
            acc -= C[b, a] * Pr[b]
        sv[N, a] = acc
    cN = 0.0
    for a in range(p):
        cN += ref[N, a] * Pr[a]
    sc[N] = cN
    t = np.zeros(n)
    inner = np.zeros(n)
    Qr = np.zeros(p)
    for j in range(N - 1, -1, -1):
        # t = K_j s_{j+1};  c' = c_{j+1} - s_{j+1}' L_j s_{j+1}
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Kc[j, a, b] * sv[j + 1, b]
            t[a] = acc
        quad = 0.0
        for a in range(n):
            row = 0.0
            for b in range(n):
                row += Lm[j, a, b] * sv[j + 1, b]
            quad += sv[j + 1, a] * row
        cprime = sc[j + 1] - quad
        # inner = T_j g_j + t ; s_j = -C'Q r_j + Ad' inner ; c_j = r'Qr + g'T g + 2 g't + c'
        gTg = 0.0
        gt = 0.0
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += T[j, a, b] * g[j, b]
            inner[a] = acc + t[a]
            gTg += g[j, a] * acc
            gt += g[j, a] * t[a]
        for a in range(p):
            acc = 0.0
            for b in range(p):
                acc += Q[a, b] * ref[j, b]
            Qr[a] = acc
        rQr = 0.0
        for a in range(p):
            rQr += ref[j, a] * Qr[a]
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Ad[b, a] * inner[b]
            for b in range(p):
                acc -= C[b, a] * Qr[b]
            sv[j, a] = acc
        sc[j] = rQr + gTg + 2.0 * gt + cprime


@njit(cache=True)
def _expand(
    d,
    Ad,
    C,
    Q,
    Sm,
    sv,
    sc,
    ref,
    g,
    D,
    dcost,
    dSd,
    lab,
    cnt,
    trans,
    trans0,
    switching,
    xs,
    acc,
    seq,
    vals,
    order,
    nxt,
    fval,
    ipass,
):
    """Bound the children of the node at depth ``d`` and order them (by bound in pass 0, by label
    in pass 1); children that cannot beat the incumbent (pass 0) or the limit (pass 1) are dropped."""
    n = xs.shape[1]
    p = C.shape[0]
    # state term of step d
    st = 0.0
    e = np.empty(p)
    for a in range(p):
        acc_e = -ref[d, a]
        for b in range(n):
            acc_e += C[a, b] * xs[d, b]
        e[a] = acc_e
    for a in range(p):
        row = 0.0
        for b in range(p):
            row += Q[a, b] * e[b]
        st += e[a] * row
    base = acc[d] + st
    # y = Ad x_d + g_d ; V_{d+1}(y + dk) = V(y) + 2 dk.(S y + s) + dk'S dk
    y = np.empty(n)
    for a in range(n):
        acc_y = g[d, a]
        for b in range(n):
            acc_y += Ad[a, b] * xs[d, b]
        y[a] = acc_y
    Sy = np.empty(n)
    vy = sc[d + 1]
    for a in range(n):
        row = 0.0
        for b in range(n):
            row += Sm[d + 1, a, b] * y[b]
        Sy[a] = row + sv[d + 1, a]
        vy += y[a] * (row + 2.0 * sv[d + 1, a])
    limit = fval[BEST] if ipass == 0 else fval[LIMIT]
    kept = 0
    for k in range(cnt[d]):
        stage = dcost[d, k]
        if switching:
            if d == 0:
                stage += trans0[lab[d, k]]
            else:
                stage += trans[lab[d - 1, seq[d - 1]], lab[d, k]]
        if not stage < np.inf:
            continue
        lin = 0.0
        for a in range(n):
            lin += D[d, k, a] * Sy[a]
        bound = base + stage + vy + 2.0 * lin + dSd[d, k]
        if ipass == 0:
            if bound >= limit:
                continue
        elif bound > limit:
            continue
        vals[d, k] = bound
        # insertion: by bound in pass 0, by position (label order) in pass 1
        pos = kept
        if ipass == 0:
            while pos > 0 and vals[d, order[d, pos - 1]] > bound:
                order[d, pos] = order[d, pos - 1]
                pos -= 1
        order[d, pos] = k
        kept += 1
    nxt[d] = 0
    return kept, base


@njit(cache=True)
def search(
    Ad,
    C,
    Q,
    Sm,
    sv,
    sc,
    ref,
    g,
    D,
    dcost,
    dSd,
    lab,
    cnt,
    trans,
    trans0,
    switching,
    budget,
    xs,
    acc,
    seq,
    vals,
    order,
    nxt,
    kept,
    base,
    ival,
    fval,
    best_seq,
):
    """Run the DFS for at most ``budget`` nodes from the workspace; True when both passes ended."""
    N = D.shape[0]
    n = xs.shape[1]
    nodes = 0
    while nodes < budget:
        if ival[DONE]:
            return True
        d = ival[DEPTH]
        if d < 0:  # a pass ended
            if ival[PASS] == 0 and fval[BEST] < np.inf:
                ival[PASS] = 1
                fval[LIMIT] = fval[BEST] + 1e-9 * (1.0 + abs(fval[BEST]))
                ival[DEPTH] = 0
                kept[0], base[0] = _expand(
                    0,
                    Ad,
                    C,
                    Q,
                    Sm,
                    sv,
                    sc,
                    ref,
                    g,
                    D,
                    dcost,
                    dSd,
                    lab,
                    cnt,
                    trans,
                    trans0,
                    switching,
                    xs,
                    acc,
                    seq,
                    vals,
                    order,
                    nxt,
                    fval,
                    1,
                )
                continue
            ival[DONE] = 1
            return True
        if nxt[d] >= kept[d]:
            ival[DEPTH] = d - 1
            continue
        k = order[d, nxt[d]]
        nxt[d] += 1
        bound = vals[d, k]
        limit = fval[BEST] if ival[PASS] == 0 else fval[LIMIT]
        if (ival[PASS] == 0 and bound >= limit) or (ival[PASS] == 1 and bound > limit):
            if ival[PASS] == 0:  # children are in bound order: the rest cannot do better
                ival[DEPTH] = d - 1
            continue
        nodes += 1
        ival[NODES] += 1
        seq[d] = k
        if d == N - 1:  # a leaf: its bound is its cost
            if ival[PASS] == 0:
                fval[BEST] = bound
                for j in range(N):
                    best_seq[j] = seq[j]
                ival[FOUND] = 1
            else:
                for j in range(N):
                    best_seq[j] = seq[j]
                fval[BEST] = min(fval[BEST], bound)
                ival[DONE] = 1
                return True
            continue
        # child node at depth d + 1
        stage = dcost[d, k]
        if switching:
            stage += trans0[lab[d, k]] if d == 0 else trans[lab[d - 1, seq[d - 1]], lab[d, k]]
        acc[d + 1] = base[d] + stage
        for a in range(n):
            acc_x = g[d, a] + D[d, k, a]
            for b in range(n):
                acc_x += Ad[a, b] * xs[d, b]
            xs[d + 1, a] = acc_x
        kept[d + 1], base[d + 1] = _expand(
            d + 1,
            Ad,
            C,
            Q,
            Sm,
            sv,
            sc,
            ref,
            g,
            D,
            dcost,
            dSd,
            lab,
            cnt,
            trans,
            trans0,
            switching,
            xs,
            acc,
            seq,
            vals,
            order,
            nxt,
            fval,
            ival[PASS],
        )
        ival[DEPTH] = d + 1
    return ival[DONE] == 1


@njit(cache=True)
def start(
    x0,
    Ad,
    C,
    Q,
    Sm,
    sv,
    sc,
    ref,
    g,
    D,
    dcost,
    dSd,
    lab,
    cnt,
    trans,
    trans0,
    switching,
    xs,
    acc,
    seq,
    vals,
    order,
    nxt,
    kept,
    base,
    ival,
    fval,
    incumbent,
):
    """Reset the workspace for a new solve; ``incumbent`` is the cost of a known feasible sequence
    (e.g. the shifted previous solution) or ``inf``."""
    n = xs.shape[1]
    for a in range(n):
        xs[0, a] = x0[a]
    acc[0] = 0.0
    ival[DEPTH] = 0
    ival[NODES] = 0
    ival[PASS] = 0
    ival[DONE] = 0
    ival[FOUND] = 0
    # a known sequence's cost, nudged up so that pass 0 can still reach that sequence's leaf
    fval[BEST] = incumbent + 1e-9 * (1.0 + abs(incumbent)) if incumbent < np.inf else np.inf
    fval[LIMIT] = np.inf
    kept[0], base[0] = _expand(
        0,
        Ad,
        C,
        Q,
        Sm,
        sv,
        sc,
        ref,
        g,
        D,
        dcost,
        dSd,
        lab,
        cnt,
        trans,
        trans0,
        switching,
        xs,
        acc,
        seq,
        vals,
        order,
        nxt,
        fval,
        0,
    )


@njit(cache=True)
def solve_once(
    x0,
    P,
    T,
    Kc,
    Lm,
    Ad,
    C,
    Q,
    Sm,
    sv,
    sc,
    ref,
    g,
    D,
    dcost,
    dSd,
    lab,
    cnt,
    trans,
    trans0,
    switching,
    xs,
    acc,
    seq,
    vals,
    order,
    nxt,
    kept,
    base,
    ival,
    fval,
    best_seq,
    incumbent,
):
    """:func:`prepare`, :func:`start` and a :func:`search` to the end in one call (a solve without
    a time limit: one dispatch from Python instead of three)."""
    prepare(Ad, C, Q, P, T, Kc, Lm, ref, g, sv, sc)
    start(x0, Ad, C, Q, Sm, sv, sc, ref, g, D, dcost, dSd, lab, cnt, trans, trans0, switching,
          xs, acc, seq, vals, order, nxt, kept, base, ival, fval, incumbent)  # fmt: skip
    return search(Ad, C, Q, Sm, sv, sc, ref, g, D, dcost, dSd, lab, cnt, trans, trans0, switching,
                  1 << 62, xs, acc, seq, vals, order, nxt, kept, base, ival, fval, best_seq)  # fmt: skip
