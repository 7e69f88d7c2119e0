"""What every command shares: the console, option types, parsers, progress bars, Markdown output."""

from __future__ import annotations

import re
import sys
import warnings
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from mpcq.apps.paths import DEFAULT_TIME_LIMIT_S
from mpcq.common.errors import MpcqInputError

__all__ = [
    "DEFAULT_TIME_LIMIT",
    "cli_message",
    "count_progress",
    "note",
    "parse_ints",
    "parse_matrix",
    "parse_vector",
    "print_markdown",
    "progress",
    "time_limit_or_none",
    "warn",
    "warnings_to_console",
]

console = Console()

ScenarioOpt = Annotated[
    str,
    typer.Option(
        "--scenario", "-s", help="Built-in scenario name (paper, paper-rotated, ...) or a TOML file."
    ),
]
HorizonOpt = Annotated[int, typer.Option("--horizon", "-N", help="Prediction horizon N >= 1.")]
SolverOpt = Annotated[
    str, typer.Option("--solver", help="exact, enumerate, scip, highs, osqp-bnb, gurobi or daqp.")
]
TimeLimitOpt = Annotated[
    float,
    typer.Option(
        "--time-limit",
        help="Seconds per MPC solve; a solve that hits it reports status 'time_limit' (0: no limit).",
    ),
]
DEFAULT_TIME_LIMIT = DEFAULT_TIME_LIMIT_S


#: an argument a library message names, in backticks: `name` or `name=value`
_ARGUMENT = re.compile(r"`(\w+)(?:=([^`]*))?`")


def cli_message(err: Exception, flags: dict[str, str]) -> str:
    """The library's one-line message in the command line's words: each argument it names in
    backticks that has a flag (``flags``: argument name -> ``--option``, the commands' parameters)
    becomes that flag (```steps``` -> ``--steps``, ```fmt``` -> ``--format``, ```resume=True``` ->
    ``--resume``, ```head='channels'``` -> ``--head channels``); other arguments keep their
    backticks.

    >>> flags = {"n": "--n", "resume": "--resume", "fmt": "--format"}
    >>> cli_message(ValueError("`n` must be >= 1; pass `resume=True`, `fmt` or `x_ref`"), flags)
    '--n must be >= 1; pass --resume, --format or `x_ref`'
    """

    def flag(match: re.Match) -> str:
        name, value = match.group(1), match.group(2)
        option = flags.get(name)
        if option is None:
            return match.group(0)
        if value is None or value == "True":
            return option
        return f"{option} {value.strip(chr(39) + chr(34))}"

    return _ARGUMENT.sub(flag, str(err))


def time_limit_or_none(seconds: float) -> float | None:
    """``--time-limit``: 0 means none."""
    if seconds < 0 or not np.isfinite(seconds):
        raise MpcqInputError(f"`time_limit` must be a number of seconds >= 0 (0: none), got {seconds}")
    return None if seconds == 0 else seconds


def warn(text: str) -> None:
    """One warning line on stderr (so that it never mixes with JSON on stdout)."""
    print(f"mpcq: warning: {text}", file=sys.stderr)


def note(text: str) -> None:
    """One yellow warning line among a command's console output."""
    console.print(f"[yellow]warning:[/yellow] {text}")


def parse_vector(text: str, name: str) -> np.ndarray:
    """Parse ``"0.9,0"`` into a float vector."""
    try:
        return np.array([float(part) for part in text.replace(" ", "").split(",") if part != ""])
    except ValueError:
        raise MpcqInputError(f"{name} must be comma-separated numbers, e.g. 0.9,0; got '{text}'") from None


def parse_matrix(text: str, name: str) -> np.ndarray:
    """Parse ``"0,1;-1,0"`` into a matrix."""
    rows = [parse_vector(row, name) for row in text.split(";") if row.strip()]
    if not rows or len({len(r) for r in rows}) != 1:
        raise MpcqInputError(f"{name} must be rows of equal length split by ';', e.g. 0,1;-1,0; got '{text}'")
    return np.array(rows)


def parse_ints(text: str, name: str) -> list[int]:
    """Parse ``"1,2,3"`` into integers."""
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise MpcqInputError(
            f"{name} must be integers separated by commas, e.g. 1,2,3; got '{text}'"
        ) from None


def print_markdown(text: str) -> None:
    """A report's Markdown, rendered for the terminal."""
    from rich.markdown import Markdown

    console.print(Markdown(text))


def count_progress():
    """A progress bar that counts done of total (starts, steps)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    columns = (
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    return Progress(*columns, console=console, transient=True)


def progress():
    """A progress bar with a free-text ``info`` field."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


def warnings_to_console() -> None:
    """Python warnings (e.g. a non-similar transfer) as one yellow line each."""

    def show(message, category, filename, lineno, file=None, line=None):
        console.print(f"[yellow]warning:[/yellow] {message}")

    warnings.showwarning = show
