"""Policies: the :class:`Policy` protocol, the shared MLP network and its checkpoint format.

Every controller mpcq evaluates — the exact :class:`~mpcq.mpc.MPC`, a learned surrogate, a DQN, a
policy mapped to another system by :func:`mpcq.transfer.map_policy` — satisfies :class:`Policy`
(Stable-Baselines3's ``PolicyPredictor`` is the model): it names its ``scenario`` and its ``kind``,
and picks a direction label with ``act`` (one state pair) and ``act_batch`` (many).

``kind`` says what a policy's decisions are judged against, so no caller infers it:

* ``"mpc"``: the exact MPC itself;
* ``"surrogate"``: a classifier that learned the MPC law of horizon ``horizon`` (its decisions have
  optimal labels, its closed loop is compared with that MPC);
* ``"dqn"``: a Q network rewarded with ``−‖e‖²`` (no MPC law; ``horizon`` is 0).

Surrogates and DQNs share one network (:class:`MLPPolicy`: numpy inference, masked argmax) and one
checkpoint format: a folder with ``weights.pt`` (a torch state dict, loaded with
``weights_only=True``) and ``model.json`` (everything else; see surrogates/README.md), read by
:func:`load_policy`.

Examples
--------
>>> import mpcq
>>> from mpcq.policy import Policy
>>> mpc = mpcq.MPC("paper", horizon=3)
>>> isinstance(mpc, Policy), mpc.kind
(True, 'mpc')
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mpcq._mlp_kernel import compiled_act
from mpcq.alphabet import normalise_mask
from mpcq.checks import as_state, as_states, batch_masks, mask_groups
from mpcq.errors import MpcqInputError
from mpcq.features import FeatureMap, alphabet_enumerable
from mpcq.io import atomic_path
from mpcq.scenario import Scenario, load_scenario

__all__ = [
    "CHECKPOINT_KINDS",
    "CHECKPOINT_VERSION",
    "MLPPolicy",
    "OutOfSupportWarning",
    "Policy",
    "blocked_labels",
    "build_network",
    "checkpoint_header",
    "latency",
    "load_policy",
    "network_layers",
    "previous_patterns",
    "support_box",
]

CHECKPOINT_VERSION = 1
WEIGHTS_FILE, META_FILE = "weights.pt", "model.json"
#: checkpoint ``kind`` field -> the policy's :attr:`Policy.kind`
CHECKPOINT_KINDS = {"mpcq-surrogate": "surrogate", "mpcq-dqn": "dqn"}


@runtime_checkable
class Policy(Protocol):
    """What every controller offers: a scenario, a kind, and direction labels for states.

    Attributes
    ----------
    scenario : Scenario
        The system it controls.
    kind : str
        ``"mpc"``, ``"surrogate"`` or ``"dqn"`` (see the module docs).
    horizon : int
        The MPC horizon (of the law a surrogate learned); 0 for a DQN.
    """

    scenario: Scenario
    kind: str
    horizon: int

    def act(self, x_qs: Any, x_ref: Any, available: Any = None) -> int:
        """The label of the chosen (available) direction for one state pair."""
        ...

    def act_batch(self, Xqs: Any, Xref: Any, available: Any = None) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` is (m,) for all rows or (B, m) per row."""
        ...

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The pattern (m,) int8 applied for one state pair (DESIGN.md §5)."""
        ...


def describe(policy: Policy) -> str:
    """``"surrogate (N=3)"``, ``"DQN"``, ``"exact MPC (N=3)"``: how reports name a policy."""
    if policy.kind == "dqn":
        # an SB3 agent wrapped by mpcq.rl.sb3 is judged as a DQN but keeps its algorithm's name
        meta = getattr(policy, "meta", {})
        return meta["architecture"]["name"] if "algorithm" in meta else "DQN"
    name = "exact MPC" if policy.kind == "mpc" else policy.kind
    return f"{name} (N={policy.horizon})"


# ---------------------------------------------------------------------- the network
class MLPPolicy:
    """A trained ReLU network used as a policy (numpy inference, masked to available directions).

    The policy of both surrogates and DQNs; :attr:`kind` comes from the checkpoint.

    Attributes
    ----------
    scenario : Scenario
    kind : str
        ``"surrogate"`` or ``"dqn"``.
    horizon : int
        The MPC horizon whose law a surrogate learned (0 for a DQN).
    features : list of str
    meta : dict
        The checkpoint metadata (architecture, training config, dataset provenance, metrics).
    """

    def __init__(
        self,
        scenario: Scenario,
        layers: list[tuple[np.ndarray, np.ndarray]],
        mean: np.ndarray,
        scale: np.ndarray,
        features: list[str],
        meta: dict,
    ) -> None:
        if meta.get("kind") not in CHECKPOINT_KINDS:
            raise MpcqInputError(f"unknown policy kind {meta.get('kind')!r}")
        self.scenario = scenario
        self.layers = [(np.asarray(W, float), np.asarray(b, float)) for W, b in layers]
        self.mean = np.asarray(mean, float)
        self.scale = np.asarray(scale, float)
        self.features = list(features)
        self.meta = meta
        self.kind = CHECKPOINT_KINDS[meta["kind"]]
        self.horizon = int(meta.get("horizon", 0))
        self._masks: dict[bytes, np.ndarray] = {}
        self._features = FeatureMap(self.features, scenario)
        self._n = scenario.n
        self._step_limited = scenario.max_step is not None
        self._checked_prev: dict[tuple, np.ndarray] = {}
        # inference folds the standardisation into the first layer: W (x - mean) / scale + b
        W1, b1 = self.layers[0]
        self._first = ((W1 / self.scale).T.copy(), b1 - (W1 / self.scale) @ self.mean)
        self._rest = [(W.T.copy(), b) for W, b in self.layers[1:]]
        support = meta.get("support")
        self._box = None if support is None else (np.asarray(support["low"]), np.asarray(support["high"]))
        if support is not None:
            # single decisions check the features linear in z = [x_qs, x_ref] only (one product;
            # qdir/qres are functions of them): cheap beside the compiled act
            matrix, columns = self._features.linear_part()
            self._zbox = (
                np.ascontiguousarray(matrix),
                np.ascontiguousarray(self._box[0][columns]),
                np.ascontiguousarray(self._box[1][columns]),
            )
        #: decisions taken on states outside the training support (see :meth:`in_support`)
        self.out_of_support = 0
        self._warned = False

    def in_support(self, x_qs: Any, x_ref: Any = None, u_prev: Any = None) -> np.ndarray:
        """Whether states (B, n) (or one (n,)) lie inside the support of the training inputs: every
        feature within its training ``[low, high]`` widened by :data:`SUPPORT_MARGIN` of its range
        (the checkpoint's ``support``; True everywhere for a checkpoint without one)."""
        xq = np.atleast_2d(np.asarray(x_qs, float))
        xr = None if x_ref is None else np.atleast_2d(np.asarray(x_ref, float))
        if self._box is None:
            return np.ones(len(xq), bool)
        up = None if u_prev is None else np.atleast_2d(np.asarray(u_prev, float))
        return self._inside(self._features(xq, xr, up))

    def _inside(self, F: np.ndarray) -> np.ndarray:
        low, high = self._box
        return np.all((F - low >= 0) & (high - F >= 0), axis=1)

    def _note_single(self, x_qs: Any, x_ref: Any) -> None:
        """:meth:`_note_support` for one decision, on the linear features (see ``_zbox``)."""
        matrix, low, high = self._zbox
        xq = x_qs if type(x_qs) is np.ndarray and x_qs.dtype == np.float64 else np.asarray(x_qs, float)
        if x_ref is None:
            xr = np.zeros(self._n)
        else:
            xr = (
                x_ref if type(x_ref) is np.ndarray and x_ref.dtype == np.float64 else np.asarray(x_ref, float)
            )
        if _box_outside(xq, xr, matrix, low, high):
            self._note_support(np.full((1, len(self._box[0])), np.inf))

    def _note_outside(self) -> None:
        """One decision outside the support (the compiled act found it)."""
        self._note_support(np.full((1, len(self._box[0])), np.inf))

    def _note_support(self, F: np.ndarray) -> None:
        """Count (and, the first time, warn about) decisions on features ``F`` outside the support."""
        if self._box is None:
            return
        outside = int(len(F) - self._inside(F).sum())
        if outside:
            self.out_of_support += outside
            if not self._warned:
                self._warned = True
                warnings.warn(
                    f"{self!r}: a state lies outside the support of its training inputs (its features "
                    "leave the training box): its decisions there are extrapolation; counted in "
                    "policy.out_of_support (warned once per policy)",
                    OutOfSupportWarning,
                    stacklevel=3,
                )

    def __repr__(self) -> str:
        hidden = [W.shape[0] for W, _ in self.layers[:-1]]
        law = f", N={self.horizon}" if self.kind == "surrogate" else ""
        return f"MLPPolicy({self.kind}, {self.scenario.name!r}{law}, hidden={hidden})"

    @property
    def hidden(self) -> list[int]:
        """Hidden layer widths."""
        return [W.shape[0] for W, _ in self.layers[:-1]]

    def logits(
        self, x_qs: np.ndarray, x_ref: np.ndarray | None, u_prev: np.ndarray | None = None
    ) -> np.ndarray:
        """Raw scores (B, K) for states (B, n) (and previous patterns (B, m) where used)."""
        Wt, b = self._first
        h = self._features(x_qs, x_ref, u_prev) @ Wt + b
        for Wt, b in self._rest:
            h = np.maximum(h, 0.0) @ Wt + b
        return h

    def _unavailable(self, mask: np.ndarray | None, u_prev: np.ndarray | None = None) -> np.ndarray | None:
        if mask is None and (u_prev is None or not self._step_limited):
            return None
        key = (None if mask is None else mask.tobytes(), None if u_prev is None else u_prev.tobytes())
        if key not in self._masks:
            self._masks[key] = blocked_labels(self.scenario, mask, u_prev)
        return self._masks[key]

    def _context(
        self, count: int, u_prev: Any = None, reference: Any = None, **other: Any
    ) -> np.ndarray | None:
        """Checked previous patterns (count, m) int8, or None where the policy does not use them.

        A learned policy knows the references of its training rows only (a tracking scenario's
        dataset holds the constant one of :func:`mpcq.dataset.tracking_reference`): another
        ``reference``, or a ``disturbance``, is refused rather than ignored.
        """
        if other.get("disturbance") is not None or set(other) - {"disturbance"}:
            raise MpcqInputError(
                f"a learned policy takes u_prev and reference only, not {', '.join(sorted(other))}"
            )
        if reference is not None:
            from mpcq.dataset import tracking_reference

            expected = tracking_reference(self.scenario, self.horizon) if self.scenario.tracking else None
            refs = np.asarray(reference, dtype=float)
            if expected is None or refs.shape[-2:] != expected.shape or not np.allclose(refs, expected):
                raise MpcqInputError(
                    "this policy was trained on its scenario's default reference; it cannot follow "
                    "another one (solve with the MPC, or train on rows with that reference)"
                )
        if not self.scenario.switching:
            return None
        # DESIGN.md §5's default, as MPC.solve's: the first move is measured from u_{-1} = 0
        if u_prev is None:
            u_prev = np.zeros(self.scenario.m, np.int8)
        if count == 1:  # single decisions: each distinct pattern checked once
            raw = np.asarray(u_prev)
            key = (raw.dtype.str, raw.shape, raw.tobytes())
            checked = self._checked_prev.get(key)
            if checked is None:
                checked = previous_patterns(self.scenario, raw, 1)
                if len(self._checked_prev) < 4096:
                    self._checked_prev[key] = checked
            return checked
        return previous_patterns(self.scenario, u_prev, count)

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        """The label of the best *available* move for one state (pair); ``general`` may hold
        ``u_prev`` (m,), the pattern applied before, for scenarios with switching terms or step
        limits."""
        # (the previous pattern matters to a switching scenario only; nothing else to check without general)
        up = self._context(1, **general) if general or self.scenario.switching else None
        # one compiled call (mpcq._mlp_kernel: the support box checked inside), the same labels as
        # the numpy path below
        label = compiled_act(self, x_qs, x_ref, available, None if up is None else up[0])
        if label is not None:
            return label
        xq = as_state(x_qs, self._n, "x_qs")[None]
        xr = None if x_ref is None else as_state(x_ref, self._n, "x_ref")[None]
        scores = self.logits(xq, xr, up)[0]
        mask = None if available is None else normalise_mask(available, self.scenario.m)
        blocked = self._unavailable(mask, None if up is None else up[0])
        if blocked is not None:
            scores[blocked] = -np.inf
        label = int(np.argmax(scores))
        if self._box is not None:  # after the act: its inputs are checked by then
            self._note_single(x_qs, x_ref)
        return label

    def act_pattern(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """The pattern (m,) int8 of the move :meth:`act` picks (the cheapest available pattern of
        its direction); ``general`` may hold ``u_prev`` (``reference``/``disturbance`` are the
        constant ones the policy was trained on)."""
        label = self.act(x_qs, x_ref, available, **general)
        if available is None:  # the full alphabet's row of a label is the label
            return self.scenario.alphabet().patterns[label].copy()
        return label_pattern(self.scenario, label, available)

    def act_batch(self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` is (m,) for all or (B, m) per row;
        ``general`` may hold ``u_prev`` (B, m), the previous patterns where the scenario needs them."""
        n, m = self.scenario.n, self.scenario.m
        X = as_states(Xqs, n, "Xqs")
        Xr = None if Xref is None else as_states(Xref, n, "Xref")
        up = self._context(len(X), **general)
        if self._box is not None:
            self._note_support(self._features(X, Xr, up))
        scores = self.logits(X, Xr, up)
        masks = batch_masks(available, len(X), m)
        if up is not None and self._step_limited:
            all_on = np.ones(m, bool)
            for b in range(len(X)):
                scores[b, self._unavailable(all_on if masks is None else masks[b], up[b])] = -np.inf
        elif masks is not None:
            for mask, rows in mask_groups(masks):
                scores[np.ix_(rows, self._unavailable(mask))] = -np.inf
        return np.argmax(scores, axis=1)

    def torch_module(self):
        """The same network as a torch module (float32), e.g. for batched GPU-free inference."""
        import torch

        net = build_network(self.layers[0][0].shape[1], self.hidden, self.layers[-1][0].shape[0])
        with torch.no_grad():
            linears = [mod for mod in net if isinstance(mod, torch.nn.Linear)]
            for lin, (W, b) in zip(linears, self.layers, strict=True):
                lin.weight.copy_(torch.as_tensor(W))
                lin.bias.copy_(torch.as_tensor(b))
        return net

    def save(self, path: str | Path) -> Path:
        """Write ``weights.pt`` and ``model.json`` into the folder ``path``."""
        import torch

        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = {
            f"layer{i}.{kind}": torch.as_tensor(arr)
            for i, (W, b) in enumerate(self.layers)
            for kind, arr in (("weight", W), ("bias", b))
        }
        state["norm.mean"] = torch.as_tensor(self.mean)
        state["norm.scale"] = torch.as_tensor(self.scale)
        with atomic_path(path / WEIGHTS_FILE) as tmp:
            torch.save(state, tmp)
        meta = {**self.meta, "schema": f"{self.meta['kind']}/{CHECKPOINT_VERSION}"}
        meta["weights_sha256"] = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
        with atomic_path(path / META_FILE) as tmp:
            tmp.write_text(json.dumps(meta, indent=1))
        self.meta = meta
        return path


_BOX_KERNEL = None


def _box_outside(x_qs: np.ndarray, x_ref: np.ndarray, matrix, low, high) -> bool:
    """Whether ``[x_qs, x_ref] @ matrix`` leaves ``[low, high]`` (compiled on first use: a numpy
    version costs more than the compiled act it guards)."""
    global _BOX_KERNEL
    if _BOX_KERNEL is None:
        import numba

        @numba.njit(cache=True)
        def kernel(xq, xr, M, lo, hi):  # pragma: no cover - compiled
            n = xq.shape[0]
            for j in range(M.shape[1]):
                f = 0.0
                for i in range(n):
                    f += xq[i] * M[i, j] + xr[i] * M[n + i, j]
                if f < lo[j] or f > hi[j]:
                    return True
            return False

        _BOX_KERNEL = kernel
    return bool(_BOX_KERNEL(x_qs, x_ref, matrix, low, high))


class OutOfSupportWarning(UserWarning):
    """A learned policy decided on a state outside the support of its training inputs."""


#: The support box is the training features' ``[min, max]`` widened by this fraction of the range
#: on each side: states on the training distribution's edge are in, twice as far out is not.
SUPPORT_MARGIN = 0.05


def support_box(features: np.ndarray, names: list[str]) -> dict:
    """The ``support`` record of a checkpoint: per-feature ``[low, high]`` of the training inputs
    ``features`` (rows, F), widened by :data:`SUPPORT_MARGIN` of each range.

    >>> box = support_box(np.array([[0.0, 1.0], [1.0, 3.0]]), ["e"])
    >>> box["low"], box["high"]
    ([-0.05, 0.9], [1.05, 3.1])
    """
    low, high = features.min(axis=0), features.max(axis=0)
    pad = SUPPORT_MARGIN * (high - low)
    return {
        "kind": "box",
        "features": list(names),
        "low": (low - pad).tolist(),
        "high": (high + pad).tolist(),
        "margin": SUPPORT_MARGIN,
        "rule": "a state is inside when every feature lies in [low, high]: the training rows' "
        f"per-feature min/max widened by {SUPPORT_MARGIN:g} of the range on each side",
    }


def previous_patterns(scenario: Scenario, u_prev: Any, count: int) -> np.ndarray:
    """``u_prev`` as checked patterns (count, m) int8: one (m,) pattern for all rows or (count, m)."""
    m = scenario.m
    arr = np.asarray(u_prev)
    if arr.shape == (m,):
        arr = np.broadcast_to(arr, (count, m))
    if arr.shape != (count, m):
        raise MpcqInputError(f"u_prev must have shape ({m},) or ({count}, {m}), got {arr.shape}")
    if alphabet_enumerable(scenario):
        scenario.alphabet().pattern_index(arr)  # every entry one of its channel's levels
    else:
        for i, lv in enumerate(scenario.levels):
            if not np.isin(arr[:, i], lv).all():
                raise MpcqInputError(f"u_prev: channel {i} takes the levels {list(lv)} only")
    return np.ascontiguousarray(arr, dtype=np.int8)


def blocked_labels(scenario: Scenario, mask: np.ndarray | None, u_prev: np.ndarray | None) -> np.ndarray:
    """Which labels (K,) bool a policy may not pick: those not available under the channel
    ``mask`` and, with step limits, the patterns ``u_prev`` cannot reach in one step."""
    from mpcq.horizon import breaks_step_limits

    full = scenario.alphabet()
    blocked = np.zeros(len(full), bool)
    if mask is not None:
        blocked[:] = True
        blocked[scenario.alphabet(mask).labels] = False
    if u_prev is not None and scenario.max_step is not None:
        delta = full.patterns.astype(float) - np.asarray(u_prev, float)[None, :]
        blocked |= breaks_step_limits(scenario, delta)
    return blocked


def label_pattern(scenario: Scenario, label: int, available: Any = None) -> np.ndarray:
    """The pattern (m,) int8 that applies direction ``label``: its cheapest available one."""
    al = scenario.alphabet(normalise_mask(available, scenario.m))
    return al.patterns[al.position(int(label))].copy()


def build_network(inputs: int, hidden: list[int], outputs: int):
    """A ReLU MLP as ``torch.nn.Sequential``."""
    import torch

    layers: list = []
    width = inputs
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.ReLU()]
        width = h
    layers.append(torch.nn.Linear(width, outputs))
    return torch.nn.Sequential(*layers)


def network_layers(net) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (weight, bias) pairs of a ``torch.nn.Sequential`` MLP as float64 arrays."""
    import torch

    linears = [mod for mod in net if isinstance(mod, torch.nn.Linear)]
    return [(lin.weight.detach().double().numpy(), lin.bias.detach().double().numpy()) for lin in linears]


# ---------------------------------------------------------------------- checkpoints
def checkpoint_header(kind: str, sc: Scenario) -> dict:
    """The metadata every policy checkpoint starts with: schema, kind, version, time, scenario."""
    alphabet = {"enumerable": False, "size": None, "pattern_count": str(sc.pattern_count)}
    if alphabet_enumerable(sc):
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


def load_policy(
    path: str | Path,
    scenario: Scenario | str | None = None,
    kinds: tuple[str, ...] = tuple(CHECKPOINT_KINDS.values()),
) -> MLPPolicy:
    """Load a policy folder written by ``mpcq train-surrogate`` or ``mpcq train-dqn``.

    ``kinds`` are the policy kinds accepted (``"surrogate"``, ``"dqn"``). Raises one clear
    MpcqInputError for a missing, corrupt or mismatched checkpoint, and when ``scenario`` is given
    and differs from the one the model was trained for. A ``.onnx`` file written by
    ``mpcq export`` loads as an :class:`mpcq.export.OnnxPolicy` (run by onnxruntime).
    """
    path = Path(path)
    if path.suffix == ".onnx":
        from mpcq.export import load_onnx_policy

        return load_onnx_policy(path, scenario, kinds)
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
    channels = meta["architecture"].get("output") == "channels"
    if meta["alphabet"].get("size") is not None:
        al = sc.alphabet()
        if len(al) != meta["alphabet"]["size"] or not np.allclose(
            al.directions, meta["alphabet"]["directions"]
        ):
            raise MpcqInputError(f"{path}: its alphabet does not match its scenario; retrain")
    elif not channels:
        raise MpcqInputError(f"{path}: a classifier checkpoint without an alphabet; retrain")
    count = len(meta["architecture"]["hidden"]) + 1
    try:
        layers = [(state[f"layer{i}.weight"].numpy(), state[f"layer{i}.bias"].numpy()) for i in range(count)]
        mean, scale = state["norm.mean"].numpy(), state["norm.scale"].numpy()
    except KeyError as err:
        raise MpcqInputError(f"{weights_path} lacks tensor {err}; retrain") from None
    if channels:  # per-channel level heads (mpcq.heads)
        from mpcq.heads import ChannelPolicy

        return ChannelPolicy(sc, layers, mean, scale, meta["features"], meta)
    if layers[-1][0].shape[0] != len(al):
        raise MpcqInputError(
            f"{path}: the network has {layers[-1][0].shape[0]} outputs for {len(al)} directions"
        )
    return MLPPolicy(sc, layers, mean, scale, meta["features"], meta)


def latency(policy: Policy, count: int = 2000, seed: int = 0) -> dict:
    """Median single-decision latency (µs) and batched throughput (decisions/s) of a policy."""
    rng = np.random.default_rng(seed)
    n = policy.scenario.n
    X = rng.uniform(-1, 1, (count, n))
    Xr = X + rng.normal(scale=0.05, size=(count, n))
    # a policy without labels (past the alphabet) is timed on the patterns it decides
    labels = getattr(policy, "has_labels", True)
    act = policy.act if labels else policy.act_pattern
    # timing states are synthetic, not decisions: they leave the support count and warning as they were
    counted = (getattr(policy, "out_of_support", None), getattr(policy, "_warned", None))
    times = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutOfSupportWarning)
        for i in range(count):
            t0 = time.perf_counter()
            act(X[i], Xr[i])
            times.append(time.perf_counter() - t0)
        big_X, big_Xr = np.tile(X, (10, 1)), np.tile(Xr, (10, 1))
        t0 = time.perf_counter()
        (policy.act_batch if labels else policy.act_pattern_batch)(big_X, big_Xr)
        batch = time.perf_counter() - t0
    if counted[0] is not None:
        policy.out_of_support, policy._warned = counted
    return {
        "single_median_us": float(np.median(times) * 1e6),
        "single_p95_us": float(np.percentile(times, 95) * 1e6),
        "batch_per_s": float(len(big_X) / batch),
        "batch_size": len(big_X),
    }
