"""MkDocs hooks (``hooks:`` in mkdocs.yml): the pages that are generated rather than written.

* ``cli.md``: every command of ``mpcq.cli.app`` with its usage, help and options, rendered from the
  Typer app at build time, so a new command or option appears without editing the docs (the file
  lives in memory only; nothing is written into ``docs/``).
* ``recorded/``: ``benchmarks/results/`` mirrored file by file (figures, Markdown reports, JSON), so
  pages embed the recorded figures from where the benchmarks write them and a clean clone builds
  without a copy step.
"""

from __future__ import annotations

import html
from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files, InclusionLevel

__all__ = ["RECORDED", "on_files", "render_cli_reference"]

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
#: where benchmarks/results/ appears in the site
RECORDED = "recorded"
_MIRRORED = {".png", ".md", ".json"}


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add the generated CLI reference and the mirrored recorded results to the site's files."""
    files.append(File.generated(config, "cli.md", content=render_cli_reference()))
    for path in sorted(RESULTS.rglob("*")):
        if path.is_file() and path.suffix in _MIRRORED:
            uri = f"{RECORDED}/{path.relative_to(RESULTS).as_posix()}"
            # a report the nav does not list yet is still published (and linkable), not a warning:
            # a new benchmark must not break the docs build
            files.append(
                File.generated(config, uri, abs_src_path=str(path), inclusion=InclusionLevel.NOT_IN_NAV)
            )
    return files


def render_cli_reference(app=None) -> str:
    """The Markdown of the CLI reference: one section per command, groups' subcommands nested.

    Parameters
    ----------
    app : typer.Typer, optional
        The application to document; ``mpcq.cli.app`` by default.

    Returns
    -------
    str
        A Markdown page.
    """
    import typer

    if app is None:
        from mpcq.cli import app
    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="mpcq")
    lines = [
        "# CLI reference",
        "",
        "Generated from the Typer application `mpcq.cli.app` when the site is built; the same text",
        "as `mpcq COMMAND --help` (every command takes `--help`). Bad input exits with code 2 and one",
        "line on stderr.",
        "",
        f"{_text(root.help)}",
        "",
        "| command | what it does |",
        "|---|---|",
    ]
    for path, command in _walk(root, "mpcq"):
        # the heading `mpcq transfer map` gets the anchor mpcq-transfer-map
        lines.append(f"| [`{path}`](#{path.replace(' ', '-')}) | {_cell(_summary(command.help))} |")
    lines.append("")
    for name, command in _commands(root):
        lines += _render(command, typer.Context(command, info_name=name, parent=ctx), level=2)
    return "\n".join(lines) + "\n"


def _commands(group):
    """Visible subcommands of ``group`` in the order the app lists them in ``--help``."""
    return [(name, cmd) for name, cmd in group.commands.items() if not cmd.hidden]


def _walk(group, prefix: str):
    """``(command path, command)`` for every visible command and group below ``group``, depth first."""
    for name, command in _commands(group):
        yield f"{prefix} {name}", command
        if hasattr(command, "commands"):
            yield from _walk(command, f"{prefix} {name}")


def _summary(help_: str | None) -> str:
    """The first paragraph of a command's help: the line ``mpcq --help`` shows."""
    return _escape(_text(help_).split("\n\n", 1)[0])


def _render(command, ctx, level: int) -> list[str]:
    import typer

    path = ctx.command_path
    out = [f"{'#' * level} `{path}`", "", _text(command.help), ""]
    out += ["```text", command.get_usage(ctx), "```", ""]
    # --help is on every command (said once at the top of the page)
    params = [p for p in command.get_params(ctx) if p.name != "help"]
    rows = [record for p in params if (record := p.get_help_record(ctx)) is not None]
    if rows:
        out += ["| parameter | description |", "|---|---|"]
        out += [f"| `{_cell(flags)}` | {_cell(_escape(help_))} |" for flags, help_ in rows]
        out.append("")
    if hasattr(command, "commands"):
        for name, sub in _commands(command):
            out += _render(sub, typer.Context(sub, info_name=name, parent=ctx), level + 1)
    return out


def _text(help_: str | None) -> str:
    # help text is Typer's docstring: paragraphs separated by blank lines, as in Markdown
    return (help_ or "").strip()


def _escape(text: str) -> str:
    # help mentions placeholders such as <scenario>: escape them outside code spans, where
    # Markdown would read them as HTML tags, and leave code spans as they are
    parts = text.split("`")
    return "`".join(part if i % 2 else html.escape(part, quote=False) for i, part in enumerate(parts))


def _cell(text: str) -> str:
    # one table row per parameter: a newline or a bare | would split the row
    return " ".join(text.split()).replace("|", "\\|")
