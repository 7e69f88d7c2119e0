"""The unconstrained LQ cost-to-go, compiled: the one recursion every branch and bound bounds its
tails with, and its quadratic part for models that move (docs/design.md §7).

The least cost of steps ``j..N`` from state ``x`` with real-valued inputs, stage cost
``(Cx − r_j)ᵀQ(Cx − r_j) + uᵀRu``, terminal cost ``(Cx − r_N)ᵀP(Cx − r_N)`` and dynamics
``x⁺ = A_j x + B_j u + g_j`` is

    V_j(x) = xᵀS_j x + 2 s_jᵀx + c_j.

Its quadratic part (:func:`cost_to_go`) depends on the model only: with ``Q_x = CᵀQC``,
``S_N = CᵀPC``, ``M_j = R + B_jᵀS_{j+1}B_j``, ``L_j = B_j M_j⁻ B_jᵀ`` (a generalised inverse,
:func:`symmetric_ginv`: ``R`` may be singular), ``T_j = S_{j+1} − S_{j+1} L_j S_{j+1}``,
``K_j = I − S_{j+1} L_j`` and ``S_j = Q_x + A_jᵀT_jA_j``. A fixed model computes it once; a model
passed to a solve (per stage or held) computes it per solve, in the same compiled code. With
``u ∈ R^m`` instead of the level sets it is an admissible lower bound of the true tail. On the
augmented state of a problem with switching terms (docs/design.md §5) the same recursion is run by
:func:`switching_cost_to_go`, which takes the products with the augmented dynamics through ``A``
and ``B`` (1.7x faster than the dense products on ``z``, measured on pmsm-drive's N = 3 model).

The affine part (:func:`affine_cost_to_go`) depends on the solve (its drifts, reference and affine
terms). Completing the square in ``u`` gives, with ``t_j = K_j s_{j+1}``,

    s_N = −CᵀP r_N,
    c_N = r_NᵀP r_N,
    s_j = A_jᵀ(T_j g_j + t_j) − CᵀQ r_j,
    c_j = r_jᵀQ r_j + g_jᵀT_j g_j + 2 g_jᵀt_j + c_{j+1} − s_{j+1}ᵀL_j s_{j+1}.

The alphabet search's error form ``e_{j+1} = Ad e_j + w_j + Bd u_j`` (weights ``Q``, ``P`` on ``e``) is
this recursion with ``C = I``, ``r = 0`` and ``g = w``: every reference term is then an exact zero
(``C`` appears in no other term), so that caller passes ``ref=None`` and they are not computed.

Every function takes the model matrices either as one matrix held over the horizon (``(n, n)``,
``(n, m)``) or stacked per stage (``(N, n, n)``, ``(N, n, m)``): :func:`stage` picks step ``j``'s, and
numba compiles each form apart, so a held model pays nothing for the option.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import overload

__all__ = [
    "PINV_RTOL",
    "affine_cost_to_go",
    "cost_to_go",
    "directions_by_product",
    "ginv_of_symmetric_part",
    "lq_cost_to_go",
    "product_pays",
    "stage",
    "stage_directions",
    "switching_cost_to_go",
    "symmetric_ginv",
    "symmetric_part",
]

#: Pivots of ``M_j`` below this fraction of its largest diagonal entry are taken as zero by the
#: generalised inverse (a bridge's common mode with ``R = 0`` leaves one at rounding level).
PINV_RTOL = 1e-12


def stage(A: np.ndarray, j: int) -> np.ndarray:
    """Step ``j``'s matrix of ``A``: ``A`` itself when one matrix holds over the horizon (2-D),
    else ``A[j]`` (stacked per stage, 3-D)."""
    return A if A.ndim == 2 else A[j]


@overload(stage, inline="always")
def _stage(A, j):
    if A.ndim == 2:
        return lambda A, j: A
    return lambda A, j: A[j]


@njit(cache=True)
def symmetric_ginv(A, out, W, perm):
    """A symmetric generalised inverse ``G`` of the symmetric positive semidefinite ``A`` (m, m)
    into ``out`` (``A G A = A``; ``A⁻¹`` when ``A`` is definite): ``LDLᵀ`` with diagonal pivoting,
    stopped once the largest pivot left is below :data:`PINV_RTOL` of ``A``'s largest diagonal, and
    the inverse of the pivoted leading block it factored (the rest is ``A``'s rank-deficient part).
    Scratch: ``W`` (m, m), ``perm`` (m,) int64.

    Every quadratic value the LQ recursion takes from it, ``bᵀGb`` with ``b`` in ``A``'s range, is
    the same for any generalised inverse (``b = Az`` gives ``zᵀAGAz = zᵀAz``), so this is the
    pseudo-inverse's value at a fraction of the cost of an eigendecomposition: a few dozen
    multiply-adds for the three legs of a bridge."""
    m = A.shape[0]
    largest = 0.0
    for a in range(m):
        perm[a] = a
        largest = max(largest, A[a, a])
        for b in range(m):
            W[a, b] = A[a, b]
            out[a, b] = 0.0
    cut = PINV_RTOL * largest
    # factor: W's lower triangle left of the diagonal gathers L's multipliers, its diagonal D, the
    # block right of column k the Schur complement still to factor
    rank = 0
    for k in range(m):
        p = k
        for i in range(k + 1, m):
            if W[i, i] > W[p, p]:
                p = i
        if not W[p, p] > cut:
            break
        if p != k:  # the symmetric swap of k and p (rows carry the multipliers found so far)
            perm[k], perm[p] = perm[p], perm[k]
            for c in range(m):
                W[k, c], W[p, c] = W[p, c], W[k, c]
            for c in range(m):
                W[c, k], W[c, p] = W[c, p], W[c, k]
        pivot = W[k, k]
        for i in range(k + 1, m):
            W[i, k] /= pivot
        for i in range(k + 1, m):
            for c in range(k + 1, i + 1):
                W[i, c] -= W[i, k] * pivot * W[c, k]
                W[c, i] = W[i, c]
        rank = k + 1
    # Y = L⁻¹ of the factored block (unit lower triangular), Y[i, c] kept at W[c, i]
    for i in range(rank):
        for c in range(i):
            acc = -W[i, c]
            for k in range(c + 1, i):
                acc -= W[i, k] * W[c, k]
            W[c, i] = acc
    # G = Pᵀ (Yᵀ D⁻¹ Y) P on the factored block, zero elsewhere
    for a in range(rank):
        for b in range(a + 1):
            acc = 0.0
            for k in range(a, rank):
                ya = 1.0 if k == a else W[a, k]
                yb = 1.0 if k == b else W[b, k]
                acc += ya * yb / W[k, k]
            out[perm[a], perm[b]] = acc
            out[perm[b], perm[a]] = acc
    return rank


@njit(cache=True, inline="always")
def symmetric_part(A, out):
    """``out = (A + Aᵀ) / 2`` (square, the same shape): a weight as the recursion takes it."""
    n = A.shape[0]
    for a in range(n):
        for b in range(n):
            out[a, b] = 0.5 * (A[a, b] + A[b, a])


@njit(cache=True, inline="always")
def ginv_of_symmetric_part(M, out, W, perm):
    """:func:`symmetric_ginv` of ``M`` made exactly symmetric in place (each pair of off-diagonal
    entries replaced by their mean, as rounding leaves ``R + BᵀSB`` off by an ulp): the step both
    recursions, and the generated C's baked factors, take on each stage's ``M_j``."""
    m = M.shape[0]
    for i in range(m):
        for k in range(i + 1, m):
            mean = 0.5 * (M[i, k] + M[k, i])
            M[i, k] = mean
            M[k, i] = mean
    return symmetric_ginv(M, out, W, perm)


@njit(cache=True)
def cost_to_go(Ad, Bd, Qx, Px, R, S, T, Kc, Lm):
    """Fill ``S`` (N+1, n, n) and ``T``, ``Kc``, ``Lm`` (N, n, n) with the quadratic part of ``V_j``
    (see the module) for state weights ``Qx = CᵀQC`` and ``Px = CᵀPC``; ``Ad``, ``Bd`` held or per
    stage (:func:`stage`)."""
    N = T.shape[0]
    n = S.shape[1]
    m = R.shape[0]
    SB = np.empty((n, m))
    Mm = np.empty((m, m))
    Mi = np.empty((m, m))
    scratch, perm = np.empty((m, m)), np.empty(m, dtype=np.int64)
    BMi = np.empty((n, m))
    SL = np.empty((n, n))
    TA = np.empty((n, n))
    symmetric_part(Px, S[N])
    for j in range(N - 1, -1, -1):
        A = stage(Ad, j)
        B = stage(Bd, j)
        Sn = S[j + 1]
        for a in range(n):  # S B
            for i in range(m):
                acc = 0.0
                for b in range(n):
                    acc += Sn[a, b] * B[b, i]
                SB[a, i] = acc
        for i in range(m):  # M = R + Bᵀ S B
            for k in range(m):
                acc = R[i, k]
                for a in range(n):
                    acc += B[a, i] * SB[a, k]
                Mm[i, k] = acc
        ginv_of_symmetric_part(Mm, Mi, scratch, perm)
        for a in range(n):  # B M⁻
            for i in range(m):
                acc = 0.0
                for k in range(m):
                    acc += B[a, k] * Mi[k, i]
                BMi[a, i] = acc
        for a in range(n):  # L = B M⁻ Bᵀ
            for b in range(a, n):
                acc = 0.0
                for i in range(m):
                    acc += BMi[a, i] * B[b, i]
                Lm[j, a, b] = acc
                Lm[j, b, a] = acc
        for a in range(n):  # S L, K = I − S L
            for b in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Sn[a, k] * Lm[j, k, b]
                SL[a, b] = acc
                Kc[j, a, b] = (1.0 if a == b else 0.0) - acc
        for a in range(n):  # T = S − S L S
            for b in range(a, n):
                acc = Sn[a, b]
                for k in range(n):
                    acc -= SL[a, k] * Sn[k, b]
                T[j, a, b] = acc
        for a in range(n):
            for b in range(a + 1, n):
                T[j, b, a] = T[j, a, b]
        for a in range(n):  # S_j = Qx + Aᵀ T A
            for b in range(n):
                acc = 0.0
                for k in range(n):
                    acc += T[j, a, k] * A[k, b]
                TA[a, b] = acc
        for a in range(n):
            for b in range(a, n):
                acc = 0.5 * (Qx[a, b] + Qx[b, a])
                for k in range(n):
                    acc += A[k, a] * TA[k, b]
                S[j, a, b] = acc
                S[j, b, a] = acc


@njit(cache=True)
def switching_cost_to_go(Ad, Bd, Wx, Wn, R, S, T, Kc, Lm):
    """:func:`cost_to_go` on the state ``z = (x, u_prev)`` (``nz = n + m``) of a problem with
    switching terms, over the increments ``v = u − u_prev``: dynamics ``F_j = [[A_j, B_j], [0, I]]``
    and input matrix ``G_j = [[B_j], [I]]`` (docs/design.md §5), state weights ``Wx`` and ``Wn``
    (nz, nz) of the stages and of the end, increment weight ``R`` (m, m). The same recursion and
    the same numbers up to rounding, with every product by ``F`` and ``G`` taken through ``A`` and
    ``B`` (``SL = (SGM⁻)Gᵀ``, ``SLS = (SGM⁻)(SG)ᵀ``): a fraction of the dense products on ``z``,
    which a model that moves pays per solve."""
    N = T.shape[0]
    nz = S.shape[1]
    m = R.shape[0]
    n = nz - m
    SG = np.empty((nz, m))
    Mm = np.empty((m, m))
    Mi = np.empty((m, m))
    scratch, perm = np.empty((m, m)), np.empty(m, dtype=np.int64)
    GMi = np.empty((nz, m))
    SGMi = np.empty((nz, m))
    TF = np.empty((nz, nz))
    symmetric_part(Wn, S[N])
    for j in range(N - 1, -1, -1):
        A = stage(Ad, j)
        B = stage(Bd, j)
        Sn = S[j + 1]
        for a in range(nz):  # S G = S_x B + S_u
            for i in range(m):
                acc = Sn[a, n + i]
                for b in range(n):
                    acc += Sn[a, b] * B[b, i]
                SG[a, i] = acc
        for i in range(m):  # M = R + Gᵀ S G
            for k in range(m):
                acc = R[i, k] + SG[n + i, k]
                for a in range(n):
                    acc += B[a, i] * SG[a, k]
                Mm[i, k] = acc
        ginv_of_symmetric_part(Mm, Mi, scratch, perm)
        for a in range(nz):  # G M⁻ and S G M⁻
            for i in range(m):
                acc = 0.0
                sacc = 0.0
                for k in range(m):
                    sacc += SG[a, k] * Mi[k, i]
                if a < n:
                    for k in range(m):
                        acc += B[a, k] * Mi[k, i]
                else:
                    acc = Mi[a - n, i]
                GMi[a, i] = acc
                SGMi[a, i] = sacc
        for a in range(nz):  # L = G M⁻ Gᵀ, K = I − (S G M⁻) Gᵀ
            for b in range(n):
                acc = 0.0
                sacc = 0.0
                for i in range(m):
                    acc += GMi[a, i] * B[b, i]
                    sacc += SGMi[a, i] * B[b, i]
                Lm[j, a, b] = acc
                Kc[j, a, b] = (1.0 if a == b else 0.0) - sacc
            for i in range(m):
                Lm[j, a, n + i] = GMi[a, i]
                Kc[j, a, n + i] = (1.0 if a == n + i else 0.0) - SGMi[a, i]
        for a in range(nz):  # L symmetric; T = S − (S G M⁻)(S G)ᵀ
            for b in range(a + 1, nz):
                mean = 0.5 * (Lm[j, a, b] + Lm[j, b, a])
                Lm[j, a, b] = mean
                Lm[j, b, a] = mean
            for b in range(a, nz):
                acc = Sn[a, b]
                for i in range(m):
                    acc -= SGMi[a, i] * SG[b, i]
                T[j, a, b] = acc
                T[j, b, a] = acc
        for a in range(nz):  # T F = [T_x A, T_x B + T_u]
            for b in range(n):
                acc = 0.0
                for k in range(n):
                    acc += T[j, a, k] * A[k, b]
                TF[a, b] = acc
            for i in range(m):
                acc = T[j, a, n + i]
                for k in range(n):
                    acc += T[j, a, k] * B[k, i]
                TF[a, n + i] = acc
        for b in range(nz):  # S_j = Wx + Fᵀ (T F): Aᵀ(TF)_x on x's rows, Bᵀ(TF)_x + (TF)_u on u's
            for a in range(b + 1):
                if a < n:
                    acc = 0.0
                    for k in range(n):
                        acc += A[k, a] * TF[k, b]
                else:
                    acc = TF[a, b]
                    for k in range(n):
                        acc += B[k, a - n] * TF[k, b]
                acc += 0.5 * (Wx[a, b] + Wx[b, a])
                S[j, a, b] = acc
                S[j, b, a] = acc


@njit(cache=True, inline="always")
def _label_move(B, pat, j, k, D):
    """``D[j, k] = B pat[j, k]``: the move of step ``j``'s label ``k`` (both ways of
    :func:`stage_directions` take it)."""
    for a in range(D.shape[2]):
        acc = 0.0
        for i in range(pat.shape[2]):
            acc += B[a, i] * pat[j, k, i]
        D[j, k, a] = acc


@njit(cache=True)
def stage_directions(Bd, pat, cnt, S, D, dSd):
    """Each step's moves ``D[j, k] = B_j pat[j, k]`` (N, kmax, n) and ``dSd[j, k] = D[j, k]ᵀ S_{j+1}
    D[j, k]`` for the first ``cnt[j]`` labels of step ``j`` (``Bd`` held or per stage), by a
    quadratic form per label: :func:`directions_by_product` where :func:`product_pays`."""
    N = pat.shape[0]
    n = D.shape[2]
    for j in range(N):
        B = stage(Bd, j)
        Sn = S[j + 1]
        for k in range(cnt[j]):
            _label_move(B, pat, j, k, D)
            quad = 0.0
            for a in range(n):
                row = 0.0
                for b in range(n):
                    row += Sn[a, b] * D[j, k, b]
                quad += D[j, k, a] * row
            dSd[j, k] = quad


@njit(cache=True, inline="always")
def product_pays(cnt, n: int, m: int) -> bool:
    """Whether :func:`directions_by_product` beats :func:`stage_directions` for label counts ``cnt``
    on a state of ``n`` entries and ``m`` channels: from twice the label count where their operation
    counts break even, ``2 n m / (n − m)`` (timed on a model per solve: npc-drive's 27 labels on 9
    states 5.0 -> 3.1 µs by the product, pmsm-drive's 8 on 5 faster by the quadratic forms)."""
    return n > m and np.max(cnt) * (n - m) > 2 * n * m


@njit(cache=True, inline="always")
def _product(X, Y, out):
    """``out = X Y``, each entry summed over the inner index in order (the products of
    :func:`directions_by_product`; ``X`` may be a transposed view)."""
    for a in range(out.shape[0]):
        for i in range(out.shape[1]):
            acc = 0.0
            for b in range(X.shape[1]):
                acc += X[a, b] * Y[b, i]
            out[a, i] = acc


@njit(cache=True)
def directions_by_product(Bd, pat, cnt, S, D, dSd):
    """:func:`stage_directions` with each ``dSd[j, k]`` as ``pᵀ (B_jᵀ S_{j+1} B_j) p`` for the
    label's pattern ``p``: the (m, m) product once per step instead of an (n, n) form per label."""
    N, _, m = pat.shape
    n = D.shape[2]
    SB = np.empty((n, m))
    BSB = np.empty((m, m))
    for j in range(N):
        B = stage(Bd, j)
        Sn = S[j + 1]
        _product(Sn, B, SB)
        _product(B.T, SB, BSB)
        for k in range(cnt[j]):
            _label_move(B, pat, j, k, D)
            quad = 0.0
            for i in range(m):
                if pat[j, k, i] != 0:
                    row = 0.0
                    for c in range(m):
                        row += BSB[i, c] * pat[j, k, c]
                    quad += pat[j, k, i] * row
            dSd[j, k] = quad


def lq_cost_to_go(
    Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, P: np.ndarray, R: np.ndarray, N: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(S, T, K, L)`` of :func:`cost_to_go` over ``N`` steps for state weights ``Q`` (stages) and
    ``P`` (terminal), as new arrays: what a solver of a fixed model computes once."""
    Ad, Bd = np.ascontiguousarray(Ad, dtype=float), np.ascontiguousarray(Bd, dtype=float)
    n = Ad.shape[-1]
    S = np.zeros((N + 1, n, n))
    T, K, L = np.zeros((N, n, n)), np.zeros((N, n, n)), np.zeros((N, n, n))
    floats = [np.ascontiguousarray(a, dtype=float) for a in (Q, P, R)]
    cost_to_go(Ad, Bd, *floats, S, T, K, L)
    return S, T, K, L


@njit(cache=True, inline="always")
def affine_cost_to_go(Ad, T, Kc, Lm, g, s, c, C, Q, P, ref):
    """Fill ``s`` (N+1, n) and ``c`` (N+1,) with the affine part of ``V_j`` (see the module).

    Parameters
    ----------
    Ad : (n, n) or (N, n, n)
        The dynamics, held or per stage.
    T, Kc, Lm : (N, n, n)
        ``T_j``, ``K_j`` and ``L_j`` of :func:`cost_to_go` on the same weights and model.
    g : (N, n)
        The affine terms of the dynamics (the drifts ``w_j`` in the error form).
    s, c : (N+1, n), (N+1,)
        Written.
    C, Q, P, ref : (p, n), (p, p), (p, p), (N+1, p), or all None
        The output matrix, the weights and the output reference ``r_0..r_N``; ``ref=None`` for
        ``r = 0`` (the error form), where ``C``, ``Q`` and ``P`` are not read.

    Notes
    -----
    Inlined into its callers (a compiled call would count references on each array it passes);
    with ``ref=None`` numba drops the reference branches at compile time, so the error form pays
    nothing for them.
    """
    N, n = g.shape
    if ref is None:
        for a in range(n):
            s[N, a] = 0.0
        c[N] = 0.0
    else:
        p = C.shape[0]
        Pr = np.empty(p)
        for a in range(p):
            acc = 0.0
            for b in range(p):
                acc += P[a, b] * ref[N, b]
            Pr[a] = acc
        for a in range(n):
            acc = 0.0
            for b in range(p):
                acc -= C[b, a] * Pr[b]
            s[N, a] = acc
        cN = 0.0
        for a in range(p):
            cN += ref[N, a] * Pr[a]
        c[N] = cN
        Qr = np.empty(p)
    t = np.empty(n)
    inner = np.empty(n)
    for j in range(N - 1, -1, -1):
        A = stage(Ad, j)
        # t = K_j s_{j+1};  c' = c_{j+1} - s_{j+1}' L_j s_{j+1}
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += Kc[j, a, b] * s[j + 1, b]
            t[a] = acc
        quad = 0.0
        for a in range(n):
            row = 0.0
            for b in range(n):
                row += Lm[j, a, b] * s[j + 1, b]
            quad += s[j + 1, a] * row
        cprime = c[j + 1] - quad
        # inner = T_j g_j + t;  g'T g and g't on the way
        gTg = 0.0
        gt = 0.0
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += T[j, a, b] * g[j, b]
            inner[a] = acc + t[a]
            gTg += g[j, a] * acc
            gt += g[j, a] * t[a]
        # s_j = Ad' inner (- C'Q r_j);  c_j = (r'Q r +) g'T g + 2 g't + c'
        if ref is None:
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += A[b, a] * inner[b]
                s[j, a] = acc
            c[j] = gTg + 2.0 * gt + cprime
        else:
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
                    acc += A[b, a] * inner[b]
                for b in range(p):
                    acc -= C[b, a] * Qr[b]
                s[j, a] = acc
            c[j] = rQr + gTg + 2.0 * gt + cprime
