"""The compiled inner loops of the solvers (numba, cached on disk after their first compile).

One module per algorithm family, each working on plain arrays so one compiled function serves every
scenario: :mod:`~mpcq.solvers.kernels.alphabet` (the alphabet branch and bound and the lattice
dynamic program), :mod:`~mpcq.solvers.kernels.general` (the general class's two-pass branch and
bound), :mod:`~mpcq.solvers.kernels.lq` (the affine part of the LQ cost-to-go both use),
:mod:`~mpcq.solvers.kernels.sphere` (sphere decoding and the box-relaxation branch and bound) and
:mod:`~mpcq.solvers.kernels.local_search` (the single-variable level search on the least-squares
form, shared by ``box-bnb``'s polish and the per-channel policies' decoder).
"""
