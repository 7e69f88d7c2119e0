"""Errors that mean "the user's input is wrong" (the CLI turns them into exit code 2)."""

from __future__ import annotations


class MpcqInputError(ValueError):
    """Bad input: wrong shapes, NaN, a non-Hurwitz ``H``, a non-definite weight, a bad file.

    The message is one line that says what is wrong and how to fix it.
    """


class AlphabetTooLargeError(MpcqInputError):
    """The alphabet (or the set of direction sequences) is too large to enumerate."""
