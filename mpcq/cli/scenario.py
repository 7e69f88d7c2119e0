"""``mpcq scenario show``."""

from __future__ import annotations

import sys
from typing import Annotated

import numpy as np
import typer
from rich.table import Table

from mpcq.cli.common import ScenarioOpt, console
from mpcq.core.alphabet import MAX_PATTERNS
from mpcq.core.loading import load_scenario

__all__ = [
    "app",
    "scenario_show",
]

app = typer.Typer(help="Inspect scenarios.", no_args_is_help=True)


def _matrix_table(title: str, mat: np.ndarray) -> Table:
    table = Table(title=title, show_header=False, box=None, pad_edge=False)
    for row in np.atleast_2d(mat):
        table.add_row(*(f"{v: .6g}" for v in row))
    return table


@app.command("show")
def scenario_show(
    name: Annotated[str | None, typer.Argument(help="Scenario name or TOML file.")] = None,
    scenario: ScenarioOpt = "paper",
    toml: Annotated[bool, typer.Option("--toml", help="Print as a TOML scenario file.")] = False,
) -> None:
    """Show a scenario: matrices, discretisation and direction alphabet."""
    sc = load_scenario(name or scenario)
    if toml:
        sys.stdout.write(sc.to_toml())
        return
    console.print(f"[bold]{sc.describe()}[/bold]")
    for key in ("A", "B", "H", "C", "P", "Q", "R", "S", "S1", "w", "Ad", "Bd"):
        value = getattr(sc, key)
        if value is not None:
            console.print(_matrix_table(key, value))
    if not sc.tracking:
        console.print(_matrix_table("Phi", sc.Phi))
    if sc.max_step is not None:
        console.print(f"max_step: {sc.max_step.tolist()}")
    if sc.pattern_count > MAX_PATTERNS:
        console.print(f"alphabet: {sc.pattern_count:,} patterns, too many to enumerate")
        return
    al = sc.alphabet()
    what = "patterns (the label set: switching terms make patterns differ)" if sc.switching else "directions"
    console.print(
        f"alphabet: {len(al)} {what} from {sc.pattern_count} patterns; zero = label {al.zero_label}"
    )
    if len(al) <= 125:
        table = Table(title="pattern label set" if sc.switching else "direction alphabet")
        for col in ("label", "direction Bd u", "cheapest pattern u", "u'Ru"):
            table.add_column(col)
        for k in range(len(al)):
            table.add_row(
                str(k),
                " ".join(f"{v: .4g}" for v in al.directions[k]),
                " ".join(f"{v:+d}" for v in al.patterns[k]),
                f"{al.costs[k]:.4g}",
            )
        console.print(table)
