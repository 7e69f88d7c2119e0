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
    """Sphere decoding of the general class (DESIGN.md §5); resumable like :func:`sphere_search`.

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
