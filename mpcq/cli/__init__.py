"""The ``mpcq`` command line (Typer): one thin module per command group over the library.

Bad input ends with exit code 2 and one line on stderr (:func:`main`).
"""

from __future__ import annotations

import sys

import typer

from mpcq.cli import bench, codegen, control, data, export, learn, scenario, transfer
from mpcq.cli.common import cli_message
from mpcq.common.errors import MpcqInputError

__all__ = ["app", "main"]

app = typer.Typer(
    help="Model predictive control of neuromimetic quantised systems.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
app.add_typer(scenario.app, name="scenario")
control.register(app)
data.register(app)
learn.register(app)
transfer.register(app)
bench.register(app)
export.register(app)
codegen.register(app)


def option_names() -> dict[str, str]:
    """Every command's parameters: their names (the library's argument names) -> their ``--option``
    (what :func:`~mpcq.cli.common.cli_message` translates to); a flag spelled like a library
    argument (``--x-qs`` for ``x_qs``) is found by its spelling too."""
    names: dict[str, str] = {}
    stack = [typer.main.get_command(app)]
    while stack:
        command = stack.pop()
        for param in command.params:
            long = [opt for opt in param.opts if opt.startswith("--")]
            for opt in long:
                names.setdefault(opt[2:].replace("-", "_"), opt)
            if long and param.name:
                names.setdefault(param.name, long[0])
        stack += list(getattr(command, "commands", {}).values())
    return names


def main() -> None:
    """Console entry point: input errors become one line on stderr and exit code 2."""
    # usage errors (unknown option, bad type) are click's: it prints them and exits with 2 itself
    try:
        app()
    except MpcqInputError as err:
        print(f"mpcq: error: {cli_message(err, option_names())}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("mpcq: interrupted", file=sys.stderr)
        sys.exit(130)
