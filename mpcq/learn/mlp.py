"""The label classifier: a trained ReLU network as a policy (:class:`MLPPolicy`), the network of
both surrogates and DQNs.

Inference is numpy, or one compiled call per decision (:mod:`mpcq.learn.forward`: features,
network, masked argmax and the support check inside); the standardisation is folded into the first
layer. Checkpoints are :mod:`mpcq.learn.checkpoint` folders with ``architecture.output = "classes"``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks, mask_groups, normalise_mask
from mpcq.common.errors import MpcqInputError, OutOfSupportWarning
from mpcq.core.labels import blocked_labels, previous_patterns
from mpcq.core.policy import LabelPolicy
from mpcq.core.scenario import Scenario
from mpcq.data.config import tracking_reference
from mpcq.learn.checkpoint import CHECKPOINT_KINDS, Checkpoint, register_network, write_checkpoint
from mpcq.learn.features import FeatureMap
from mpcq.learn.forward import compiled_act
from mpcq.learn.network import build_network

__all__ = ["MLPPolicy"]


class MLPPolicy(LabelPolicy):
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
        #: whether its decisions need the step's model (a ``Bd`` feature: docs/design.md §7); such a
        #: policy drives the loops whose model moves (:class:`~mpcq.core.policy.ModelAware`)
        self.takes_model = self._features.uses_model
        self._n = scenario.n
        self._step_limited = scenario.max_step is not None
        self._checked_prev: dict[tuple, np.ndarray] = {}
        #: the one reference a tracking scenario's rows were labelled with (None: emulation)
        self._trained_reference = tracking_reference(scenario, self.horizon) if scenario.tracking else None
        self._trained_bytes = None if self._trained_reference is None else self._trained_reference.tobytes()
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

    def in_support(self, x_qs: Any, x_ref: Any = None, u_prev: Any = None, Bd: Any = None) -> np.ndarray:
        """Whether states (B, n) (or one (n,)) lie inside the support of the training inputs: every
        feature within its training ``[low, high]`` widened by :data:`SUPPORT_MARGIN` of its range
        (the checkpoint's ``support``; True everywhere for a checkpoint without one). ``Bd``: the
        steps' input matrices, for a policy with the ``Bd`` feature."""
        xq = np.atleast_2d(np.asarray(x_qs, float))
        xr = None if x_ref is None else np.atleast_2d(np.asarray(x_ref, float))
        if self._box is None:
            return np.ones(len(xq), bool)
        up = None if u_prev is None else np.atleast_2d(np.asarray(u_prev, float))
        model = self._model_rows(Bd, len(xq)) if self.takes_model else None
        return self._inside(self._features(xq, xr, up, model))

    def _inside(self, F: np.ndarray) -> np.ndarray:
        low, high = self._box
        return np.all((F - low >= 0) & (high - F >= 0), axis=1)

    @contextlib.contextmanager
    def uncounted(self) -> Iterator[None]:
        """Decisions inside this context are not counted in :attr:`out_of_support` nor warned about
        (timing states, say, are not decisions)."""
        counted, warned = self.out_of_support, self._warned
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", OutOfSupportWarning)
                yield
        finally:
            self.out_of_support, self._warned = counted, warned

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
        self,
        x_qs: np.ndarray,
        x_ref: np.ndarray | None,
        u_prev: np.ndarray | None = None,
        Bd: np.ndarray | None = None,
    ) -> np.ndarray:
        """Raw scores (B, K) for states (B, n) (and previous patterns (B, m), input matrices
        (B, n, m) where used)."""
        return self.scores(self._features(x_qs, x_ref, u_prev, Bd))

    def scores(self, F: np.ndarray) -> np.ndarray:
        """The network's outputs (B, K) for features ``F`` (B, F): the numpy forward pass (the
        compiled one is :func:`mpcq.learn.forward.network`)."""
        Wt, b = self._first
        h = F @ Wt + b
        for Wt, b in self._rest:
            h = np.maximum(h, 0.0) @ Wt + b
        return h

    def _model_rows(self, Bd: Any, count: int) -> np.ndarray:
        """Each decision's input matrix (count, n, m), the first stage of the solve keyword ``Bd``:
        one decision takes (n, m) or per stage (N, n, m); a batch those shared, or (count, N, n, m)."""
        sc = self.scenario
        shape = (sc.n, sc.m)
        if Bd is None:
            raise MpcqInputError(
                f"{self!r} decides with the step's model: pass `Bd` ({sc.n}, {sc.m}) or per stage, as "
                "MPC.solve takes it"
            )
        try:
            arr = np.asarray(Bd, dtype=float)
        except (TypeError, ValueError):
            raise MpcqInputError("`Bd` must be an array of numbers") from None
        if arr.shape == shape or (arr.ndim == 3 and arr.shape[1:] == shape):
            first = arr.reshape(-1, *shape)[:1]
            rows = first if count == 1 else np.broadcast_to(first, (count, *shape))
        elif arr.ndim == 4 and arr.shape[0] == count and arr.shape[2:] == shape:
            rows = arr[:, 0]
        else:
            raise MpcqInputError(
                f"`Bd` must be ({sc.n}, {sc.m}), per stage (N, {sc.n}, {sc.m}) or one per decision "
                f"({count}, N, {sc.n}, {sc.m}), got {arr.shape}"
            )
        if not np.all(np.isfinite(rows)):
            raise MpcqInputError("`Bd` contains NaN or infinite entries")
        return rows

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
        dataset holds the constant one of :func:`mpcq.data.config.tracking_reference`): another
        ``reference``, or a ``disturbance``, is refused rather than ignored.
        """
        if other.get("disturbance") is not None or set(other) - {"disturbance"}:
            raise MpcqInputError(
                f"a learned policy takes u_prev and reference only, not {', '.join(sorted(other))}"
            )
        if reference is not None:
            expected = self._trained_reference
            refs = np.asarray(reference, dtype=float)
            # the loop hands the same window every step: compare bytes first (np.allclose costs
            # several times a decision)
            same = (
                expected is not None
                and refs.shape == expected.shape
                and refs.tobytes() == self._trained_bytes
            )
            if not same and (
                expected is None or refs.shape[-2:] != expected.shape or not np.allclose(refs, expected)
            ):
                raise MpcqInputError(
                    "this policy was trained on its scenario's default reference; it cannot follow "
                    "another one (solve with the MPC, or train on rows with that reference)"
                )
        if not self.scenario.switching:
            return None
        # docs/design.md §2's default, as MPC.solve's: the first move is measured from u_{-1} = 0
        if u_prev is None:
            u_prev = np.zeros(self.scenario.m, np.int8)
        if count == 1:  # single decisions: each distinct pattern checked once
            raw = np.asarray(u_prev)
            key = (raw.dtype, raw.shape, raw.tobytes())
            checked = self._checked_prev.get(key)
            if checked is None:
                checked = previous_patterns(self.scenario, raw, 1)
                if len(self._checked_prev) < 4096:
                    self._checked_prev[key] = checked
            return checked
        return previous_patterns(self.scenario, u_prev, count)

    @property
    def description(self) -> str:
        """``"surrogate (N=3)"`` or ``"DQN"``: how reports name it."""
        return "DQN" if self.kind == "dqn" else f"{self.kind} (N={self.horizon})"

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        """The label of the best *available* move for one state (pair); ``general`` may hold
        ``u_prev`` (m,), the pattern applied before, for scenarios with switching terms or step
        limits."""
        model = self._model_rows(general.pop("Bd", None), 1) if self.takes_model else None
        # (the previous pattern matters to a switching scenario only; nothing else to check without general)
        up = self._context(1, **general) if general or self.scenario.switching else None
        # one compiled call (mpcq.learn.forward: the support box of the state's features checked
        # inside), the same labels as the numpy path below
        label = compiled_act(
            self, x_qs, x_ref, available, None if up is None else up[0], None if model is None else model[0]
        )
        if label is not None:
            return label
        xq = as_state(x_qs, self._n, "x_qs")[None]
        xr = None if x_ref is None else as_state(x_ref, self._n, "x_ref")[None]
        F = self._features(xq, xr, up, model)  # once: the network's inputs and the support check's
        scores = self.scores(F)[0]
        mask = None if available is None else normalise_mask(available, self.scenario.m)
        blocked = self._unavailable(mask, None if up is None else up[0])
        if blocked is not None:
            scores[blocked] = -np.inf
        label = int(np.argmax(scores))
        if self._box is not None:  # after the act: its inputs are checked by then
            self._note_support(F)
        return label

    def act_batch(self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` is (m,) for all or (B, m) per row;
        ``general`` may hold ``u_prev`` (B, m), the previous patterns where the scenario needs them,
        and ``Bd`` (shared, or (B, N, n, m)) for a policy with the ``Bd`` feature."""
        n, m = self.scenario.n, self.scenario.m
        X = as_states(Xqs, n, "Xqs")
        Xr = None if Xref is None else as_states(Xref, n, "Xref")
        model = self._model_rows(general.pop("Bd", None), len(X)) if self.takes_model else None
        up = self._context(len(X), **general)
        F = self._features(X, Xr, up, model)
        if self._box is not None:
            self._note_support(F)
        scores = self.scores(F)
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
        """Write the checkpoint (``weights.pt`` and ``model.json``) into the folder ``path``."""
        self.meta = write_checkpoint(path, self.layers, self.mean, self.scale, self.meta)
        return Path(path)


def _classifier(ckpt: Checkpoint) -> MLPPolicy:
    """An :class:`MLPPolicy` from a checkpoint whose network scores the scenario's labels."""
    sc = ckpt.scenario
    if ckpt.meta["alphabet"].get("size") is None:
        raise MpcqInputError("a classifier checkpoint without an alphabet; retrain")
    K = len(sc.alphabet())
    if ckpt.layers[-1][0].shape[0] != K:
        raise MpcqInputError(f"the network has {ckpt.layers[-1][0].shape[0]} outputs for {K} directions")
    return MLPPolicy(sc, ckpt.layers, ckpt.mean, ckpt.scale, ckpt.features, ckpt.meta)


register_network("classes", _classifier)
