"""Sphere decoding (Geyer & Quevedo) and the box-relaxation branch and bound, compiled with numba.

Sphere decoding writes the condensed cost as ``‖R(U − Ū)‖² + c₀`` with ``Ū = −G⁻¹f`` and ``R``
*lower* triangular (``G = RᵀR``), plus the general class's switching term ``Σ s1_d |ΔU_d|``. Row ``i``
of ``R(U − Ū)`` involves ``U_0 … U_i`` only, so once ``U_0 … U_{d-1}`` are fixed the rows ``i < d``
are exact and the others can be made zero by real-valued free variables: their sum (with the
switching terms of the fixed variables, which are nonnegative) is an admissible bound. The search
fixes one variable per level over its finite domain, children cheapest first (Schnorr–Euchner), so
it needs no alphabet and works for any number of channels. Variables are in time order (``u_0``
first), the order the receding horizon cares about.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mpcq.solvers.kernels.local_search import add_column, column_dot, descend, residual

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
]

#: sphere_search integer slots: the current depth (-2 before the start, -1 when done), the nodes
#: visited, and 1 once ``best_u`` holds a feasible sequence
DEPTH, NODES, FOUND = 0, 1, 2


@njit(cache=True)
def sphere_search(
    R, ubar, levels, nlevels, prev_of, s1, max_step, budget, ival, fval, U, best_u, partial, rowacc,
    choices, values, nchoice, which,
):  # fmt: skip
    """Depth-first sphere decoding over finite level sets, resumable in slices of ``budget`` nodes.

    Minimises ``‖R(U − Ū)‖² + Σ_d s1_d |U_d − U[prev_of[d]]|`` over ``U_d ∈ levels[d, :nlevels[d]]``
    subject to ``|U_d − U[prev_of[d]]| ≤ max_step[d]``. ``prev_of[d]`` is the same channel one step
    earlier, or a slot of ``U`` past ``L`` holding a level fixed before the horizon (``u_prev``).
    Variable ``d`` is fixed at depth ``d``. Its children are the levels within its step limit in
    order of their partial cost (the exact rows ``0 … d`` of the residual plus the switching terms
    so far, a lower bound on every completion), so the first child above the incumbent ends the
    depth. The paper's problem is the special case of ternary levels, ``prev_of`` pointing at a
    zero slot, ``s1 = 0`` and the channel bounds (1, or 0 for a dropped channel) as ``max_step``;
    its children then come in order of distance from the conditional centre.

    Parameters
    ----------
    R : float array (L, L)
        The lower-triangular factor of the Hessian, ``G = RᵀR``.
    ubar : float array (L,)
        The unconstrained minimiser ``Ū = −G⁻¹f``.
    levels, nlevels : float array (L, W), int array (L,)
        Variable ``d``'s domain is ``levels[d, :nlevels[d]]``, in any order: children of equal
        partial cost keep it. Levels the step limits cannot complete cost only dead ends, which is
        why callers reduce the domains first.
    prev_of : int array (L,)
        The slot of ``U`` that variable ``d``'s switching term and step limit measure from.
    s1, max_step : float arrays (L,)
        The switching weights and the step limits (``inf`` for none).
    budget : int
        Nodes this call may visit.
    ival : int array (3,)
        ``DEPTH``, ``NODES``, ``FOUND``. To start a search set ``(-2, 0, 0)``, or ``(-2, 0, 1)``
        with an incumbent in ``fval`` and ``best_u``.
    fval : float array (1,)
        The incumbent's value (``inf`` for none); on return, the best value found.
    U : float array (L + k,)
        The current point in ``U[:L]``; ``U[L:]`` holds the levels fixed before the horizon, set by
        the caller.
    best_u : float array (L,)
        The incumbent (the best point found, on return, once ``ival[FOUND]`` is 1).
    partial, rowacc : float arrays (L + 1,), (L + 1, L)
        Work space kept between slices: the partial cost at each depth and the accumulated rows
        ``rowacc[d, i] = Σ_{j<d} R[i, j] (U_j − Ū_j)``.
    choices, values, nchoice, which : float arrays (L, W), int arrays (L,)
        Work space kept between slices: each depth's children in order with their partial costs,
        their count and the next one to visit.

    Returns
    -------
    bool
        True when the search is complete, False when it stopped after ``budget`` nodes.
    """
    L = ubar.shape[0]
    stop = ival[NODES] + budget
    if ival[DEPTH] == -2:
        partial[0] = 0.0
        for i in range(L):
            rowacc[0, i] = 0.0
        ival[DEPTH] = 0
        _children(0, R, ubar, levels, nlevels, prev_of, s1, max_step, U, rowacc, partial, choices, values,
                  nchoice, which)  # fmt: skip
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
                best_u[:] = U[:L]
                ival[FOUND] = 1
            continue
        partial[d + 1] = value
        delta = v - ubar[d]
        for i in range(d + 1, L):
            rowacc[d + 1, i] = rowacc[d, i] + R[i, d] * delta
        ival[DEPTH] = d + 1
        _children(d + 1, R, ubar, levels, nlevels, prev_of, s1, max_step, U, rowacc, partial, choices,
                  values, nchoice, which)  # fmt: skip
    return True


@njit(cache=True)
def _children(
    d, R, ubar, levels, nlevels, prev_of, s1, max_step, U, rowacc, partial, choices, values, nchoice, which,
):  # fmt: skip
    """The levels allowed for variable ``d`` after ``U_0 … U_{d-1}``, cheapest partial cost first."""
    which[d] = 0
    # one unconditional load (u_prev lives in U's tail): choosing between two arrays here made the
    # compiled search two to three times slower
    prev = U[prev_of[d]]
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
def _dual_bound(problem, b, lo, hi, r):
    """The Lagrangian bound ``2νᵀb − ‖ν‖² + Σ_i min_{x_i ∈ [lo_i, hi_i]} (2 (Aᵀν)_i x_i + d_i |x_i|)``
    at ``ν = r``: a lower bound of ``‖b + Ax‖² + Σ d_i |x_i|`` over the box, for *any* ``ν``."""
    At, Ci, Cv, _, d = problem
    total = 0.0
    for a in range(r.shape[0]):
        total += 2.0 * r[a] * b[a] - r[a] * r[a]
    for i in range(At.shape[0]):
        g = column_dot(At, Ci, Cv, i, r)
        total += _box_term(g, lo[i], hi[i], d[i])
    return total


@njit(cache=True)
def _value(r, d, x):
    total = 0.0
    for a in range(r.shape[0]):
        total += r[a] * r[a]
    for i in range(x.shape[0]):
        total += d[i] * abs(x[i])
    return total


@njit(cache=True)
def _sweep(problem, lo, hi, x, r):
    """One pass of exact coordinate descent on ``‖r‖² + Σ d_i |x_i|`` over the box (``r = b + Ax``)."""
    At, Ci, Cv, norms, d = problem
    for i in range(At.shape[0]):
        if lo[i] == hi[i]:
            continue
        old = x[i]
        nrm = norms[i]
        g = column_dot(At, Ci, Cv, i, r) - nrm * old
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
            add_column(At, Ci, Cv, i, t - old, r)
            x[i] = t


@njit(cache=True)
def _round_cost(problem, b, lo, hi, x, u, r2):
    """Round ``x`` into the box's integers as ``u`` and return its exact value ``‖b + Au‖² + Σ d|u|``."""
    At, Ci, Cv, _, d = problem
    for i in range(x.shape[0]):
        v = np.rint(x[i])
        if v < lo[i]:
            v = lo[i]
        elif v > hi[i]:
            v = hi[i]
        u[i] = v
    residual(At, Ci, Cv, b, u, r2)
    return _value(r2, d, u)


#: the ternary levels the polish moves between (every variable of the box search is ternary)
_TERNARY = np.array([-1.0, 0.0, 1.0])
_ANY_LEVEL = np.ones((1, 3), dtype=np.bool_)
#: the polish stops at a local minimum, however many passes that takes
_UNBOUNDED = 1 << 62


@njit(cache=True)
def _polish(problem, lo, hi, u, r2):
    """Greedy one-variable moves on the integer point ``u`` until none improves (the shared level
    search, :func:`mpcq.solvers.kernels.local_search.descend`); returns its value."""
    At, Ci, Cv, norms, d = problem
    descend(At, Ci, Cv, norms, d, _TERNARY, _ANY_LEVEL, lo, hi, u, r2, _UNBOUNDED)
    return _value(r2, d, u)


#: box_search integer slots
BOX_TOP, BOX_TRAIL, BOX_NODES, BOX_STARTED = 0, 1, 2, 3


@njit(cache=True)
def box_search(problem, b, lo, hi, budget, sweeps, root_sweeps, ival, fval, work, stack, trail):
    """Depth-first branch and bound on ``min ‖b + AU‖² + Σ d_i U_i²`` over integer ``U`` in the box
    ``[lo, hi]`` (ternary: ``U_i² = |U_i|``); resumable in slices of ``budget`` nodes, True when done.

    The arrays come packed: ``problem`` is the least-squares form ``(At, Ci, Cv, norms, d)``
    (:func:`mpcq.solvers.kernels.local_search.residual`'s columns, their squared norms, the ``|u|``
    weights); ``work`` the relaxed point, its residual, the incumbent, the rounded point and its
    residual ``(x, r, best_u, u, r2)``; ``stack`` the open nodes ``(var, lo, hi, trail mark)``;
    ``trail`` the domain changes to undo ``(var, lo, hi)``. ``ival`` (:data:`BOX_TOP`, …) and
    ``fval`` (the incumbent's value) carry the search between slices. Unpacking is free in compiled
    code, and the call's dispatch is per slice of ``budget`` nodes.

    Each node's bound is the Lagrangian (dual) bound of its box/L1 relaxation at the residual of a
    few coordinate-descent sweeps (:func:`_dual_bound`): a lower bound for any multiplier, so the cut
    is rigorous however far the sweeps got. A node is cut when that bound reaches the incumbent
    ``fval[0]`` less ``1e-11 (1 + |fval|)``. Otherwise the rounded relaxed point offers an incumbent
    and the node splits on its most fractional variable (weighted by its column norm), or, when the
    point is integral and the bound still open, on the free variable of largest column norm, nearer
    side first. ``lo/hi`` are the current domains, restored from the trail when a node is left.
    """
    At, Ci, Cv, norms, d = problem
    x, r, best_u, u, r2 = work
    st_var, st_lo, st_hi, st_trail = stack
    tr_var, tr_lo, tr_hi = trail
    L = At.shape[0]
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
        residual(At, Ci, Cv, b, x, r)
        limit = fval[0] - 1e-11 * (1.0 + abs(fval[0]))
        cut = False
        bound = -np.inf
        count = root_sweeps if var < 0 else sweeps
        for it in range(count):
            _sweep(problem, lo, hi, x, r)
            if it % 2 == 1 or it == count - 1:
                bound = _dual_bound(problem, b, lo, hi, r)
                if bound >= limit:
                    cut = True
                    break
                primal = _value(r, d, x)
                # the relaxation's optimum is at most primal: below the incumbent no bound can cut
                if (primal < limit and var >= 0) or primal - bound <= 1e-9 * (1.0 + abs(primal)):
                    break
        if cut:
            continue
        value = _round_cost(problem, b, lo, hi, x, u, r2)
        if var < 0:
            value = _polish(problem, lo, hi, u, r2)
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
