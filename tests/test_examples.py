"""Every script in ``examples/`` runs to completion at a small size, and ``examples/README.md`` lists it.

The scripts are found by a glob, so a new example is tested without editing this file. Each runs in a
fresh process from an empty working directory (what it writes stays in the test's temporary
folder), with ``MPCQ_EXAMPLE_SMALL=1`` set: a script whose default run is long reads it to shrink
itself (fewer steps, episodes or samples).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCRIPTS = sorted(EXAMPLES.glob("*.py"))
TIMEOUT_S = 60


def test_there_are_examples():
    assert SCRIPTS, f"no examples in {EXAMPLES}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_example_runs(script: Path, tmp_path: Path):
    env = {**os.environ, "MPCQ_EXAMPLE_SMALL": "1", "MPLBACKEND": "Agg"}
    try:
        run = subprocess.run(
            [sys.executable, str(script)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{script.name} did not finish within {TIMEOUT_S} s (MPCQ_EXAMPLE_SMALL=1 is set)")
    assert run.returncode == 0, f"{script.name} exited with {run.returncode}:\n{run.stderr[-4000:]}"
    assert run.stdout.strip(), f"{script.name} printed nothing"


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_example_is_listed_in_the_readme(script: Path):
    assert f"`{script.name}`" in (EXAMPLES / "README.md").read_text(), (
        f"examples/README.md does not list {script.name}"
    )
