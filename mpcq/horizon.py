"""The receding-horizon problem of eq. 6 in the forms the solvers need.

For a scenario and a horizon ``N`` the MPC cost of a pattern sequence ``U = (u_0 … u_{N-1})`` is

    J(U) = Σ_{j<N} e_jᵀ Q e_j + u_jᵀ R u_j + e_Nᵀ P e_N,      e_j = ξ_j − ρ_j,

with ``ξ_{j+1} = Ad ξ_j + Bd u_j`` and ``ρ_{j+1} = Φ ρ_j``. Writing the error recursion directly,

    e_{j+1} = Ad e_j + w_j + Bd u_j,      w_j = (Ad − Φ) Φ^j ρ      (the drift; zero when Ad = Φ),

gives the *condensed* quadratic ``J = UᵀGU + 2fᵀU + c`` used by the MIQP/MILP/QP solvers, and the
stage-wise form used by the alphabet searches. ``j = 0``'s state term is a constant, kept in ``c``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mpcq.errors import MpcqInputError
from mpcq.scenario import Scenario

#: The largest MPC cost ``J`` the solvers are handed: far below the float maximum (~1.8e308), so the
#: sums, bounds and tie tolerances they form on the way stay finite. See ``HorizonModel.state_limit``.
COST_LIMIT = 1e300


def tie_tolerance(best_cost: float) -> float:
    """Two costs within this of ``J*`` are equally optimal (DESIGN.md §1)."""
    return 1e-9 * (1.0 + abs(best_cost))


@dataclass(frozen=True, eq=False)
class HorizonModel:
    """Prediction matrices of one scenario over a horizon of ``N`` steps."""

    scenario: Scenario
    N: int

    def __post_init__(self) -> None:
        if not isinstance(self.N, (int, np.integer)) or isinstance(self.N, bool) or self.N < 1:
            raise MpcqInputError(f"the horizon must be an integer >= 1, got {self.N!r}")

    @property
    def n(self) -> int:
        return self.scenario.n

    @property
    def m(self) -> int:
        return self.scenario.m

    # ------------------------------------------------------------------ stage-wise form
    @cached_property
    def phi_powers(self) -> np.ndarray:
        """``Φ^j`` for ``j = 0..N`` as an array (N+1, n, n)."""
        out = [np.eye(self.n)]
        for _ in range(self.N):
            out.append(self.scenario.Phi @ out[-1])
        return np.array(out)

    @cached_property
    def ad_powers(self) -> np.ndarray:
        """``Ad^j`` for ``j = 0..N`` as an array (N+1, n, n)."""
        out = [np.eye(self.n)]
        for _ in range(self.N):
            out.append(self.scenario.Ad @ out[-1])
        return np.array(out)

    @cached_property
    def drift_map(self) -> np.ndarray:
        """``(Ad − Φ) Φ^j`` for ``j < N``: ``w_j = drift_map[j] @ ρ``. Shape (N, n, n)."""
        diff = self.scenario.Ad - self.scenario.Phi
        return np.einsum("ab,jbc->jac", diff, self.phi_powers[: self.N])

    def drift(self, x_ref: np.ndarray) -> np.ndarray:
        """The drifts ``w_j`` (N, n) for a reference state ``x_ref``."""
        return self.drift_map @ x_ref

    @cached_property
    def weights(self) -> np.ndarray:
        """State weights ``Q, …, Q, P`` for ``j = 0..N`` as (N+1, n, n)."""
        sc = self.scenario
        return np.array([sc.Q] * self.N + [sc.P])

    @cached_property
    def state_limit(self) -> float:
        """The largest ``|x|_∞`` of ``x_qs`` and ``x_ref`` that is safe: ``J`` stays below ``COST_LIMIT``.

        With ``|x_qs|_∞, |x_ref|_∞ ≤ s`` the input-free error ``z_j = Ad^j ξ − Φ^j ρ`` has
        ``‖z_j‖₂ ≤ √n s (‖Ad^j‖₂ + ‖Φ^j‖₂)``, so ``J(0) = Σ_j z_jᵀ W_j z_j ≤ κ s²`` with
        ``κ = n Σ_j ‖W_j‖₂ (‖Ad^j‖₂ + ‖Φ^j‖₂)²``. The optimum is at most ``J(0)``, and the sums and
        bounds the solvers form on the way are of the same order, so below the limit
        ``sqrt(COST_LIMIT / κ)`` (about 1e149 for the paper's scenario) they keep a factor of 1e8
        from overflowing; :class:`mpcq.MPC` refuses states beyond it.
        """
        with np.errstate(over="ignore", invalid="ignore"):
            stacks = (self.weights, self.ad_powers, self.phi_powers)
            weight, ad, phi = (np.linalg.norm(stack, 2, axis=(1, 2)) for stack in stacks)
            kappa = self.n * float(np.sum(weight * (ad + phi) ** 2))
            if not kappa > 0:  # zero weights: J is 0 for every state
                return float("inf") if kappa == 0 else 0.0
            return float(np.sqrt(COST_LIMIT / kappa))

    # ------------------------------------------------------------------ exact cost
    def cost(self, x_qs: np.ndarray, x_ref: np.ndarray, U: np.ndarray) -> np.ndarray | float:
        """``J`` of pattern sequence(s) ``U`` ((N, m) or (B, N, m)) by rolling the systems out."""
        sc = self.scenario
        U = np.asarray(U, dtype=float)
        single = U.ndim == 2
        U = U.reshape(-1, self.N, self.m)
        xi = np.broadcast_to(np.asarray(x_qs, float), (len(U), self.n)).copy()
        rho = np.asarray(x_ref, float).copy()
        total = np.zeros(len(U))
        for j in range(self.N):
            err = xi - rho
            total += np.einsum("bi,ij,bj->b", err, sc.Q, err)
            total += np.einsum("bi,ij,bj->b", U[:, j], sc.R, U[:, j])
            xi = xi @ sc.Ad.T + U[:, j] @ sc.Bd.T
            rho = sc.Phi @ rho
        err = xi - rho
        total += np.einsum("bi,ij,bj->b", err, sc.P, err)
        return float(total[0]) if single else total

    # ------------------------------------------------------------------ condensed form
    @cached_property
    def gamma(self) -> np.ndarray:
        """``Γ`` with ``e = z + Γ U`` stacked over ``j = 0..N``: shape ((N+1)n, Nm)."""
        n, m, N = self.n, self.m, self.N
        out = np.zeros(((N + 1) * n, N * m))
        for j in range(1, N + 1):
            for i in range(j):
                out[j * n : (j + 1) * n, i * m : (i + 1) * m] = self.ad_powers[j - 1 - i] @ self.scenario.Bd
        return out

    @cached_property
    def stacked_weight(self) -> np.ndarray:
        """Block-diagonal ``W = diag(Q, …, Q, P)``."""
        n, N = self.n, self.N
        out = np.zeros(((N + 1) * n, (N + 1) * n))
        for j in range(N + 1):
            out[j * n : (j + 1) * n, j * n : (j + 1) * n] = self.weights[j]
        return out

    @cached_property
    def hessian(self) -> np.ndarray:
        """``G = ΓᵀWΓ + I_N ⊗ R`` (symmetric positive definite since R is)."""
        g = self.gamma.T @ self.stacked_weight @ self.gamma
        g += np.kron(np.eye(self.N), self.scenario.R)
        return (g + g.T) / 2

    def free_error(self, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """``z_j = Ad^j ξ − Φ^j ρ`` stacked for ``j = 0..N`` (the error with no input)."""
        return (self.ad_powers @ x_qs - self.phi_powers @ x_ref).ravel()

    def linear_term(self, x_qs: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, float]:
        """``(f, c)`` with ``J(U) = UᵀGU + 2fᵀU + c`` for the flattened ``U`` (length N·m)."""
        z = self.free_error(x_qs, x_ref)
        wz = self.stacked_weight @ z
        return self.gamma.T @ wz, float(z @ wz)

    # ------------------------------------------------------------------ admissible tail bound
    @cached_property
    def riccati(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(S, T, K)`` of the unconstrained cost-to-go, for ``j = 0..N`` (S) and ``j < N`` (T, K).

        With ``u ∈ R^m`` instead of ternary, the optimal tail cost from error ``e`` at step ``j`` is
        ``V_j(e) = eᵀS_j e + 2 s_jᵀ e + c_j``: ``S_N = P``, ``T = S − S Bd M⁻¹ Bdᵀ S`` with
        ``M = R + BdᵀSBd``, ``S_j = Q + AdᵀT_{j+1}Ad``. ``K_{j} = I − S_{j+1} Bd M⁻¹ Bdᵀ`` carries the
        affine part. Since the ternary set lies in R^m, ``V_j`` is a lower bound of the true tail.
        """
        sc = self.scenario
        N, n = self.N, self.n
        S = np.zeros((N + 1, n, n))
        T = np.zeros((N, n, n))
        K = np.zeros((N, n, n))
        S[N] = sc.P
        for j in range(N - 1, -1, -1):
            s_next = S[j + 1]
            M = sc.R + sc.Bd.T @ s_next @ sc.Bd
            L = sc.Bd @ np.linalg.pinv(M, hermitian=True) @ sc.Bd.T  # pinv: R may be singular
            T[j] = s_next - s_next @ L @ s_next
            T[j] = (T[j] + T[j].T) / 2
            K[j] = np.eye(n) - s_next @ L
            S[j] = sc.Q + sc.Ad.T @ T[j] @ sc.Ad
            S[j] = (S[j] + S[j].T) / 2
        return S, T, K

    def tail_bound(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(S, s, c)`` of the lower bound ``V_j(e)`` for the drifts ``w`` (N, n) of one solve."""
        S, T, K = self.riccati
        sc = self.scenario
        N, n = self.N, self.n
        s = np.zeros((N + 1, n))
        c = np.zeros(N + 1)
        Bd = sc.Bd
        for j in range(N - 1, -1, -1):
            s_next = s[j + 1]
            M = sc.R + Bd.T @ S[j + 1] @ Bd
            t = K[j] @ s_next
            c_prime = c[j + 1] - s_next @ Bd @ np.linalg.pinv(M, hermitian=True) @ (Bd.T @ s_next)
            s[j] = sc.Ad.T @ (T[j] @ w[j] + t)
            c[j] = w[j] @ T[j] @ w[j] + 2 * w[j] @ t + c_prime
        return S, s, c
