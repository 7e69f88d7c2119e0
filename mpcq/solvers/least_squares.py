"""The MPC cost as a least-squares term plus a diagonal one, the form ``box-bnb`` relaxes and the
per-channel policies search (:mod:`mpcq.learn.heads`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from mpcq.core.horizon import HorizonModel

__all__ = ["LeastSquaresForm", "least_squares_form"]


class LeastSquaresForm(NamedTuple):
    """``J(U) = e_0ᵀQe_0 + ‖b + AU‖² + Σ_i d_i U_i²`` for the flattened ``U`` (N·m,) at any levels,
    with ``b = offset @ [x_qs, x_ref]`` (see :func:`least_squares_form`)."""

    At: np.ndarray  #: ``Aᵀ`` (N·m, p), contiguous
    norms: np.ndarray  #: the squared column norms of ``A`` (N·m,)
    d: np.ndarray  #: the diagonal weights (N·m,)
    Cw: np.ndarray  #: the square root of ``diag(Q, …, Q, P)`` on ``e_1..e_N``
    offset: np.ndarray  #: ``[x_qs, x_ref]`` to ``b`` (p, 2n)


def least_squares_form(model: HorizonModel) -> LeastSquaresForm:
    """The MPC cost as a least-squares term plus a diagonal one (the form :class:`BoxBranchAndBound`
    relaxes and :mod:`mpcq.learn.heads` searches).

    ``R = diag(d) + R'`` with ``d`` the diagonal of a diagonal ``R``, else ``λ_min(R)``; ``R'``'s
    square root goes into extra rows of ``A``. ``A, b`` are the weighted prediction of the errors
    ``e_1..e_N``.

    >>> import mpcq
    >>> model = HorizonModel(mpcq.load_scenario("overcomplete-m32"), 2)
    >>> form = least_squares_form(model)
    >>> x, r, U = np.full(4, 0.3), np.full(4, 0.2), np.ones(64)
    >>> b = form.offset @ np.concatenate([x, r])
    >>> e0 = x - r
    >>> J = e0 @ model.scenario.Q @ e0 + np.sum((b + form.At.T @ U) ** 2) + form.d @ U**2
    >>> bool(np.isclose(J, model.cost(x, r, U.reshape(2, 32))))
    True
    """
    sc = model.scenario
    N, n, m = model.N, model.n, model.m

    def root(M: np.ndarray) -> np.ndarray:
        # C with CᵀC = M for a semidefinite M (Q may be singular)
        lam, vec = np.linalg.eigh((M + M.T) / 2)
        return np.sqrt(np.clip(lam, 0, None))[:, None] * vec.T

    blocks = [root(sc.Q)] * (N - 1) + [root(sc.P)]
    Cw = scipy.linalg.block_diag(*blocks)
    A = Cw @ model.gamma[n:]
    if np.count_nonzero(sc.R - np.diag(np.diag(sc.R))) == 0:
        d = np.diag(sc.R).copy()
    else:
        lam = float(np.linalg.eigvalsh(sc.R)[0])
        d = np.full(m, max(lam, 0.0))
        A = np.vstack([A, np.kron(np.eye(N), root(sc.R - np.diag(d)))])
    At = np.ascontiguousarray(A.T)
    # free_error's e_1..e_N are Ad^j x_qs - Phi^j x_ref: linear in [x_qs, x_ref]
    offset = np.zeros((A.shape[0], 2 * n))
    offset[: Cw.shape[0], :n] = Cw @ model.ad_powers[1:].reshape(N * n, n)
    offset[: Cw.shape[0], n:] = -Cw @ model.phi_powers[1:].reshape(N * n, n)
    return LeastSquaresForm(At, np.einsum("ia,ia->i", At, At), np.tile(d, N), Cw, offset)
