"""Compiled depth-first branch and bound for the general problem class (docs/design.md §2).

State-space form: at depth ``j`` the node holds ``x_j`` and the exact cost of steps ``< j``; a child
(a label of step ``j``'s label set) adds the state term ``(C x_j − r_j)ᵀQ(C x_j − r_j)``, its input
cost ``uᵀRu``, its transition cost from the parent's pattern (``ΔuᵀSΔu + s1ᵀ|Δu|``, infinite where
a step limit forbids it) and is bounded below by an unconstrained LQ cost-to-go
``V_{j+1}(z) = zᵀS_{j+1}z + 2s_{j+1}ᵀz + c_{j+1}`` over real inputs: admissible because the levels
lie in R^m and what it relaxes only adds cost. Without switching terms the node's state ``z`` is
``x`` and the stage costs are the output and input terms; with them ``z = (x, u_prev)`` and the
switching effort enters as the quadratic :func:`~mpcq.solvers.general.switching_weight` on each
increment (docs/design.md §5): a move is ``z ↦ Am z + (B u, u)`` (:func:`augment`), and the recursion
runs on its own dynamics ``F_j``. At the last step ``V_N`` is the terminal cost itself, so a leaf's
bound is its cost. The affine part ``(s_j, c_j)`` is :func:`~mpcq.solvers.kernels.lq.affine_cost_to_go`,
the recursion the alphabet search shares.

Two passes make the answer canonical: pass 0 visits children in bound order and finds ``J*``;
pass 1 visits them in label order, cuts every subtree whose bound exceeds ``J* + tol`` and stops
at the first leaf within it, which is the lexicographically smallest optimal label sequence (the
answer ``enumerate`` gives). Pass 1 is skipped where nothing pass 0 cut (a child's bound, or a
leaf it displaced) is within that tolerance of ``J*``: its leaf is then the only one there, the one
pass 1 would stop at (docs/design.md §1, as the generated C does; most small solves end there). The
whole search state lives in a workspace, so a solve with a time limit runs in slices of nodes.

As in :mod:`~mpcq.solvers.kernels.alphabet`, the entry points take the constants and the workspace
packed in a few arrays (:func:`model_constants`, :func:`label_tables`, :func:`workspace`, each with
its split), and a solve is one call of :func:`solve_one`'s entry point (fixed signature, the search
inlined into it), which also writes the answer's patterns.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from mpcq.common.compiled import entry_point
from mpcq.solvers.kernels.lq import (
    affine_cost_to_go,
    cost_to_go,
    directions_by_product,
    product_pays,
    stage_directions,
    switching_cost_to_go,
)

__all__ = [
    "BEST",
    "DEPTH",
    "DONE",
    "FOUND",
    "INFEASIBLE",
    "IVAL",
    "LEAF",
    "LIMIT",
    "MIN_CUT",
    "NODES",
    "OPTIMAL",
    "PASS",
    "MOVING_SIGNATURE",
    "SIGNATURE",
    "STOPPED",
    "augment",
    "bound_model",
    "conclude",
    "label_tables",
    "model_constants",
    "moving_model",
    "prepare",
    "run_one",
    "search",
    "solve_moving",
    "solve_one",
    "split_model",
    "split_tables",
    "split_workspace",
    "start",
    "workspace",
]

# integer workspace slots
DEPTH, NODES, PASS, DONE, FOUND = 0, 1, 2, 3, 4
# float workspace slots: the best cost found, pass 1's limit, the least bound (or leaf cost) pass 0
# cut or displaced, the cost of the leaf in best_seq
BEST, LIMIT, MIN_CUT, LEAF = 0, 1, 2, 3
#: integer slots of the workspace's header (DEPTH, NODES, PASS, DONE, FOUND and spare ones)
IVAL = 8
#: outcomes of :func:`conclude`: both passes ended with a leaf, ended with none, or stopped early
OPTIMAL, INFEASIBLE, STOPPED = 0, 1, 2

#: The search's parts are inlined into the entry points: a compiled call counts references on every
#: array it passes, which costs more than the work of a node.
_inlined = njit(cache=True, inline="always")


@_inlined
def _expand(
    d, Ad, C, Q, Sm, sv, sc, ref, g, D, dcost, dSd, lab, cnt, trans, trans0, switching, nx, xs, acc,
    seq, vals, order, nxt, fval, ipass, e, y, Sy,
):  # fmt: skip
    """Bound the children of the node at depth ``d`` and order them (by bound in pass 0, by label
    in pass 1); children that cannot beat the incumbent (pass 0) or the limit (pass 1) are dropped.
    ``e`` (p,), ``y`` and ``Sy`` (n,) are scratch. Only the first ``nx`` entries of the state enter
    the output and the dynamics (the rest, an augmented state's ``u_prev``, only the bound: ``y``
    is zero there). Returns ``(children kept, cost before step d's input)``."""
    n = xs.shape[1]
    p = C.shape[0]
    # state term of step d
    st = 0.0
    for a in range(p):
        acc_e = -ref[d, a]
        for b in range(nx):
            acc_e += C[a, b] * xs[d, b]
        e[a] = acc_e
    for a in range(p):
        row = 0.0
        for b in range(p):
            row += Q[a, b] * e[b]
        st += e[a] * row
    base = acc[d] + st
    # y = A_d x_d + g_d ; V_{d+1}(y + dk) = V(y) + 2 dk.(S y + s) + dk'S dk
    A = Ad[d]
    for a in range(nx):
        acc_y = g[d, a]
        for b in range(nx):
            acc_y += A[a, b] * xs[d, b]
        y[a] = acc_y
    vy = sc[d + 1]
    for a in range(n):
        row = 0.0
        for b in range(nx):
            row += Sm[d + 1, a, b] * y[b]
        Sy[a] = row + sv[d + 1, a]
        if a < nx:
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
                if bound < fval[MIN_CUT]:
                    fval[MIN_CUT] = bound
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


@_inlined
def search(ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, budget):
    """Run the DFS for at most ``budget`` more nodes from the workspace; True when both passes ended.

    Takes the packed arguments (:func:`model_constants`, :func:`label_tables`, :func:`workspace`);
    start a solve with :func:`prepare` and :func:`start`. Pass 0 begins at the root, in bound order;
    when it ends with a leaf (or an incumbent) pass 1 begins, in label order, within the limit.
    """
    N = D.shape[0]
    Sm, _, _, _, Ad, C, Q, _, _ = _split_model(M, CQP, N)
    dcost, dSd, lab, cnt, flag, nx = _split_tables(DT, PI, N)
    switching = flag != 0
    xs, sv, y, Sy, sc, acc, base, fval, e, ival, seq, nxt, kept, best_seq = _split_workspace(E, F, IW, N)
    n = xs.shape[1]
    nodes = 0
    while nodes < budget:
        if ival[DONE]:
            return True
        d = ival[DEPTH]
        if d < 0:  # no pass began yet, or one ended: the next one starts at the root
            if ival[PASS] < 0:
                ival[PASS] = 0
            elif ival[PASS] == 0 and fval[BEST] < np.inf:
                limit = fval[BEST] + 1e-9 * (1.0 + abs(fval[BEST]))
                if ival[FOUND] and not fval[MIN_CUT] <= limit:
                    # nothing pass 0 cut or displaced is within the tolerance of J*: the leaf it
                    # found is the only one there, which pass 1 would return (the generated C's rule)
                    ival[DONE] = 1
                    return True
                ival[PASS] = 1
                fval[LIMIT] = limit
            else:
                ival[DONE] = 1
                return True
            child = 0
        else:
            if nxt[d] >= kept[d]:
                ival[DEPTH] = d - 1
                continue
            k = order[d, nxt[d]]
            nxt[d] += 1
            bound = vals[d, k]
            limit = fval[BEST] if ival[PASS] == 0 else fval[LIMIT]
            if (ival[PASS] == 0 and bound >= limit) or (ival[PASS] == 1 and bound > limit):
                if ival[PASS] == 0:  # children are in bound order: the rest cannot do better
                    if bound < fval[MIN_CUT]:
                        fval[MIN_CUT] = bound
                    ival[DEPTH] = d - 1
                continue
            nodes += 1
            ival[NODES] += 1
            seq[d] = k
            if d == N - 1:  # a leaf: its bound is its cost
                for j in range(N):
                    best_seq[j] = seq[j]
                fval[LEAF] = bound
                if ival[PASS] == 0:
                    if ival[FOUND] and fval[BEST] < fval[MIN_CUT]:  # the leaf it displaces
                        fval[MIN_CUT] = fval[BEST]
                    fval[BEST] = bound
                    ival[FOUND] = 1
                else:
                    fval[BEST] = min(fval[BEST], bound)
                    ival[DONE] = 1
                    return True
                continue
            # child node at depth d + 1
            child = d + 1
            stage = dcost[d, k]
            if switching:
                stage += trans0[lab[d, k]] if d == 0 else trans[lab[d - 1, seq[d - 1]], lab[d, k]]
            acc[child] = base[d] + stage
            A = Ad[d]
            for a in range(nx):
                acc_x = g[d, a] + D[d, k, a]
                for b in range(nx):
                    acc_x += A[a, b] * xs[d, b]
                xs[child, a] = acc_x
            for a in range(nx, n):  # an augmented state's u_prev: the move's pattern
                xs[child, a] = D[d, k, a]
        # bound and order the children of the new node (one call site: inlined once)
        kept[child], base[child] = _expand(
            child, Ad, C, Q, Sm, sv, sc, ref, g, D, dcost, dSd, lab, cnt, trans, trans0, switching, nx,
            xs, acc, seq, vals, order, nxt, fval, ival[PASS], e, y, Sy,
        )  # fmt: skip
        ival[DEPTH] = child
    return ival[DONE] == 1


@_inlined
def start(x0, N, E, F, IW, incumbent, trans0):
    """Reset the workspace (:func:`workspace`, for horizon ``N``) for a new solve from ``x0``, after
    :func:`prepare`; :func:`search` bounds the root's children on its first step. ``incumbent`` is
    the cost of a known feasible sequence (e.g. the shifted previous solution) or ``inf``. An
    augmented state's ``u_prev`` part is the tail of ``trans0`` (the transition costs from
    ``u_prev``, which carry ``u_prev`` itself after them: ``GeneralBranchAndBound``'s cache)."""
    xs, _, _, _, _, acc, _, fval, _, ival, _, _, _, _ = _split_workspace(E, F, IW, N)
    nx, nz = x0.shape[0], xs.shape[1]
    for a in range(nx):
        xs[0, a] = x0[a]
    tail = trans0.shape[0] - nz
    for a in range(nx, nz):
        xs[0, a] = trans0[tail + a]
    acc[0] = 0.0
    ival[DEPTH] = -1
    ival[NODES] = 0
    ival[PASS] = -1  # no pass began
    ival[DONE] = 0
    ival[FOUND] = 0
    # a known sequence's cost, nudged up so that pass 0 can still reach that sequence's leaf
    fval[BEST] = incumbent + 1e-9 * (1.0 + abs(incumbent)) if incumbent < np.inf else np.inf
    fval[LIMIT] = np.inf
    fval[MIN_CUT] = np.inf


# ---------------------------------------------------------------------- packed arguments
# As in kernels.alphabet: each array handed to a compiled function from Python costs its dispatcher
# time, so the entry points take the constants and the workspace packed in a few arrays. Each split
# is one plain-slicing function, compiled for the kernels and called as is from Python, so the two
# sides cannot disagree on a layout.


def model_constants(Sm, T, Kc, Lm, Ad, C, Q, P, F) -> tuple[np.ndarray, np.ndarray]:
    """The per-model constants as ``(M, CQP)``: the (n, n) matrices ``S_0..S_N``, ``T``, ``K``, ``L``,
    each stage's moves ``A_j`` and each stage's dynamics ``F_j`` of the LQ recursion (``Ad``, ``F``
    (N, n, n) each, as :func:`bound_model` writes them) stacked in one (6N + 1, n, n) array, and
    ``[C | Q | P]`` side by side in one (p, n + 2p) array (see :func:`split_model`). ``F`` differs
    from ``Ad`` only in the augmented state of a problem with switching terms (:func:`augment`). A
    model that moves overwrites ``S``, ``T``, ``K``, ``L``, ``A`` and ``F`` per solve
    (:func:`solve_moving`)."""
    M = np.ascontiguousarray(np.concatenate([Sm, T, Kc, Lm, Ad, F]), dtype=np.float64)
    CQP = np.ascontiguousarray(np.concatenate([C, Q, P], axis=1), dtype=np.float64)
    return M, CQP


def split_model(M, CQP, N):
    """``(Sm, T, Kc, Lm, Ad, C, Q, P, F)`` of :func:`model_constants` (``Ad`` and ``F`` per stage,
    (N, n, n))."""
    n, p = M.shape[1], CQP.shape[0]
    return (
        M[: N + 1], M[N + 1 : 2 * N + 1], M[2 * N + 1 : 3 * N + 1], M[3 * N + 1 : 4 * N + 1],
        M[4 * N + 1 : 5 * N + 1],
        CQP[:, :n], CQP[:, n : n + p], CQP[:, n + p :],
        M[5 * N + 1 : 6 * N + 1],
    )  # fmt: skip


def label_tables(dcost, dSd, lab, cnt, switching: bool, nx: int) -> tuple[np.ndarray, np.ndarray]:
    """One set of per-step label sets as ``(DT, PI)``: the float tables ``dcost`` (each label's input
    cost) and ``dSd`` (``dᵀS_{j+1}d``), (N, kmax) each, stacked; and an int (N + 1, max(kmax, N + 2))
    table whose first N rows hold each step's labels ``lab`` and whose last row holds each step's
    label count ``cnt``, then the ``switching`` flag and ``nx``, the leading entries of the search's
    state that the dynamics move (all of it, or ``x`` of the augmented ``(x, u_prev)``: the rest is
    each move's pattern) (see :func:`split_tables`)."""
    N, kmax = lab.shape
    DT = np.ascontiguousarray(np.concatenate([dcost, dSd]), dtype=np.float64)
    PI = np.zeros((N + 1, max(kmax, N + 2)), dtype=np.int64)
    PI[:N, :kmax] = lab
    PI[N, :N] = cnt
    PI[N, N] = int(bool(switching))
    PI[N, N + 1] = nx
    return DT, PI


def split_tables(DT, PI, N):
    """``(dcost, dSd, lab, cnt, switching, nx)`` of :func:`label_tables`."""
    return DT[:N], DT[N:], PI[:N], PI[N, :N], PI[N, N], PI[N, N + 1]


def workspace(N: int, n: int, p: int, kmax: int) -> tuple:
    """A search workspace ``(E, F, vals, IW, order)`` (see :func:`split_workspace`; the kernels
    reset what they read)."""
    return (
        np.zeros((2 * N + 4, n)),
        np.zeros(3 * N + 6 + p),
        np.zeros((N, kmax)),
        np.zeros(IVAL + 4 * N, dtype=np.int64),
        np.zeros((N, kmax), dtype=np.int64),
    )


def split_workspace(E, F, IW, N):
    """The named parts of :func:`workspace`'s ``E``, ``F`` and ``IW``: ``(xs, sv, y, Sy, sc, acc,
    base, fval, e, ival, seq, nxt, kept, best_seq)`` (``y``, ``Sy`` and ``e`` are scratch)."""
    return (
        E[: N + 1], E[N + 1 : 2 * N + 2], E[2 * N + 2], E[2 * N + 3], F[: N + 1], F[N + 1 : 2 * N + 2],
        F[2 * N + 2 : 3 * N + 2], F[3 * N + 2 : 3 * N + 6], F[3 * N + 6 :], IW[:IVAL],
        IW[IVAL : IVAL + N], IW[IVAL + N : IVAL + 2 * N], IW[IVAL + 2 * N : IVAL + 3 * N],
        IW[IVAL + 3 * N : IVAL + 4 * N],
    )  # fmt: skip


# inlined where they are used, so the views cost nothing
_split_model = njit(cache=True, inline="always")(split_model)
_split_tables = njit(cache=True, inline="always")(split_tables)
_split_workspace = njit(cache=True, inline="always")(split_workspace)


@_inlined
def prepare(ref, g, M, CQP, E, F, IW):
    """The affine part ``(s_j, c_j)`` of the LQ cost-to-go for one reference and affine terms
    (:func:`~mpcq.solvers.kernels.lq.affine_cost_to_go`), into the workspace."""
    N, nx = g.shape
    _, T, Kc, Lm, _, C, Q, P, Fm = _split_model(M, CQP, N)
    _, sv, _, _, sc, _, _, _, _, _, _, _, _, _ = _split_workspace(E, F, IW, N)
    n = M.shape[1]
    if nx < n:  # the augmented state's affine terms (g_j, 0)
        gz = np.zeros((N, n))
        for j in range(N):
            for a in range(nx):
                gz[j, a] = g[j, a]
        affine_cost_to_go(Fm, T, Kc, Lm, gz, sv, sc, C, Q, P, ref)
    else:
        affine_cost_to_go(Fm, T, Kc, Lm, g, sv, sc, C, Q, P, ref)


@_inlined
def run_one(x0, ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, incumbent, budget):
    """One solve in one call: :func:`prepare`, :func:`start` and up to ``budget`` nodes of
    :func:`search`; True when the search ended (else continue it with :func:`search`)."""
    prepare(ref, g, M, CQP, E, F, IW)
    start(x0, D.shape[0], E, F, IW, incumbent, trans0)
    return search(ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, budget)


@_inlined
def conclude(PI, pat, E, F, vals, IW, u):
    """After a search that ended or stopped: ``(outcome, cost, bound, nodes, first label)``.

    ``outcome`` is :data:`OPTIMAL` (both passes ended at a leaf: the canonical optimum), :data:`INFEASIBLE`
    (ended with no leaf) or :data:`STOPPED` (stopped early). Where a leaf was found its patterns are
    written to ``u`` (N, m) and ``cost``, ``bound`` and ``first`` are its cost, the best cost found and
    its first label; else ``u`` is left as it is, the costs are inf and ``first`` is -1.
    """
    N = pat.shape[0]
    _, _, _, _, _, _, _, fval, _, ival, _, _, _, best_seq = _split_workspace(E, F, IW, N)
    lab = PI[:N]
    outcome = STOPPED
    if ival[DONE]:
        outcome = OPTIMAL if ival[FOUND] else INFEASIBLE
    if not ival[FOUND]:
        return outcome, np.inf, np.inf, ival[NODES], -1
    for j in range(N):
        for i in range(u.shape[1]):
            u[j, i] = pat[j, best_seq[j], i]
    return outcome, fval[LEAF], fval[BEST], ival[NODES], lab[0, best_seq[0]]


#: the one signature :func:`solve_one` is compiled for (the arrays ``GeneralBranchAndBound`` packs)
SIGNATURE = (
    "Tuple((int64, float64, float64, int64, int64))(float64[::1], float64[:, ::1], float64[:, ::1], "
    "float64[::1], float64[:, :, ::1], float64[:, ::1], float64[:, ::1], float64[:, :, ::1], "
    "float64[:, ::1], int64[:, ::1], int8[:, :, ::1], float64[:, ::1], float64[::1], float64[:, ::1], "
    "int64[::1], int64[:, ::1], float64, int64, int8[:, ::1])"
)


def _solve_one(
    x0, ref, g, trans0, M, CQP, trans, D, DT, PI, pat, E, F, vals, IW, order, incumbent, budget, u
):
    """:func:`run_one` and :func:`conclude`: ``(outcome, cost, bound, nodes, first label)``, the
    patterns in ``u``; outcome :data:`STOPPED` when the budget ran out first."""
    run_one(x0, ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, incumbent, budget)
    return conclude(PI, pat, E, F, vals, IW, u)


#: compiled at import (or loaded from the cache): the one body of the search that is compiled
_compiled_solve_one = njit(SIGNATURE, cache=True)(_solve_one)


@_inlined
def augment(Ad, Bd, Am, Fm, G):
    """The search's moves and the LQ recursion's dynamics of the state ``z = (x, u_prev)`` of a problem
    with switching terms (docs/design.md §5), from each stage's ``Ad`` (N, n, n) and ``Bd`` (N, n, m):
    ``Am[j] = [[A_j, 0], [0, 0]]`` (the search moves ``z`` to ``Am z + (B_j u, u)``), and for the
    recursion over the increment ``v = u − u_prev``, ``Fm[j] = [[A_j, B_j], [0, I]]`` and
    ``G[j] = [[B_j], [I]]``, each (N, n + m, ·)."""
    N, n, m = Bd.shape
    for j in range(N):
        for a in range(n + m):
            for b in range(n + m):
                Am[j, a, b] = 0.0
                Fm[j, a, b] = 0.0
            for i in range(m):
                G[j, a, i] = 0.0
        for a in range(n):
            for b in range(n):
                Am[j, a, b] = Ad[j, a, b]
                Fm[j, a, b] = Ad[j, a, b]
            for i in range(m):
                Fm[j, a, n + i] = Bd[j, a, i]
                G[j, a, i] = Bd[j, a, i]
        for i in range(m):
            Fm[j, n + i, n + i] = 1.0
            G[j, n + i, i] = 1.0


@_inlined
def bound_model(Ad, Bd, W, R, Sm, T, Kc, Lm, Am, Fm, G):
    """The model of the LQ bound from each stage's ``Ad`` (N, n, n) and ``Bd`` (N, n, m): the
    quadratic part ``Sm``, ``T``, ``Kc``, ``Lm`` of its cost-to-go
    (:func:`~mpcq.solvers.kernels.lq.cost_to_go`), each stage's moves ``Am`` and recursion dynamics
    ``Fm`` and the input matrix ``G`` of each label's move, all over the bound's state (``nz``,
    ``Am``'s size). ``W`` (2, nz, nz) holds the state weights of the stages and of the end, ``R``
    the input weight of the recursion. Where the state is augmented (``nz = n + m``, a problem with
    switching terms: :func:`augment`) the recursion runs over the increments, ``R`` is the
    switching weight and ``W``'s lower right block the input cost ``R`` of the problem, which each
    next state carries and which is taken back out of ``S_1..S_N`` (the search adds it itself).
    Run once for a fixed model (``solvers.general.lq_bound``) and per solve for a moving one
    (:func:`moving_model`)."""
    N, n = Ad.shape[0], Ad.shape[1]
    nz = Am.shape[1]
    if nz == n:
        cost_to_go(Ad, Bd, W[0], W[1], R, Sm, T, Kc, Lm)
        for j in range(N):
            for a in range(n):
                for b in range(n):
                    Am[j, a, b] = Ad[j, a, b]
                    Fm[j, a, b] = Ad[j, a, b]
                for i in range(Bd.shape[2]):
                    G[j, a, i] = Bd[j, a, i]
    else:
        augment(Ad, Bd, Am, Fm, G)
        switching_cost_to_go(Ad, Bd, W[0], W[1], R, Sm, T, Kc, Lm)
        for j in range(1, N + 1):
            for a in range(n, nz):
                for b in range(n, nz):
                    Sm[j, a, b] -= W[0, a, b]


@_inlined
def moving_model(Ad, Bd, W, R, M, CQP, D, DT, PI, pat):
    """A solve's own model into the packed constants: :func:`bound_model` into ``M``, each label's
    move into ``D`` and its ``dᵀS_{j+1}d`` into ``DT``. ``Ad`` (N, n, n), ``Bd`` (N, n, m) per
    stage; ``W`` and ``R`` as :func:`bound_model` takes them."""
    N = D.shape[0]
    Sm, T, Kc, Lm, Am, _, _, _, Fm = _split_model(M, CQP, N)
    _, dSd, _, cnt, _, _ = _split_tables(DT, PI, N)
    G = np.empty((N, Am.shape[1], Bd.shape[2]))
    bound_model(Ad, Bd, W, R, Sm, T, Kc, Lm, Am, Fm, G)
    if product_pays(cnt, G.shape[1], G.shape[2]):
        directions_by_product(G, pat, cnt, Sm, D, dSd)
    else:
        stage_directions(G, pat, cnt, Sm, D, dSd)


#: the signature of :func:`solve_moving`: :data:`SIGNATURE`'s, after ``Ad``, ``Bd``, ``W``, ``R``
MOVING_SIGNATURE = SIGNATURE.replace(
    "float64[::1], float64[:, :, ::1]",
    "float64[::1], float64[:, :, ::1], float64[:, :, ::1], float64[:, :, ::1], float64[:, ::1], "
    "float64[:, :, ::1]",
    1,
)


def _solve_moving(
    x0, ref, g, trans0, Ad, Bd, W, R, M, CQP, trans, D, DT, PI, pat, E, F, vals, IW, order, incumbent,
    budget, u,
):  # fmt: skip
    """:func:`_solve_one` of a solve with its own model (:func:`moving_model` first, into ``M``,
    ``D`` and ``DT``, which a stopped search then continues with)."""
    moving_model(Ad, Bd, W, R, M, CQP, D, DT, PI, pat)
    run_one(x0, ref, g, trans0, M, CQP, trans, D, DT, PI, E, F, vals, IW, order, incumbent, budget)
    return conclude(PI, pat, E, F, vals, IW, u)


@functools.cache
def _compiled_solve_moving():
    """:func:`_solve_moving` compiled (or loaded from the cache) on the first solve with its own
    model: a second copy of the whole search, which most processes never need, so not at import."""
    return njit(MOVING_SIGNATURE, cache=True)(_solve_moving)


def solve_one():
    """The compiled :func:`_solve_one`'s entry point (:func:`mpcq.common.compiled.entry_point`)."""
    return entry_point(_compiled_solve_one)


def solve_moving():
    """The compiled :func:`_solve_moving`'s entry point, compiled on first use."""
    return entry_point(_compiled_solve_moving())
