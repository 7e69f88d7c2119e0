"""Safe file output: write to a temporary name beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mpcq.common.errors import MpcqInputError

__all__ = [
    "atomic_path",
    "check_schema",
    "command_line",
    "native_output_silenced",
    "read_report",
    "write_json",
]


def command_line() -> str:
    """The command that is running, for provenance."""
    return " ".join(["mpcq", *sys.argv[1:]]) if sys.argv else "mpcq"


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path; on success it replaces ``target`` in one rename, else it is removed.

    A reader therefore sees the old file or the complete new one, never a half-written file.
    """
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise MpcqInputError(f"cannot create the folder {target.parent}: {err.strerror}") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; the result should look like any file
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def native_output_silenced() -> Iterator[None]:
    """Silence what compiled solvers print straight to file descriptor 1 (e.g. HiGHS's banner)."""
    try:
        saved = os.dup(1)
    except OSError:  # no usable stdout: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    sys.stdout.flush()
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def write_json(path: str | Path, data: dict) -> Path:
    """Write ``data`` as indented JSON, atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
    return Path(path)


def check_schema(data: Any, schema: str, what: str) -> None:
    """Refuse (one line) a JSON report whose ``schema`` tag is not ``schema`` (e.g. ``mpcq-bench/2``)."""
    found = data.get("schema") if isinstance(data, dict) else None
    if found != schema:
        raise MpcqInputError(
            f"this {what} has schema {found!r}, this mpcq reads {schema!r}; "
            "regenerate it with the command that wrote it"
        )


def read_report(path: str | Path, schema: str, what: str = "report") -> dict:
    """A JSON report from ``path``, checked to carry ``schema``; one clear line if it cannot be read."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise MpcqInputError(f"no {what} at {path}") from None
    except (OSError, ValueError) as err:
        raise MpcqInputError(f"{path} is not a readable JSON {what} ({err})") from None
    try:
        check_schema(data, schema, what)
    except MpcqInputError as err:
        raise MpcqInputError(f"{path}: {err}") from None
    return data
