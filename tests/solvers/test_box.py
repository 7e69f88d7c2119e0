"""``box-bnb`` (mpcq.solvers.box): brute force with a coupled R, and the admissibility of its
relaxation and dual bound."""

import itertools

import numpy as np
import pytest

import mpcq
import mpcq.solvers.kernels.sphere as sphere_kernel
from mpcq.core.horizon import HorizonModel
from mpcq.core.scenarios import overcomplete
from mpcq.solvers.base import Deadline
from mpcq.solvers.box import BoxBranchAndBound
from mpcq.solvers.kernels.local_search import pair_table
from mpcq.solvers.least_squares import least_squares_form

from ..helpers import brute_force, draw, random_scenario


@pytest.mark.parametrize("seed", [3, 4])
def test_box_bnb_equals_brute_force_with_coupled_R(seed):
    """A != 0, a non-diagonal R (split as λ_min I + R'), masks: the optimum of every sequence."""
    sc = random_scenario(seed, n=2, m=3)
    rng = np.random.default_rng(seed)
    X, Xr = draw(rng, 4, 2, spread=0.3)
    for horizon in (1, 2, 3):
        solver = BoxBranchAndBound(HorizonModel(sc, horizon))
        for i in range(4):
            mask = None if i % 2 else rng.random(3) > 0.3
            masks = None if mask is None else np.tile(mask, (horizon, 1))
            raw = solver.solve(X[i], Xr[i], masks, Deadline(None))
            assert raw.status == "optimal"
            if mask is not None:
                assert np.all(raw.u[:, ~mask] == 0)
            best = brute_force(sc, horizon, X[i], Xr[i], mask)
            cost = solver.model.cost(X[i], Xr[i], raw.u)
            assert cost == pytest.approx(best, rel=1e-10, abs=1e-12)


def test_box_relaxation_and_its_dual_bound_are_admissible():
    """J(U) = c0 + ‖b + AU‖² + Σ d|U| on ternary U, and the dual bound at any multiplier and on any
    sub-box stays below the best integer point of that box (brute force)."""
    sc = random_scenario(5, n=2, m=3)
    horizon = 2
    model = HorizonModel(sc, horizon)
    solver = BoxBranchAndBound(model)
    rng = np.random.default_rng(5)
    x_qs, x_ref = rng.normal(size=2), rng.normal(size=2)
    z = model.free_error(x_qs, x_ref)
    b = np.zeros(solver._p)
    b[: solver._p_err] = solver._Cw @ z[2:]
    c0 = z[:2] @ sc.Q @ z[:2]
    points = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=6)))
    A = solver._form.matrix()
    values = np.array([np.sum((b + A @ u) ** 2) + solver._d @ np.abs(u) for u in points])
    np.testing.assert_allclose(values + c0, model.cost(x_qs, x_ref, points.reshape(-1, 2, 3)), rtol=1e-10)
    for _ in range(60):
        lo = rng.integers(-1, 1, 6).astype(float)
        hi = np.maximum(lo, rng.integers(-1, 2, 6)).astype(float)
        inside = np.all((points >= lo) & (points <= hi), axis=1)
        nu = b + A @ rng.uniform(lo, hi) + rng.normal(scale=0.1, size=b.shape)
        bound = sphere_kernel._dual_bound(solver._problem, b, lo, hi, nu)
        assert bound <= values[inside].min() + 1e-12


def test_coupled_R_form_is_the_stacked_one_and_box_bnb_agrees_with_sphere_decoding():
    """A tridiagonal R: its root costs each column two sparse rows (not N·m dense ones), the form's
    pair table is the Gram matrix of the whole A, and box-bnb's optimum is sphere decoding's."""
    sc = overcomplete(12, seed=3, coupling=0.3)
    model = HorizonModel(sc, 2)
    form = least_squares_form(model)
    assert form.root_index.shape == (24, 2) and form.rows == form.At.shape[1] + 24
    A = form.matrix()
    R_stacked = A[form.At.shape[1] :].T @ A[form.At.shape[1] :] + np.diag(form.d)
    np.testing.assert_allclose(R_stacked, np.kron(np.eye(2), sc.R), atol=1e-15)
    ternary = np.array([-1.0, 0.0, 1.0]), np.ones((12, 3), bool)
    table = pair_table(form.At, form.root_index, form.root_value, form.norms, form.d, *ternary)
    np.testing.assert_allclose(table[:24], A.T @ A)
    box, sphere = mpcq.MPC(sc, 2, solver="box-bnb"), mpcq.MPC(sc, 2, solver="sphere")
    rng = np.random.default_rng(3)
    X, Xr = draw(rng, 8, 4, spread=0.5)
    for x, xr in zip(X, Xr, strict=True):
        a, b = box.solve(x, xr), sphere.solve(x, xr)
        assert a.status == b.status == "optimal"
        assert a.cost == pytest.approx(b.cost, rel=1e-10, abs=1e-12)
        assert model.cost(x, xr, a.u) == pytest.approx(a.cost, rel=1e-12)
