"""``exact``: the registered default, which picks the exact solver that suits the scenario.

The alphabet branch and bound (or its lattice dynamic program) where the direction alphabet is
small, sphere decoding up to :data:`BOX_CHANNELS` channels and the box-relaxation branch and bound
beyond, and the general class's branch and bound for every scenario outside the paper's shape.
"""

from __future__ import annotations

from mpcq.core.alphabet import MAX_ENUMERATED_CHANNELS
from mpcq.core.horizon import HorizonModel
from mpcq.solvers.base import Solver
from mpcq.solvers.bnb import AlphabetBranchAndBound
from mpcq.solvers.box import BoxBranchAndBound
from mpcq.solvers.general import GeneralBranchAndBound
from mpcq.solvers.sphere import SphereDecoding

__all__ = ["BOX_CHANNELS", "MAX_ALPHABET", "exact_solver"]


#: ``exact`` switches to sphere decoding beyond this many directions per step.
MAX_ALPHABET = 81

#: ... and from sphere decoding to ``box-bnb`` beyond this many channels.
BOX_CHANNELS = 16


def exact_solver(model: HorizonModel, *, lattice: bool = True) -> Solver:
    """The default exact solver: the alphabet search when the alphabet is small, else sphere decoding
    up to ``BOX_CHANNELS`` channels and the box/L1-relaxation branch and bound beyond.

    The alphabet search returns the canonical (lexicographically smallest) optimal sequence (by the
    lattice dynamic program when ``Ad = I`` and the alphabet is a lattice, as for ``paper``); sphere
    decoding and ``box-bnb`` return an optimal sequence. Sphere decoding's unconstrained bound
    collapses when ``m ≫ n`` (measured: ``overcomplete-m32``, N = 3, p95 2.3 s against 1.9 ms for
    ``box-bnb``) but it is the faster of the two on ``ternary16`` (0.12 ms against 0.19 ms median).
    ``lattice=False`` keeps the alphabet search from using the lattice dynamic program (a baseline,
    or to exercise the search).
    """
    sc = model.scenario
    if not sc.standard:
        return GeneralBranchAndBound(model)
    if sc.m <= MAX_ENUMERATED_CHANNELS and (
        len(sc.alphabet()) <= MAX_ALPHABET or (sc.singular_R and not model.hessian_definite)
    ):
        return AlphabetBranchAndBound(model, lattice=lattice)

    return SphereDecoding(model) if sc.m <= BOX_CHANNELS else BoxBranchAndBound(model)
