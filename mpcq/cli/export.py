"""``mpcq export``: a trained policy as one self-contained ONNX graph (:mod:`mpcq.deploy.onnx`)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Annotated

import typer

from mpcq.cli.common import console, parse_matrix, warn, warnings_to_console
from mpcq.common.errors import MpcqInputError
from mpcq.deploy.onnx import (
    DEFAULT_OPSET,  # light: onnx loads only when a file is written
    check_export,
    export_onnx,
)
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.transfer import map_policy

__all__ = ["FORMATS", "export", "register"]

FORMATS = ("onnx",)


def register(app: typer.Typer) -> None:
    app.command("export")(export)


def export(
    model: Annotated[Path, typer.Argument(help="A policy folder (surrogate or DQN).")],
    format: Annotated[str, typer.Option("--format", help="Output format: onnx.")] = "onnx",
    out: Annotated[
        Path | None,
        typer.Option(help="The file to write (default MODEL/model.onnx, MODEL/model-<target>.onnx mapped)."),
    ] = None,
    opset: Annotated[int, typer.Option(help="ONNX opset (13 or newer).")] = DEFAULT_OPSET,
    precision: Annotated[
        str,
        typer.Option(help="Arithmetic inside the graph: float64 (the Python policy's labels) or float32."),
    ] = "float64",
    mask: Annotated[
        bool,
        typer.Option(
            "--mask/--no-mask", help="Give the graph the `available` input: the channel mask of each step."
        ),
    ] = True,
    target: Annotated[
        str | None,
        typer.Option(
            help="Export the policy mapped to this scenario through --O (Lemma 1), e.g. paper-rotated."
        ),
    ] = None,
    transform: Annotated[
        str, typer.Option("--O", help="The change of coordinates z = O x for --target, rows split by ';'.")
    ] = "0,1;-1,0",
    check: Annotated[
        bool,
        typer.Option(
            "--check/--no-check",
            help="Run the file with onnxruntime against the Python policy on 2000 states.",
        ),
    ] = True,
) -> None:
    """Write a surrogate or DQN (or its mapped policy) as one ONNX graph: raw states in, label out."""
    if format not in FORMATS:
        raise MpcqInputError(f"unknown --format '{format}'; choose {', '.join(FORMATS)}")
    if not model.is_dir():
        raise MpcqInputError(
            f"{model} is not a policy folder; train one with `mpcq train-surrogate` or `mpcq train-dqn`"
        )
    warnings_to_console()
    policy = load_policy(model)
    if target is not None:
        policy = map_policy(policy, parse_matrix(transform, "--O"), target)
    default_name = "model.onnx" if target is None else f"model-{policy.scenario.name}.onnx"
    path = export_onnx(
        policy,
        out or model / default_name,
        opset=opset,
        precision=precision,
        mask=mask,
        provenance={"source": str(model)},
    )
    console.print(
        f"written: {path} ({path.stat().st_size / 1024:.0f} KiB, opset {opset}, {precision} inside)"
    )
    if not check:
        return
    if importlib.util.find_spec("onnxruntime") is None:
        warn("onnxruntime is not installed: the file was not run (pip install 'mpcq[export]')")
        return
    result = check_export(policy, path)
    masked = (
        f", {result['masked_agreement']:.2%} with random channel masks"
        if "masked_agreement" in result
        else ""
    )
    console.print(
        f"onnxruntime agrees with the Python policy on {result['agreement']:.2%} of {result['states']} "
        f"random states{masked}"
    )
