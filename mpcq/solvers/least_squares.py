"""The MPC cost as a least-squares term plus a diagonal one, the form ``box-bnb`` relaxes and the
per-channel policies search (:mod:`mpcq.learn.heads`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from mpcq.core.horizon import HorizonModel

__all__ = ["LeastSquaresForm", "coupled_root", "least_squares_form"]


class LeastSquaresForm(NamedTuple):
    """``J(U) = e_0ᵀQe_0 + ‖b + AU‖² + Σ_i d_i U_i²`` for the flattened ``U`` (N·m,) at any levels,
    with ``b = offset @ [x_qs, x_ref]`` (see :func:`least_squares_form`). ``A``'s rows are ``p``
    dense ones (``At``) and, for a coupled ``R``, ``N·m`` sparse ones below them (``root_*``)."""

    At: np.ndarray  #: the dense rows' ``Aᵀ`` (N·m, p), contiguous
    #: column ``i``'s nonzeros in the sparse root rows: their rows (from 0, below the dense ones) and
    #: values, (N·m, w), zero-padded; ``w = 0`` for a diagonal ``R``
    root_index: np.ndarray
    root_value: np.ndarray
    norms: np.ndarray  #: the squared column norms of ``A`` (N·m,)
    d: np.ndarray  #: the diagonal weights (N·m,)
    Cw: np.ndarray  #: the square root of ``diag(Q, …, Q, P)`` on ``e_1..e_N``
    offset: np.ndarray  #: ``[x_qs, x_ref]`` to ``b`` (rows, 2n): the root rows' are zero

    @property
    def rows(self) -> int:
        """The rows of ``A`` (the residual's length): ``p``, plus ``N·m`` for a coupled ``R``."""
        return int(self.offset.shape[0])

    def matrix(self) -> np.ndarray:
        """``A`` as one dense (rows, N·m) matrix, for checks (the kernels never build it)."""
        L, p = self.At.shape
        A = np.zeros((self.rows, L))
        A[:p] = self.At.T
        for k in range(self.root_index.shape[1]):
            np.add.at(A, (p + self.root_index[:, k], np.arange(L)), self.root_value[:, k])
        return A


#: How far below λ_min(R) the diagonal weight of a coupled ``R`` sits, relatively, so that the rest
#: is definite and has a banded Cholesky root (1e-6: a bound weaker by that much, no more)
_DEFINITE_MARGIN = 1e-6


def coupled_root(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(d, C)`` with ``R = d I + CᵀC``, ``C`` upper triangular and as sparse as ``R``'s band.

    ``d`` is just below ``λ_min(R)`` (never negative), so the ``|u|`` weight stays as large as a
    uniform one can be while ``R − d I`` keeps a Cholesky factor: a tridiagonal ``R`` gives a
    two-band ``C``, where the eigen-root would be dense. A semidefinite rest (``R`` itself singular)
    takes the eigen-root.

    >>> R = 0.02 * (np.eye(4) + 0.1 * (np.eye(4, k=1) + np.eye(4, k=-1)))
    >>> d, C = coupled_root(R)
    >>> bool(np.allclose(d * np.eye(4) + C.T @ C, R)), int(np.count_nonzero(C))
    (True, 7)
    """
    lam = float(np.linalg.eigvalsh(R)[0])
    d = max(lam * (1.0 - _DEFINITE_MARGIN), 0.0)
    rest = (R + R.T) / 2 - d * np.eye(len(R))
    try:
        return d, scipy.linalg.cholesky(rest, lower=False)
    except np.linalg.LinAlgError:
        lam_r, vec = np.linalg.eigh(rest)
        return d, np.sqrt(np.clip(lam_r, 0, None))[:, None] * vec.T


def least_squares_form(model: HorizonModel) -> LeastSquaresForm:
    """The MPC cost as a least-squares term plus a diagonal one (the form :class:`BoxBranchAndBound`
    relaxes and :mod:`mpcq.learn.heads` searches).

    ``R = diag(d) + R'`` with ``d`` the diagonal of a diagonal ``R``, else just below ``λ_min(R)``;
    ``R' = CᵀC`` (:func:`coupled_root`) adds one sparse row per variable to ``A``, so a coupled ``R``
    costs the kernels the band of ``C`` per column, not ``N·m`` dense rows. The dense rows of
    ``A, b`` are the weighted prediction of the errors ``e_1..e_N``.

    >>> from mpcq.core.scenarios import overcomplete
    >>> from mpcq.solvers.kernels.local_search import least_squares_value
    >>> model = HorizonModel(overcomplete(32, seed=1, coupling=0.2), 2)
    >>> form = least_squares_form(model)
    >>> x, r, U = np.full(4, 0.3), np.full(4, 0.2), np.tile([1.0, 0.0, -1.0, 1.0], 16)
    >>> e0 = x - r
    >>> J = e0 @ model.scenario.Q @ e0 + least_squares_value(
    ...     form.At, form.root_index, form.root_value, form.offset, form.d, x, r, U)
    >>> bool(np.isclose(J, model.cost(x, r, U.reshape(2, 32)))), form.root_index.shape
    (True, (64, 2))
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
    At = np.ascontiguousarray(A.T)
    norms = np.einsum("ia,ia->i", At, At)
    L, p = At.shape
    if np.count_nonzero(sc.R - np.diag(np.diag(sc.R))) == 0:
        d = np.diag(sc.R).copy()
        root_index, root_value = np.zeros((L, 0), np.int64), np.zeros((L, 0))
        rows = p
    else:
        d0, C = coupled_root(sc.R)
        d = np.full(m, d0)
        # column c of C has its nonzeros in rows nz[c]; stage t's copy of C sits at rows t·m + nz[c]
        nz = [np.flatnonzero(C[:, c]) for c in range(m)]
        w = max(len(z) for z in nz)
        root_index, root_value = np.zeros((L, w), np.int64), np.zeros((L, w))
        for i in range(L):
            t, c = divmod(i, m)
            root_index[i, : len(nz[c])] = t * m + nz[c]
            root_value[i, : len(nz[c])] = C[nz[c], c]
        norms = norms + np.einsum("ik,ik->i", root_value, root_value)
        rows = p + L
    # free_error's e_1..e_N are Ad^j x_qs - Phi^j x_ref: linear in [x_qs, x_ref]
    offset = np.zeros((rows, 2 * n))
    offset[:p, :n] = Cw @ model.ad_powers[1:].reshape(N * n, n)
    offset[:p, n:] = -Cw @ model.phi_powers[1:].reshape(N * n, n)
    return LeastSquaresForm(At, root_index, root_value, norms, np.tile(d, N), Cw, offset)
