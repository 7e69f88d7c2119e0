"""Calling a compiled kernel without numba's type dispatch (docs/design.md §4).

A numba dispatcher looks at the type of every argument on every call before it picks the machine
code: a fraction of a microsecond per array, which is most of a call on a small problem (an
observer update, one decision of a small network). A kernel compiled for one fixed signature can
instead be called through that signature's *entry point*, which only unboxes its arguments. The
entry point does not check them: a float array where an int one is expected, or a 2-D array where a
1-D one is, is read as the wrong memory. Its callers guarantee the exact types (dtype, dimensions,
layout) before every call.

numba itself is imported by :func:`compile_entry`, on the first kernel compiled through it, so
that a plain ``import mpcq`` (whose input checks use one) stays free of it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["compile_entry", "entry_point"]


def entry_point(compiled: Any) -> Callable[..., Any]:
    """The entry point of ``compiled``, a numba dispatcher compiled for one signature (the
    dispatcher itself where this numba has none)."""
    overload = compiled.overloads.get(compiled.signatures[0])
    return getattr(overload, "entry_point", compiled)


def compile_entry(function: Callable[..., Any], signature: str) -> Callable[..., Any]:
    """``function`` compiled for ``signature`` (cached on disk), as its :func:`entry_point`."""
    from numba import njit  # a heavy dependency, loaded on the first kernel compiled here

    return entry_point(njit(signature, cache=True)(function))
