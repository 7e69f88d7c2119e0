"""The documentation site: ``mkdocs build --strict`` passes, and the generated parts are complete.

A broken link, a missing cross-reference, an unparseable numpydoc section or a recorded result that
is gone fails the strict build, so this test is what makes a stale page fail CI.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings_handlers") is None,
    reason="the docs extra is not installed (pip install -e '.[docs]'): mkdocs, mkdocstrings[python]",
)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    run = subprocess.run(
        # no --quiet: it silences the warnings that --strict counts, and a broken page would pass
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, f"mkdocs build --strict failed:\n{run.stdout[-4000:]}\n{run.stderr[-4000:]}"
    return out


def _command_paths(group, prefix: str) -> list[str]:
    paths = []
    for name, command in group.commands.items():
        if command.hidden:
            continue
        paths.append(f"{prefix} {name}")
        if hasattr(command, "commands"):
            paths += _command_paths(command, f"{prefix} {name}")
    return paths


def _public_modules() -> list[str]:
    """``mpcq.X`` for every public module of the package and its subpackages (the CLI excepted)."""
    package = ROOT / "mpcq"
    names = []
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or "cli" in parts:
            continue
        names.append(".".join(parts))
    return names


def test_every_public_module_has_an_api_page():
    documented = {
        line.split(":::", 1)[1].strip()
        for page in (ROOT / "docs" / "api").glob("*.md")
        for line in page.read_text().splitlines()
        if line.startswith(":::")
    }
    nav = (ROOT / "mkdocs.yml").read_text()
    for module in _public_modules():
        assert module in documented, (
            f"{module} has no API page: add docs/api/<page>.md with '::: {module}' (and the page to the nav "
            "in mkdocs.yml)"
        )
    for page in (ROOT / "docs" / "api").glob("*.md"):
        assert f"api/{page.name}" in nav, f"docs/api/{page.name} is not in the nav of mkdocs.yml"


def test_strict_build_writes_every_page(site):
    for page in ["index.html", "getting-started/index.html", "concepts/index.html", "cli/index.html"]:
        assert (site / page).is_file(), page
    assert (site / "api" / "loop" / "index.html").is_file()


def test_cli_reference_lists_every_command_and_option(site):
    import typer

    from mpcq.cli import app

    html = (site / "cli" / "index.html").read_text()
    root = typer.main.get_command(app)
    paths = _command_paths(root, "mpcq")
    assert len(paths) >= 15  # today's commands and groups; new ones must appear too
    for path in paths:
        assert f"<code>{path}</code>" in html, f"{path} is missing from the CLI reference"
    # options come from the app too, with their help text
    assert "--time-limit" in html and "Seconds per MPC solve" in html


def test_api_reference_documents_the_public_surface(site):
    html = (site / "api" / "loop" / "index.html").read_text()
    for anchor in ["mpcq.loop.mpc.MPC", "mpcq.loop.mpc.MPC.solve", "mpcq.loop.mpc.MPC.solve_batch"]:
        assert f'id="{anchor}"' in html, anchor
    # Sphinx roles in docstrings became links, not literal ":meth:" text
    assert ":meth:" not in html and ":class:" not in html
    assert 'href="../common/#mpcq.common.errors.MpcqInputError"' in html


def test_recorded_results_are_published_unchanged(site):
    results = ROOT / "benchmarks" / "results"
    figures = sorted(results.rglob("*.png"))
    assert figures
    for figure in figures:
        published = site / "recorded" / figure.relative_to(results)
        assert published.read_bytes() == figure.read_bytes(), figure
    assert (site / "recorded" / "bench" / "bench" / "index.html").is_file()
