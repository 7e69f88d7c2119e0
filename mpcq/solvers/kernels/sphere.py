"""Sphere decoding of the condensed problem (Geyer & Quevedo), compiled with numba.

``J(U) = UᵀGU + 2fᵀU + c = ‖R(U − Ū)‖² + c₀`` with ``Ū = −G⁻¹f`` and ``R`` *lower* triangular
(``G = RᵀR``). Row ``i`` of ``R(U − Ū)`` involves ``U_0 … U_i`` only, so once ``U_0 … U_{d-1}`` are
fixed the rows ``i < d`` are exact and the others can be made zero by real-valued free variables:
their sum is an admissible bound, and the search over ``U_i ∈ {-1, 0, 1}`` (one variable per level,
children closest to the conditional centre first, Schnorr–Euchner) needs no alphabet, so it works for
any number of channels. Variables are in time order (``u_0`` first), the order the receding horizon
cares about.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq.solvers.kernels.local_search import descend

__all__ = [
    "BOX_NODES",
    "BOX_STARTED",
    "BOX_TOP",
    "BOX_TRAIL",
    "DEPTH",
    "FOUND",
    "NODES",
    "box_search",
    "sphere_search",
    "sphere_search_general",
]

DEPTH, NODES = 0, 1


@njit(cache=True)
def sphere_search(R, ubar, upper, budget, ival, fval, U, best_u, partial, rowacc, choices, nchoice, which):
    """Run (or resume, ``ival[DEPTH] = -2`` to start) for at most ``budget`` nodes; True when done.

    ``fval[0]`` holds the best ``‖R(U − Ū)‖²`` found (the incumbent on entry), ``best_u`` its point;
    ``upper[i]`` is 0 for a variable fixed at zero by the channel mask, else 1.
    """
    L = ubar.shape[0]
    stop = ival[NODES] + budget
    if ival[DEPTH] == -2:
        partial[0] = 0.0
        for i in range(L):
            rowacc[0, i] = 0.0
        ival[DEPTH] = 0
        _children(0, R, ubar, upper, rowacc, partial, choices, nchoice, which)
    while ival[DEPTH] >= 0:
        if ival[NODES] >= stop:
            return False
        d = ival[DEPTH]
        if which[d] >= nchoice[d]:
            ival[DEPTH] = d - 1
            continue
        v = choices[d, which[d]]
        which[d] += 1
        diag = R[d, d]
        resid = diag * (v - ubar[d]) + rowacc[d, d]
        value = partial[d] + resid * resid
        if value - 1e-12 * (1.0 + value) > fval[0]:
            ival[DEPTH] = d - 1  # the other choices lie farther from the centre: no better
            continue
        ival[NODES] += 1
        U[d] = v
        if d == L - 1:
            if value < fval[0]:
                fval[0] = value
                best_u[:] = U
            continue
        partial[d + 1] = value
        delta = v - ubar[d]
        for i in range(d + 1, L):
            rowacc[d + 1, i] = rowacc[d, i] + R[i, d] * delta
        ival[DEPTH] = d + 1
        _children(d + 1, R, ubar, upper, rowacc, partial, choices, nchoice, which)
    return True


@njit(cache=True)
def _children(d, R, ubar, upper, rowacc, partial, choices, nchoice, which):
    """The values allowed for variable ``d``, nearest to its conditional centre first."""
    which[d] = 0
    if upper[d] == 0:
        choices[d, 0] = 0
        nchoice[d] = 1
        return
    centre = ubar[d] - rowacc[d, d] / R[d, d]
    near = min(1, max(-1, int(np.rint(centre))))
    choices[d, 0] = near
    if near == 0:
        if centre >= 0:
            choices[d, 1], choices[d, 2] = 1, -1
        else:
            choices[d, 1], choices[d, 2] = -1, 1
    elif near == 1:
        choices[d, 1], choices[d, 2] = 0, -1
    else:
        choices[d, 1], choices[d, 2] = 0, 1
    nchoice[d] = 3


FOUND = 2


@njit(cache=True)
def sphere_search_general(
    R, ubar, levels, nlevels, prev_of, u_prev, s1, max_step, budget, ival, fval, U, best_u, partial,
    rowacc, choices, values, nchoice, which,
):  # fmt: skip
    """Sphere decoding of the general class (docs/design.md §2); resumable like :func:`sphere_search`.

    Variable ``d`` (channel ``d mod m`` at step ``d // m``) takes one of ``levels[d, :nlevels[d]]``
    (its domain: masks and step limits already applied, every level of it completable). The search
    minimises ``‖R(U − Ū)‖² + Σ s1_d |U_d − U_{prev_of[d]}|`` (``u_prev[d]`` where ``prev_of[d] < 0``)
    under ``|U_d − U_{prev_of[d]}| ≤ max_step[d]``. The 1-norm term of ``U_d`` is known once ``U_d``
    is fixed and is nonnegative, so adding it to the partial cost keeps the bound admissible;
    children are ordered by their whole partial cost. ``ival[FOUND]`` is 1 once ``best_u`` holds a
    feasible sequence (``fval[0]`` its value; ``inf`` on entry for none).
    """
    L = ubar.shape[0]
    stop = ival[NODES] + budget
    if ival[DEPTH] == -2:
        partial[0] = 0.0
        for i in range(L):
            rowacc[0, i] = 0.0
        ival[DEPTH] = 0
        _general_children(0, R, ubar, levels, nlevels, prev_of, u_prev, s1, max_step, U, rowacc, partial,
                          choices, values, nchoice, which)  # fmt: skip
    while ival[DEPTH] >= 0:
        if ival[NODES] >= stop:
            return False
        d = ival[DEPTH]
        if which[d] >= nchoice[d]:
            ival[DEPTH] = d - 1
            continue
        k = which[d]
        which[d] += 1
        v = choices[d, k]
        value = values[d, k]
        if value - 1e-12 * (1.0 + value) > fval[0]:
            ival[DEPTH] = d - 1  # children are in order of value: the others are no better
            continue
        ival[NODES] += 1
        U[d] = v
        if d == L - 1:
            if value < fval[0] or ival[FOUND] == 0:
                fval[0] = value
                best_u[:] = U
                ival[FOUND] = 1
            continue
        partial[d + 1] = value
        delta = v - ubar[d]
        for i in range(d + 1, L):
            rowacc[d + 1, i] = rowacc[d, i] + R[i, d] * delta
        ival[DEPTH] = d + 1
        _general_children(d + 1, R, ubar, levels, nlevels, prev_of, u_prev, s1, max_step, U, rowacc,
                          partial, choices, values, nchoice, which)  # fmt: skip
    return True


@njit(cache=True)
def _general_children(
    d, R, ubar, levels, nlevels, prev_of, u_prev, s1, max_step, U, rowacc, partial, choices, values, nchoice,
    which,
):  # fmt: skip
    """The levels allowed for variable ``d`` after ``U_0 … U_{d-1}``, cheapest partial cost first."""
    which[d] = 0
    prev = u_prev[d] if prev_of[d] < 0 else U[prev_of[d]]
    count = 0
    for k in range(nlevels[d]):
        v = levels[d, k]
        step = abs(v - prev)
        if step > max_step[d]:
            continue
        resid = R[d, d] * (v - ubar[d]) + rowacc[d, d]
        value = partial[d] + resid * resid + s1[d] * step
        pos = count  # insertion sort: at most a handful of levels
        while pos > 0 and values[d, pos - 1] > value:
            values[d, pos] = values[d, pos - 1]
            choices[d, pos] = choices[d, pos - 1]
            pos -= 1
        values[d, pos] = value
        choices[d, pos] = v
        count += 1
    nchoice[d] = count


# ---------------------------------------------------------------------- box/L1-relaxation branch and bound
@njit(cache=True)
def _box_term(g, lo, hi, d):
    """``min over x in [lo, hi] of 2 g x + d |x|`` (a convex piecewise-linear function of x)."""
    best = 2.0 * g * lo + d * abs(lo)
    t = 2.0 * g * hi + d * abs(hi)
    if t < best:
        best = t
    if lo <= 0 <= hi and best > 0.0:
        best = 0.0
    return best


@njit(cache=True)
def _dual_bound(At, b, d, lo, hi, r):
    """The Lagrangian bound ``2νᵀb − ‖ν‖² + Σ_i min_{x_i ∈ [lo_i, hi_i]} (2 (Aᵀν)_i x_i + d_i |x_i|)``
    at ``ν = r``: a lower bound of ``‖b + Ax‖² + Σ d_i |x_i|`` over the box, for *any* ``ν``."""
    L, p = At.shape
    total = 0.0
    for a in range(p):
        total += 2.0 * r[a] * b[a] - r[a] * r[a]
    for i in range(L):
        g = 0.0
        for a in range(p):
            g += At[i, a] * r[a]
        total += _box_term(g, lo[i], hi[i], d[i])
    return total


@njit(cache=True)
def _residual(At, b, x, r):
    L, p = At.shape
    for a in range(p):
        r[a] = b[a]
    for i in range(L):
        if x[i] != 0.0:
            for a in range(p):
                r[a] += At[i, a] * x[i]


@njit(cache=True)
def _value(r, d, x):
    total = 0.0
    for a in range(r.shape[0]):
        total += r[a] * r[a]
    for i in range(x.shape[0]):
        total += d[i] * abs(x[i])
    return total


@njit(cache=True)
def _sweep(At, norms, d, lo, hi, x, r):
    """One pass of exact coordinate descent on ``‖r‖² + Σ d_i |x_i|`` over the box (``r = b + Ax``)."""
    L, p = At.shape
    for i in range(L):
        if lo[i] == hi[i]:
            continue
        old = x[i]
        nrm = norms[i]
        g = 0.0
        for a in range(p):
            g += At[i, a] * r[a]
        g -= nrm * old
        # minimise nrm t² + 2 g t + d |t| on [lo, hi]: soft threshold, then clip (convex in t)
        if nrm > 0.0:
            t = 0.0
            if g > 0.5 * d[i]:
                t = -(g - 0.5 * d[i]) / nrm
            elif g < -0.5 * d[i]:
                t = -(g + 0.5 * d[i]) / nrm
        else:
            t = 0.0 if g == 0.0 else (-1.0 if g > 0 else 1.0)
        if t < lo[i]:
            t = lo[i]
        elif t > hi[i]:
            t = hi[i]
        if t != old:
            delta = t - old
            for a in range(p):
                r[a] += At[i, a] * delta
            x[i] = t


@njit(cache=True)
def _round_cost(At, b, d, lo, hi, x, u, r2):
    """Round ``x`` into the box's integers as ``u`` and return its exact value ``‖b + Au‖² + Σ d|u|``."""
    for i in range(x.shape[0]):
        v = np.rint(x[i])
        if v < lo[i]:
            v = lo[i]
        elif v > hi[i]:
            v = hi[i]
        u[i] = v
    _residual(At, b, u, r2)
    return _value(r2, d, u)


#: the ternary levels the polish moves between (every variable of the box search is ternary)
_TERNARY = np.array([-1.0, 0.0, 1.0])
_ANY_LEVEL = np.ones((1, 3), dtype=np.bool_)
#: the polish stops at a local minimum, however many passes that takes
_UNBOUNDED = 1 << 62


@njit(cache=True)
def _polish(At, norms, d, lo, hi, u, r2):
    """Greedy one-variable moves on the integer point ``u`` until none improves (the shared level
    search, :func:`mpcq.solvers.kernels.local_search.descend`); returns its value."""
    descend(At, norms, d, _TERNARY, _ANY_LEVEL, lo, hi, u, r2, _UNBOUNDED)
    return _value(r2, d, u)


#: box_search integer slots
BOX_TOP, BOX_TRAIL, BOX_NODES, BOX_STARTED = 0, 1, 2, 3


@njit(cache=True)
def box_search(At, norms, b, d, lo, hi, budget, sweeps, root_sweeps, ival, fval, x, r, best_u, u, r2,
               st_var, st_lo, st_hi, st_trail, tr_var, tr_lo, tr_hi):  # fmt: skip
    """Depth-first branch and bound on ``min ‖b + AU‖² + Σ d_i U_i²`` over integer ``U`` in the box
    ``[lo, hi]`` (ternary: ``U_i² = |U_i|``); resumable in slices of ``budget`` nodes, True when done.

    Each node's bound is the Lagrangian (dual) bound of its box/L1 relaxation at the residual of a
    few coordinate-descent sweeps (:func:`_dual_bound`): a lower bound for any multiplier, so the cut
    is rigorous however far the sweeps got. A node is cut when that bound reaches the incumbent
    ``fval[0]`` less ``1e-11 (1 + |fval|)``. Otherwise the rounded relaxed point offers an incumbent
    and the node splits on its most fractional variable (weighted by its column norm), or, when the
    point is integral and the bound still open, on the free variable of largest column norm, nearer
    side first. ``lo/hi`` are the current domains, restored from the trail when a node is left.
    """
    L, p = At.shape
    stop = ival[BOX_NODES] + budget
    if ival[BOX_STARTED] == 0:
        ival[BOX_STARTED] = 1
        ival[BOX_TOP] = 1
        ival[BOX_TRAIL] = 0
        st_var[0] = -1
        st_trail[0] = 0
    while ival[BOX_TOP] > 0:
        if ival[BOX_NODES] >= stop:
            return False
        ival[BOX_TOP] -= 1
        top = ival[BOX_TOP]
        # restore the parent's domains, then apply this child's
        while ival[BOX_TRAIL] > st_trail[top]:
            ival[BOX_TRAIL] -= 1
            t = ival[BOX_TRAIL]
            lo[tr_var[t]] = tr_lo[t]
            hi[tr_var[t]] = tr_hi[t]
        var = st_var[top]
        if var >= 0:
            t = ival[BOX_TRAIL]
            tr_var[t] = var
            tr_lo[t] = lo[var]
            tr_hi[t] = hi[var]
            ival[BOX_TRAIL] = t + 1
            lo[var] = st_lo[top]
            hi[var] = st_hi[top]
        ival[BOX_NODES] += 1
        for i in range(L):
            if x[i] < lo[i]:
                x[i] = lo[i]
            elif x[i] > hi[i]:
                x[i] = hi[i]
        _residual(At, b, x, r)
        limit = fval[0] - 1e-11 * (1.0 + abs(fval[0]))
        cut = False
        bound = -np.inf
        count = root_sweeps if var < 0 else sweeps
        for it in range(count):
            _sweep(At, norms, d, lo, hi, x, r)
            if it % 2 == 1 or it == count - 1:
                bound = _dual_bound(At, b, d, lo, hi, r)
                if bound >= limit:
                    cut = True
                    break
                primal = _value(r, d, x)
                # the relaxation's optimum is at most primal: below the incumbent no bound can cut
                if (primal < limit and var >= 0) or primal - bound <= 1e-9 * (1.0 + abs(primal)):
                    break
        if cut:
            continue
        value = _round_cost(At, b, d, lo, hi, x, u, r2)
        if var < 0:
            value = _polish(At, norms, d, lo, hi, u, r2)
        if value < fval[0]:
            fval[0] = value
            best_u[:] = u
            limit = fval[0] - 1e-11 * (1.0 + abs(fval[0]))
            if bound >= limit:
                continue
        # branch
        pick = -1
        score = 0.0
        for i in range(L):
            if lo[i] == hi[i]:
                continue
            frac = abs(x[i] - np.rint(x[i]))
            sc = frac * np.sqrt(norms[i])
            if frac > 1e-9 and sc > score:
                score = sc
                pick = i
        top = ival[BOX_TOP]
        trail = ival[BOX_TRAIL]
        if pick >= 0:
            below = np.floor(x[pick])
            above = below + 1.0
            near_low = x[pick] - below < above - x[pick]
            # push the far side first so the near side is searched first
            for side in range(2):
                low_side = (side == 0) != near_low
                st_var[top] = pick
                st_trail[top] = trail
                if low_side:
                    st_lo[top] = lo[pick]
                    st_hi[top] = below
                else:
                    st_lo[top] = above
                    st_hi[top] = hi[pick]
                top += 1
        else:
            best_norm = -1.0
            for i in range(L):
                if lo[i] != hi[i] and norms[i] > best_norm:
                    best_norm = norms[i]
                    pick = i
            if pick < 0:  # every variable fixed: the rounded point was this leaf, already offered
                continue
            v = np.rint(x[pick])
            # the values of the domain other than v (far ones first), then v itself
            for w in (lo[pick], hi[pick], 0.0):
                if w == v or w < lo[pick] or w > hi[pick]:
                    continue
                dup = False
                for q in range(ival[BOX_TOP], top):
                    if st_lo[q] == w:
                        dup = True
                if dup:
                    continue
                st_var[top] = pick
                st_trail[top] = trail
                st_lo[top] = w
                st_hi[top] = w
                top += 1
            st_var[top] = pick
            st_trail[top] = trail
            st_lo[top] = v
            st_hi[top] = v
            top += 1
        ival[BOX_TOP] = top
    return True
