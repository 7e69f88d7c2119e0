"""Layer ``common`` (docs/design.md §4): what every layer shares and nothing of control: one
hierarchy of errors and warnings (:mod:`~mpcq.common.errors`), atomic file output and JSON reports
(:mod:`~mpcq.common.io`), input checks (:mod:`~mpcq.common.checks`), headless figures
(:mod:`~mpcq.common.plots`) and the package version (:mod:`~mpcq.common.version`)."""

from mpcq.common.errors import (
    AlphabetTooLargeError,
    MpcqError,
    MpcqInputError,
    MpcqWarning,
    NonSimilarTransferWarning,
    OutOfSupportWarning,
    SolverError,
)
from mpcq.common.version import __version__

__all__ = [
    "AlphabetTooLargeError",
    "MpcqError",
    "MpcqInputError",
    "MpcqWarning",
    "NonSimilarTransferWarning",
    "OutOfSupportWarning",
    "SolverError",
    "__version__",
]
