"""Many channels: ``ternary16`` and the ``overcomplete-m32/64/128`` family (docs/design.md §5), whose
patterns are too many for an alphabet."""

from __future__ import annotations

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario

__all__ = ["overcomplete", "ternary16"]


def ternary16(seed: int = 0) -> Scenario:
    """n = 3 states, m = 16 channels with a seeded random ternary ``B``: 3^16 patterns, too many for
    an alphabet (the large-channel benchmark of the exact solvers)."""
    rng = np.random.default_rng(seed)
    B = rng.integers(-1, 2, size=(3, 16)).astype(float)
    H = np.array([[-1.0, 0.5, 0.0], [-0.5, -1.0, 0.2], [0.0, -0.2, -1.5]])
    return Scenario.from_matrices(
        name="ternary16",
        A=np.zeros((3, 3)),
        B=B,
        h=0.05,
        H=H,
        P=5 * np.eye(3),
        Q=5 * np.eye(3),
        R=0.05 * np.eye(16),
    )


def overcomplete(m: int, seed: int = 0, coupling: float = 0.0) -> Scenario:
    """n = 4 states, ``m`` channels (docs/design.md §5): the large-channel family ``overcomplete-m32/64/128``.

    ``B`` is a seeded standard Gaussian (4, m) matrix scaled by ``1/sqrt(m/4)``, so the reach of all
    channels together (``‖B u‖`` for ``u ∈ {-1,1}^m``, about 2 per axis) is the same for every ``m``
    and only the resolution grows with ``m``: no two channels are parallel, so ``3^m`` patterns give
    ``3^m`` distinct directions and no alphabet can be enumerated. ``A`` is block-diagonal with an
    undamped oscillator (eigenvalues ``±i``) and a lightly damped one (``−0.2 ± 0.5i``): a marginally
    stable plant that rings and drifts when left alone (``A ≠ 0``, so ``Ad ≠ I`` and the
    quantised system has dynamics of its own). ``H`` damps both modes (the paper's critically
    damped ``[[0,1],[-1,-2]]`` and ``−1 ± 0.5i``): the emulation has to remove energy the plant
    keeps. ``h = 0.05``, ``P = Q = 5·I`` as in ``paper``, ``R = 0.02·I``.

    ``seed`` draws another member of the family; ``coupling`` ``ρ ∈ [0, 0.5)`` couples neighbouring
    channels' effort, ``R = 0.02·(I + ρ (S + Sᵀ))`` with ``S`` the shift (channel ``i`` and ``i+1``),
    positive definite for every ``m`` (``λ_min ≥ 0.02 (1 − 2ρ)``). The built-ins are ``seed = 0``,
    ``ρ = 0``; other members are named ``overcomplete-m<m>-seed<seed>-coupled<ρ>``.

    >>> sc = overcomplete(32)
    >>> sc.n, sc.m, float(sc.R[0, 0])
    (4, 32, 0.02)
    >>> coupled = overcomplete(8, seed=3, coupling=0.3)
    >>> coupled.name, float(coupled.R[0, 1]), float(coupled.R[0, 2])
    ('overcomplete-m8-seed3-coupled0.3', 0.006, 0.0)
    """
    if not isinstance(m, (int, np.integer)) or m < 1:
        raise MpcqInputError(f"overcomplete: the channel count must be a positive integer, got {m!r}")
    if not 0.0 <= coupling < 0.5:
        raise MpcqInputError(
            f"overcomplete: the coupling must lie in [0, 0.5) (R stays definite), got {coupling!r}"
        )
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((4, m)) / np.sqrt(m / 4)
    A = np.zeros((4, 4))
    A[:2, :2] = [[0.0, 1.0], [-1.0, 0.0]]
    A[2:, 2:] = [[-0.2, 0.5], [-0.5, -0.2]]
    H = np.zeros((4, 4))
    H[:2, :2] = [[0.0, 1.0], [-1.0, -2.0]]
    H[2:, 2:] = [[-1.0, 0.5], [-0.5, -1.0]]
    shift = np.eye(m, k=1)
    name = (
        f"overcomplete-m{m}"
        if seed == 0 and coupling == 0
        else f"overcomplete-m{m}-seed{seed}-coupled{coupling:g}"
    )
    return Scenario.from_matrices(
        name=name,
        A=A,
        B=B,
        h=0.05,
        H=H,
        P=5 * np.eye(4),
        Q=5 * np.eye(4),
        R=0.02 * (np.eye(m) + coupling * (shift + shift.T)),
    )
