"""Policy checkpoints: the folder format surrogates and DQNs share, and :func:`load_policy`, which
loads any trained policy through a registry that the formats fill.

A checkpoint folder holds ``weights.pt`` (a torch state dict of the network's layers and its input
standardisation, loaded with ``weights_only=True``) and ``model.json`` (everything else: kind,
architecture, features, training config, dataset provenance, metrics; see surrogates/README.md).
:func:`read_checkpoint` checks the pair (JSON, version, the weights' digest, the scenario and its
alphabet) and :func:`write_checkpoint` writes it, each file atomically.

Two registries route a load, each filled by the module that knows the format:

* :func:`register_policy_format`: a file kind recognised from its path (``mpcq.deploy.onnx`` adds
  ``.onnx`` graphs, ``mpcq.learn.rl.sb3`` Stable-Baselines3 ``.zip`` files); anything else is read
  as a checkpoint folder;
* :func:`register_network`: the policy class of a folder's ``architecture.output``
  (``mpcq.learn.mlp`` adds the label classifier, ``mpcq.learn.heads`` the per-channel heads).

Importing :mod:`mpcq.learn` registers the learners' formats; :func:`mpcq.load_policy` every format,
the ONNX runtime's included.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.loading import load_scenario
from mpcq.core.policy import PatternPolicy
from mpcq.core.scenario import Scenario

__all__ = [
    "CHECKPOINT_KINDS",
    "CHECKPOINT_VERSION",
    "META_FILE",
    "WEIGHTS_FILE",
    "Checkpoint",
    "checkpoint_header",
    "load_policy",
    "read_checkpoint",
    "register_network",
    "register_policy_format",
    "write_checkpoint",
]

CHECKPOINT_VERSION = 1
WEIGHTS_FILE, META_FILE = "weights.pt", "model.json"
#: checkpoint ``kind`` field -> the policy's :attr:`~mpcq.core.policy.PatternPolicy.kind`
CHECKPOINT_KINDS = {"mpcq-surrogate": "surrogate", "mpcq-dqn": "dqn"}


def checkpoint_header(kind: str, sc: Scenario) -> dict:
    """The metadata every policy checkpoint starts with: schema, kind, version, time, scenario."""
    alphabet = {"enumerable": False, "size": None, "pattern_count": str(sc.pattern_count)}
    if sc.enumerable:
        al = sc.alphabet()
        alphabet = {"size": len(al), "directions": al.directions.tolist()}
    return {
        "schema": f"{kind}/{CHECKPOINT_VERSION}",
        "kind": kind,
        "checkpoint_version": CHECKPOINT_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "scenario": sc.to_dict(),
        "scenario_fingerprint": sc.fingerprint,
        "alphabet": alphabet,
    }


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint folder's contents, checked: the scenario, the network's layers (weight, bias)
    as float arrays, the input standardisation and the metadata."""

    scenario: Scenario
    layers: list
    mean: np.ndarray
    scale: np.ndarray
    meta: dict

    @property
    def features(self) -> list[str]:
        return self.meta["features"]


def write_checkpoint(path: str | Path, layers: list, mean: np.ndarray, scale: np.ndarray, meta: dict) -> dict:
    """Write ``weights.pt`` and ``model.json`` into the folder ``path`` (each atomically); returns
    the metadata written (with its schema tag and the weights' digest)."""
    import torch

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {
        f"layer{i}.{kind}": torch.as_tensor(arr)
        for i, (W, b) in enumerate(layers)
        for kind, arr in (("weight", W), ("bias", b))
    }
    state["norm.mean"] = torch.as_tensor(mean)
    state["norm.scale"] = torch.as_tensor(scale)
    with atomic_path(path / WEIGHTS_FILE) as tmp:
        torch.save(state, tmp)
    written = {**meta, "schema": f"{meta['kind']}/{CHECKPOINT_VERSION}"}
    written["weights_sha256"] = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
    with atomic_path(path / META_FILE) as tmp:
        tmp.write_text(json.dumps(written, indent=1))
    return written


def read_checkpoint(
    path: str | Path, scenario: Scenario | str | None = None, kinds: tuple[str, ...] = ("surrogate", "dqn")
) -> Checkpoint:
    """The checked contents of a checkpoint folder; one clear line for a missing, corrupt or
    mismatched checkpoint, and when ``scenario`` is given and differs from the one it was trained
    for. ``kinds``: the policy kinds accepted."""
    path = Path(path)
    meta_path, weights_path = path / META_FILE, path / WEIGHTS_FILE
    what = " or ".join(kinds)
    if not meta_path.exists() or not weights_path.exists():
        raise MpcqInputError(
            f"{path} is not a {what} checkpoint (needs {META_FILE} and {WEIGHTS_FILE}); "
            "train one with `mpcq train-surrogate` or `mpcq train-dqn`"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        raise MpcqInputError(f"{meta_path} is not valid JSON ({err})") from None
    if not isinstance(meta, dict) or CHECKPOINT_KINDS.get(meta.get("kind")) not in kinds:
        raise MpcqInputError(f"{path} is not an mpcq {what} checkpoint")
    if meta.get("checkpoint_version") != CHECKPOINT_VERSION:
        raise MpcqInputError(
            f"{path} has checkpoint version {meta.get('checkpoint_version')}, "
            f"this mpcq reads {CHECKPOINT_VERSION}; retrain it"
        )
    digest = hashlib.sha256(weights_path.read_bytes()).hexdigest()
    if digest != meta.get("weights_sha256"):
        raise MpcqInputError(f"{weights_path} does not match {META_FILE} (corrupt or replaced); retrain")
    import torch

    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a bad file
        raise MpcqInputError(f"cannot read {weights_path}: {err}") from None
    sc = Scenario.from_dict(meta["scenario"])
    if scenario is not None:
        expected = load_scenario(scenario)
        if expected.fingerprint != meta["scenario_fingerprint"]:
            raise MpcqInputError(
                f"{path} was trained for scenario '{sc.name}', not '{expected.name}' (their matrices "
                "differ); train a model for this scenario or transfer it with `mpcq transfer`"
            )
    if meta["alphabet"].get("size") is not None:
        al = sc.alphabet()
        if len(al) != meta["alphabet"]["size"] or not np.allclose(
            al.directions, meta["alphabet"]["directions"]
        ):
            raise MpcqInputError(f"{path}: its alphabet does not match its scenario; retrain")
    count = len(meta["architecture"]["hidden"]) + 1
    try:
        layers = [(state[f"layer{i}.weight"].numpy(), state[f"layer{i}.bias"].numpy()) for i in range(count)]
        mean, scale = state["norm.mean"].numpy(), state["norm.scale"].numpy()
    except KeyError as err:
        raise MpcqInputError(f"{weights_path} lacks tensor {err}; retrain") from None
    return Checkpoint(sc, layers, mean, scale, meta)


# ---------------------------------------------------------------------- the registries
#: ``architecture.output`` -> the policy class built from a :class:`Checkpoint`
_NETWORKS: dict[str, Callable[[Checkpoint], PatternPolicy]] = {}


@dataclass(frozen=True)
class _Format:
    name: str
    matches: Callable[[Path], bool]
    load: Callable[..., PatternPolicy]


_FORMATS: list[_Format] = []


def register_network(output: str, build: Callable[[Checkpoint], PatternPolicy]) -> None:
    """Make checkpoint folders whose ``architecture.output`` is ``output`` load with ``build``
    (a missing ``output`` is ``"classes"``, the label classifier)."""
    _NETWORKS[output] = build


def register_policy_format(
    name: str, matches: Callable[[Path], bool], load: Callable[..., PatternPolicy]
) -> None:
    """Make paths that ``matches`` load with ``load(path, scenario, kinds, **options)`` (e.g.
    ``.onnx`` graphs); registering a name again replaces its entry."""
    _FORMATS[:] = [fmt for fmt in _FORMATS if fmt.name != name]
    _FORMATS.append(_Format(name, matches, load))


def load_policy(
    path: str | Path,
    scenario: Scenario | str | None = None,
    kinds: tuple[str, ...] = tuple(CHECKPOINT_KINDS.values()),
    **options: Any,
) -> PatternPolicy:
    """Load any trained policy: a checkpoint folder written by ``mpcq train-surrogate`` or
    ``mpcq train-dqn``, or a file of a registered format (``.onnx`` from ``mpcq export``, a
    Stable-Baselines3 ``.zip``; ``options`` go to its loader, e.g. ``algo=``).

    ``kinds`` are the policy kinds accepted (``"surrogate"``, ``"dqn"``). Raises one clear
    MpcqInputError for a missing, corrupt or mismatched checkpoint, and when ``scenario`` is given
    and differs from the one the model was trained for.
    """
    path = Path(path)
    for fmt in _FORMATS:
        if fmt.matches(path):
            return fmt.load(path, scenario, kinds, **options)
    if options:
        raise MpcqInputError(f"{', '.join(sorted(options))}: not an option of a checkpoint folder")
    ckpt = read_checkpoint(path, scenario, kinds)
    output = ckpt.meta["architecture"].get("output", "classes")
    if output not in _NETWORKS:
        raise MpcqInputError(f"{path}: a network with '{output}' outputs, which this mpcq cannot load")
    return _NETWORKS[output](ckpt)
