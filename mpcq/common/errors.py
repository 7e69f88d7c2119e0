"""Every error and warning mpcq raises, in one hierarchy.

* :class:`MpcqInputError`: the user's input is wrong (wrong shapes, NaN, a non-Hurwitz ``H``, a
  non-definite weight, a missing or mismatched file). The message is one line that says what is
  wrong and how to fix it; the command line prints it and exits with code 2.
* :class:`SolverError`: a solver broke its contract (e.g. it used a dropped channel, or a tail solve
  of a first-move cost did not reach optimality): a defect or a time limit too short, not bad input.
* :class:`MpcqWarning` and its kinds: something the caller should know that does not stop the work.

Library messages speak of *arguments*, written in backticks (```steps` must be >= 1``,
```resume=True```); the command line translates each argument it has a flag for into that flag
(``--steps``, ``--resume``; :func:`mpcq.cli.common.cli_message`), so neither layer names the
other's spelling.

Examples
--------
>>> err = MpcqInputError("`steps` must be a positive integer, got 0")
>>> isinstance(err, ValueError), str(err)
(True, '`steps` must be a positive integer, got 0')
"""

from __future__ import annotations

__all__ = [
    "AlphabetTooLargeError",
    "MpcqError",
    "MpcqInputError",
    "MpcqWarning",
    "NonSimilarTransferWarning",
    "OutOfSupportWarning",
    "SolverError",
]


class MpcqError(Exception):
    """The base of every error mpcq raises on purpose."""


class MpcqInputError(MpcqError, ValueError):
    """Bad input: wrong shapes, NaN, a non-Hurwitz ``H``, a non-definite weight, a bad file.

    The message is one line that says what is wrong and how to fix it.
    """


class AlphabetTooLargeError(MpcqInputError):
    """The alphabet (or the set of direction sequences) is too large to enumerate."""


class SolverError(MpcqError, RuntimeError):
    """A solver broke its contract (a dropped channel used, a tail solve left unproven)."""


class MpcqWarning(UserWarning):
    """The base of mpcq's warnings."""


class OutOfSupportWarning(MpcqWarning):
    """A learned policy decided on a state outside the support of its training inputs."""


class NonSimilarTransferWarning(MpcqWarning):
    """A policy was transferred to a system that is not a similarity of its own (``H_o ≠ O H O⁻¹``):
    the mapped policy is only a heuristic."""
