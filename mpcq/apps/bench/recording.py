"""What a recorded benchmark under ``benchmarks/`` writes: one report's provenance, then its JSON,
its Markdown (atomically, never half-written) and its figure, so that every script records the same
way and only measures and renders for itself."""

from __future__ import annotations

import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mpcq.apps.bench.runner import machine
from mpcq.common.io import atomic_path, write_json
from mpcq.common.version import __version__

__all__ = ["now", "provenance", "publish"]


def now() -> str:
    """The UTC time to the second, as reports record it."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def provenance(schema: str, script: str) -> dict[str, Any]:
    """The keys every recorded report starts with: its ``schema`` tag, the ``command`` that made it
    (``python benchmarks/<script>`` and this process's arguments), when (``created``), on what
    (``machine``) and with which ``package_version``."""
    return {
        "schema": schema,
        "command": " ".join([f"python benchmarks/{script}", *sys.argv[1:]]),
        "created": now(),
        "machine": machine(),
        "package_version": __version__,
    }


def publish(
    report: dict,
    out: Path,
    stem: str,
    render: Callable[[dict], str],
    figure: Callable[[dict, Path], None] | None = None,
    *,
    record: bool = True,
    json: bool = True,
) -> str:
    """Print ``render(report)``; with ``record``, write it to ``out/<stem>.md`` (and, with ``json``,
    the report to ``out/<stem>.json`` first) and draw ``figure`` to ``out/<stem>.png``. Returns the
    text. ``json=False`` redraws a report read back from its JSON; ``record=False`` is a smoke run."""
    text = render(report)
    if record:
        out.mkdir(parents=True, exist_ok=True)
        if json:
            write_json(out / f"{stem}.json", report)
        with atomic_path(out / f"{stem}.md") as tmp:
            tmp.write_text(text)
        if figure is not None:
            figure(report, out / f"{stem}.png")
    print(text)
    return text
