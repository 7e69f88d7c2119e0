"""The affine part of the unconstrained LQ cost-to-go, compiled: the one recursion both branch and
bounds bound their tails with.

:func:`mpcq.core.horizon.lq_cost_to_go` computes the quadratic part ``S_j`` (and ``T_j``, ``K_j``,
``L_j``) once per model in numpy. What depends on the instance is the affine part ``(s_j, c_j)`` of

    V_j(x) = xᵀS_j x + 2 s_jᵀx + c_j,

the least cost of steps ``j..N`` from state ``x`` with real-valued inputs, stage cost
``(Cx − r_j)ᵀQ(Cx − r_j) + uᵀRu``, terminal cost ``(Cx − r_N)ᵀP(Cx − r_N)`` and dynamics
``x⁺ = Ad x + Bd u + g_j``. Completing the square in ``u`` gives, with ``t_j = K_j s_{j+1}``,

    s_N = −CᵀP r_N,
    c_N = r_NᵀP r_N,
    s_j = Adᵀ(T_j g_j + t_j) − CᵀQ r_j,
    c_j = r_jᵀQ r_j + g_jᵀT_j g_j + 2 g_jᵀt_j + c_{j+1} − s_{j+1}ᵀL_j s_{j+1}.

The alphabet search's error form ``e_{j+1} = Ad e_j + w_j + Bd u_j`` (weights ``Q``, ``P`` on ``e``) is
this recursion with ``C = I``, ``r = 0`` and ``g = w``: every reference term is then an exact zero
(``C`` appears in no other term), so that caller passes ``ref=None`` and they are not computed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["affine_cost_to_go"]


@njit(cache=True, inline="always")
def affine_cost_to_go(Ad, T, Kc, Lm, g, s, c, C, Q, P, ref):
    """Fill ``s`` (N+1, n) and ``c`` (N+1,) with the affine part of ``V_j`` (see the module).

    Parameters
    ----------
    Ad : (n, n)
        The dynamics.
    T, Kc, Lm : (N, n, n)
        ``T_j``, ``K_j`` and ``L_j`` of :func:`~mpcq.core.horizon.lq_cost_to_go` on the same weights.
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
                    acc += Ad[b, a] * inner[b]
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
                    acc += Ad[b, a] * inner[b]
                for b in range(p):
                    acc -= C[b, a] * Qr[b]
                s[j, a] = acc
            c[j] = rQr + gTg + 2.0 * gt + cprime
