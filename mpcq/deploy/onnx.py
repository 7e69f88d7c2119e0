"""ONNX export of learned policies, and ONNX files used as policies.

:func:`export_onnx` writes a surrogate, a DQN or a mapped policy (:func:`mpcq.learn.transfer.map_policy`)
as one self-contained ONNX graph: raw states in, the chosen label and the network's scores out.
The feature map (the error, the LTI direction, the nearest quantised direction and its residual),
the standardisation and the channel mask are all inside the graph, so a deployment needs only an
ONNX runtime. :class:`OnnxPolicy` runs such a file with onnxruntime as a
:class:`~mpcq.core.policy.Policy` (``mpcq.load_policy("model.onnx")``), and :func:`check_export`
measures its agreement with the Python policy.

ONNX export
-----------
``mpcq export MODEL --format onnx --out FILE`` (default ``MODEL/model.onnx``) writes the policy
folder ``MODEL`` as one ONNX graph (opset 17 by default, ``--opset`` from 13; IR version the
lowest that opset allows). Inputs, batch size ``B`` free:

* ``x_qs``, ``x_ref``: float32 (B, n), the quantised state and the state of the system to emulate
  (``x_ref`` is absent for a tracking scenario's policy, whose features do not use it);
* ``available``: float32 0/1 (B, m), or (1, m) for one mask over the batch: the channels
  available at this step (all ones without dropout; the input is absent with ``--no-mask``);
* ``u_prev``: float32 (B, m), the pattern applied at the previous step, only for scenarios with
  switching terms or step limits (feed zeros for the first step).

Outputs: ``label`` int64 (B,), the alphabet index of the chosen move (an available one: a label
needing a dropped channel, or breaking a step limit from ``u_prev``, is never chosen), and
``logits`` float32 (B, K), the network's raw scores (no mask applied). The arithmetic inside is
float64 (``--precision float32`` for runtimes without it), so the labels are the Python policy's.
The model's metadata (``schema`` ``mpcq-onnx/1``) names the scenario (with its fingerprint), the
features, the label set (with the directions and patterns of every label), the policy kind and
horizon, and the checkpoint it came from. From Python, without mpcq::

    import numpy as np, onnxruntime as ort
    sess = ort.InferenceSession("model.onnx", providers=["CPUExecutionProvider"])
    label, logits = sess.run(None, {"x_qs": np.array([[0.9, 0.0]], np.float32),
                                    "x_ref": np.array([[1.0, 0.0]], np.float32),
                                    "available": np.array([[1, 1, 0, 1]], np.float32)})

or ``mpcq.load_policy("model.onnx").act(x_qs, x_ref, available)``.

Examples
--------
>>> import numpy as np, torch, mpcq
>>> from mpcq.learn.network import build_network
>>> from mpcq.learn.rl.dqn import q_policy
>>> from mpcq.deploy.onnx import OnnxPolicy, export_onnx
>>> sc = mpcq.load_scenario("paper")
>>> _ = torch.manual_seed(0)
>>> dqn = q_policy(build_network(4, [16], len(sc.alphabet())), sc, 16)
>>> import tempfile, pathlib
>>> path = export_onnx(dqn, pathlib.Path(tempfile.mkdtemp()) / "dqn.onnx")
>>> onnx_dqn = OnnxPolicy(path)
>>> onnx_dqn.kind, onnx_dqn.act([0.9, 0.0], [1.0, 0.0]) == dqn.act([0.9, 0.0], [1.0, 0.0])
('dqn', True)
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import mpcq
from mpcq.common.checks import as_state, as_states, batch_masks, normalise_mask
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.alphabet import all_patterns
from mpcq.core.labels import previous_patterns
from mpcq.core.loading import load_scenario
from mpcq.core.policy import LabelPolicy, PatternPolicy, Policy
from mpcq.core.scenario import Scenario
from mpcq.learn.checkpoint import register_policy_format
from mpcq.learn.forward import ForwardPlan, forward_plan
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.transfer import MappedPolicy, output_permutation

__all__ = [
    "DEFAULT_OPSET",
    "MIN_OPSET",
    "PRECISIONS",
    "SCHEMA",
    "OnnxPolicy",
    "check_export",
    "export_onnx",
    "label_supports",
    "load_onnx_policy",
]

SCHEMA = "mpcq-onnx/1"
DEFAULT_OPSET = 17
#: Unsqueeze, ReduceSum with axes as an input, ArgMin/ArgMax select_last_index
MIN_OPSET = 13
PRECISIONS = ("float64", "float32")
OUTPUTS = ("label", "logits")


def _onnx():
    try:
        import onnx
    except ImportError:
        raise MpcqInputError("ONNX export needs the onnx package: pip install 'mpcq[export]'") from None
    return onnx


def _ort():
    try:
        import onnxruntime
    except ImportError:
        raise MpcqInputError("running an ONNX policy needs onnxruntime: pip install 'mpcq[export]'") from None
    return onnxruntime


# ---------------------------------------------------------------------- tables
def label_supports(sc: Scenario) -> tuple[np.ndarray, list[list[int]]]:
    """The channel sets each label can be applied with: ``(supports (S, m) bool, per_label)``.

    ``per_label[k]`` lists the rows of ``supports`` (the minimal channel sets of label ``k``'s
    patterns): label ``k`` is available under a mask exactly when one of them lies within the
    available channels, the rule of :meth:`~mpcq.core.alphabet.Alphabet.restrict` (a direction stays
    reachable when *some* pattern of it avoids the dropped channels, not only its cheapest one).
    """
    al, m = sc.alphabet(), sc.m
    pats = all_patterns(m, al.levels)
    codes = (pats != 0).astype(np.int64) @ (1 << np.arange(m, dtype=np.int64))  # channel set as bits
    pairs = np.unique(np.asarray(al.label_of_pattern(pats), np.int64) * (1 << m) + codes)
    label_of, code_of = np.divmod(pairs, 1 << m)
    rows: dict[int, int] = {}
    per_label: list[list[int]] = []
    for sets in np.split(code_of, np.flatnonzero(np.diff(label_of)) + 1):  # sorted by label
        minimal = [c for c in sets.tolist() if not any(o != c and o & c == o for o in sets.tolist())]
        per_label.append([rows.setdefault(c, len(rows)) for c in minimal])
    table = np.array(list(rows), dtype=np.int64)
    return ((table[:, None] >> np.arange(m)) & 1).astype(bool), per_label


# ---------------------------------------------------------------------- graph building
class _Graph:
    """A growing ONNX graph: constants, nodes with generated names, opset-dependent forms."""

    def __init__(self, opset: int, precision: str) -> None:
        onnx = _onnx()
        self.helper, self.TP = onnx.helper, onnx.TensorProto
        self.opset = opset
        self.dtype = np.float64 if precision == "float64" else np.float32
        self.T = self.TP.DOUBLE if precision == "float64" else self.TP.FLOAT
        self.nodes: list = []
        self.initializers: list = []
        self._count = 0

    def _name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def const(self, array: Any, stem: str = "c", dtype: Any = None) -> str:
        from onnx import numpy_helper

        name = self._name(stem)
        arr = np.asarray(array, dtype=dtype or self.dtype)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs: Any) -> str:
        name = out or self._name(op_type.lower())
        self.nodes.append(self.helper.make_node(op_type, list(inputs), [name], **attrs))
        return name

    def axes(self, *axes: int) -> str:
        return self.const(np.array(axes, np.int64), "axes", np.int64)

    def reduce(self, op_type: str, x: str, axis: int) -> str:
        # ReduceSum takes its axes as an input from opset 13, the other reductions from 18
        if op_type == "ReduceSum" or self.opset >= 18:
            return self.op(op_type, x, self.axes(axis), keepdims=0)
        return self.op(op_type, x, axes=[axis], keepdims=0)

    # ------------------------------------------------------------------ pieces
    def mlp(self, plan: ForwardPlan, z: str, u_prev: str | None) -> str:
        """Raw scores (B, K) in the working precision from ``z`` (B, 2n) (and ``u_prev``)."""
        h = self.op("Add", self.op("MatMul", z, self.const(plan.Wz, "Wz")), self.const(plan.b1, "b1"))
        if plan.grid:
            idx = self.nearest(self.op("MatMul", z, self.const(plan.S, "S")), plan.dirs, None, "dirs")
            h = self.op("Add", h, self.op("Gather", self.const(plan.Dq, "Dq"), idx, axis=0))
        if plan.Wu is not None:
            h = self.op("Add", h, self.op("MatMul", u_prev, self.const(plan.Wu, "Wu")))
        for Wt, b in plan.rest:
            h = self.op("Add", self.op("MatMul", self.op("Relu", h), self.const(Wt, "W")), self.const(b, "b"))
        return h

    def nearest(self, vectors: str, table: np.ndarray, blocked: str | None, stem: str) -> str:
        """Row (B,) of ``table`` nearest each vector: squared distances, the first minimum (as
        numpy's argmin), rows where ``blocked`` never."""
        diff = self.op("Sub", self.op("Unsqueeze", vectors, self.axes(1)), self.const(table[None], stem))
        dist = self.reduce("ReduceSum", self.op("Mul", diff, diff), 2)
        if blocked is not None:
            dist = self.op("Where", blocked, self.const(np.inf, "inf"), dist)
        return self.op("ArgMin", dist, axis=1, keepdims=0, select_last_index=0)

    def argmax(self, scores: str, blocked: str | None, out: str | None = None) -> str:
        if blocked is not None:
            scores = self.op("Where", blocked, self.const(-np.inf, "minus_inf"), scores)
        return self.op("ArgMax", scores, axis=1, keepdims=0, select_last_index=0, out=out)

    def unavailable(self, sc: Scenario, available: str) -> str:
        """Bool (B, K): labels none of whose channel sets lies within the available channels."""
        supports, per_label = label_supports(sc)
        miss = self.op("Sub", self.const(1.0, "one", np.float32), available)
        need = self.op("MatMul", miss, self.const(supports.T, "supports", np.float32))
        ok = self.op("Cast", self.op("Less", need, self.const(0.5, "half", np.float32)), to=self.TP.FLOAT)
        if all(idx == [k] for k, idx in enumerate(per_label)):
            reachable = ok  # one channel set per label, in label order (a pattern label set)
        else:
            width = max(len(idx) for idx in per_label)
            index = np.array([idx + idx[:1] * (width - len(idx)) for idx in per_label], np.int64)
            gathered = self.op("Gather", ok, self.const(index, "label_supports", np.int64), axis=1)
            reachable = self.reduce("ReduceMax", gathered, 2)
        return self.op("Less", reachable, self.const(0.5, "half", np.float32))

    def step_blocked(self, sc: Scenario, u_prev: str) -> str:
        """Bool (B, K): pattern labels a step from ``u_prev`` cannot reach (``|Δu| > max_step``)."""
        pats = sc.alphabet().patterns.astype(np.float32)
        delta = self.op(
            "Abs",
            self.op(
                "Sub",
                self.op("Unsqueeze", u_prev, self.axes(1)),
                self.const(pats[None], "patterns", np.float32),
            ),
        )
        over = self.op(
            "Greater",
            delta,
            self.const(np.asarray(sc.max_step, np.float32)[None, None], "max_step", np.float32),
        )
        worst = self.reduce("ReduceMax", self.op("Cast", over, to=self.TP.FLOAT), 2)
        return self.op("Greater", worst, self.const(0.5, "half", np.float32))

    def either(self, a: str | None, b: str | None) -> str | None:
        if a is None or b is None:
            return a or b
        return self.op("Or", a, b)


# ---------------------------------------------------------------------- export
#: what exports: a learned network, or one mapped to another system through O
Exportable = MLPPolicy | MappedPolicy


def _plan_of(policy: PatternPolicy, what: str) -> ForwardPlan:
    if not isinstance(policy, MLPPolicy):
        raise MpcqInputError(
            f"{what} is a {type(policy).__name__}, not a learned network: only surrogates, DQNs and "
            "mapped ones export to ONNX (the exact MPC: `mpcq codegen`)"
        )
    plan = forward_plan(policy)
    if plan is None or plan.Wb is not None:  # the graph has no input for the step's model yet
        raise MpcqInputError(f"the features {policy.features} of {what} have no ONNX form in this mpcq")
    return plan


def _mapped_parts(policy: MappedPolicy) -> tuple[MLPPolicy, np.ndarray, np.ndarray]:
    """``(source, T, perm)`` of a mapped policy the graph reproduces exactly, else one clear error."""
    if not policy.check.exact_snap:
        raise MpcqInputError(
            "this mapped policy rounds O·d to the nearest target direction (O does not map the "
            "alphabet onto the target's), which has no label permutation; export the source policy"
        )
    source = policy.source
    if source.scenario.switching or policy.scenario.switching:
        raise MpcqInputError("a mapped policy on a scenario with switching terms has no ONNX form")
    n = policy.scenario.n
    T = np.zeros((2 * n, 2 * n))
    T[:n, :n] = T[n:, n:] = policy.O_inv.T  # z_src = [O⁻¹ z_qs, O⁻¹ z_ref] = z @ T
    perm, exact = output_permutation(source.scenario, policy.O, policy.scenario)
    if not exact:  # pragma: no cover - exact_snap implies it
        raise MpcqInputError("O does not map the source alphabet onto the target's")
    return source, T, perm


def _metadata(policy: Exportable, opset: int, precision: str, inputs: list[str], provenance: dict) -> dict:
    sc = policy.scenario
    al = sc.alphabet()
    source = policy.source if isinstance(policy, MappedPolicy) else None
    network = source or policy
    meta, features = network.meta, network.features
    props = {
        "schema": SCHEMA,
        "kind": policy.kind,
        "horizon": str(policy.horizon),
        "scenario": json.dumps(sc.to_dict()),
        "scenario_name": sc.name,
        "scenario_fingerprint": sc.fingerprint,
        "features": json.dumps(list(features)),
        "label_set": "patterns" if sc.switching else "directions",
        "labels": json.dumps({"directions": al.directions.tolist(), "patterns": al.patterns.tolist()}),
        "inputs": json.dumps(inputs),
        "outputs": json.dumps(list(OUTPUTS)),
        "opset": str(opset),
        "precision": precision,
        "mpcq_version": mpcq.__version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "source_weights_sha256": str(meta.get("weights_sha256", "")),
        "source_checkpoint_kind": str(meta.get("kind", "")),
    }
    if source is not None:
        props["transfer"] = json.dumps(
            {
                "O": policy.O.tolist(),
                "source_scenario": source.scenario.to_dict(),
                # the graph snaps to the exact nearest available direction, what both mappers find
                "mapper": policy.nearest.mapper,
                **policy.check.to_dict(),
            }
        )
    props.update({key: str(value) for key, value in provenance.items()})
    return props


def build_model(
    policy: Exportable,
    *,
    opset: int = DEFAULT_OPSET,
    precision: str = "float64",
    mask: bool = True,
    provenance: dict | None = None,
):
    """The checked ``onnx.ModelProto`` of a policy (see :func:`export_onnx`)."""
    onnx = _onnx()
    if not isinstance(opset, int) or not MIN_OPSET <= opset <= onnx.defs.onnx_opset_version():
        raise MpcqInputError(
            f"opset must be an integer from {MIN_OPSET} to {onnx.defs.onnx_opset_version()} "
            f"(this onnx's newest), got {opset!r}"
        )
    if precision not in PRECISIONS:
        raise MpcqInputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")

    mapped = isinstance(policy, MappedPolicy)
    if mapped:
        source, T, perm = _mapped_parts(policy)
        plan = _plan_of(source, "the mapped policy's source").transformed(T)
        fmap = source._features
    else:
        plan = _plan_of(policy, "this policy")
        fmap = policy._features
    sc = policy.scenario
    n, m = sc.n, sc.m
    g = _Graph(opset, precision)
    F32 = g.TP.FLOAT
    uses_ref = fmap.uses_x_ref
    takes_u = plan.Wu is not None or sc.max_step is not None
    graph_inputs = [g.helper.make_tensor_value_info("x_qs", F32, ["batch", n])]
    if uses_ref:
        graph_inputs.append(g.helper.make_tensor_value_info("x_ref", F32, ["batch", n]))
    if mask:
        # (1, m) broadcasts one mask over the batch; not an overridable initializer, which would
        # make it optional but has onnxruntime warn on every session
        graph_inputs.append(g.helper.make_tensor_value_info("available", F32, ["mask_batch", m]))
    if takes_u:
        graph_inputs.append(g.helper.make_tensor_value_info("u_prev", F32, ["batch", m]))
    xq = g.op("Cast", "x_qs", to=g.T)
    if uses_ref:
        z = g.op("Concat", xq, g.op("Cast", "x_ref", to=g.T), axis=1)
    else:  # the x_ref rows of the plan are zero: drop them with the input
        if np.any(plan.Wz[n:]) or np.any(plan.S[n:]):  # pragma: no cover - FeatureMap guarantees it
            raise MpcqInputError("the features use x_ref although the feature map says they do not")
        plan = ForwardPlan(plan.Wz[:n], plan.S[:n], plan.dirs, plan.Dq, plan.b1, plan.rest, plan.Wu)
        z = xq
    u = g.op("Cast", "u_prev", to=g.T) if plan.Wu is not None else None
    scores = g.mlp(plan, z, u)
    if mapped:
        src_blocked = (
            g.unavailable(source.scenario, "available")
            if mask and policy.check.channels == "mapped"
            else None
        )
        src_label = g.argmax(scores, src_blocked)
        moved = g.op(
            "Gather", g.const(source.scenario.alphabet().directions @ policy.O.T, "moved"), src_label, axis=0
        )
        tgt_blocked = g.unavailable(sc, "available") if mask else None
        label = g.nearest(moved, sc.alphabet().directions, tgt_blocked, "target_dirs")
        g.op("Identity", label, out="label")
        scores = g.op("Gather", scores, g.const(perm, "perm", np.int64), axis=1)
    else:
        blocked = g.unavailable(sc, "available") if mask else None
        if sc.max_step is not None:
            blocked = g.either(blocked, g.step_blocked(sc, "u_prev"))
        g.argmax(scores, blocked, out="label")
    g.op("Cast", scores, to=F32, out="logits")
    K = len(sc.alphabet())
    outputs = [
        g.helper.make_tensor_value_info("label", g.TP.INT64, ["batch"]),
        g.helper.make_tensor_value_info("logits", F32, ["batch", K]),
    ]
    names = [vi.name for vi in graph_inputs]
    graph = g.helper.make_graph(
        g.nodes, f"mpcq_{policy.kind}_{sc.name}", graph_inputs, outputs, g.initializers
    )
    opset_id = g.helper.make_opsetid("", opset)
    model = g.helper.make_model(
        graph,
        opset_imports=[opset_id],
        producer_name="mpcq",
        ir_version=g.helper.find_min_ir_version_for([opset_id]),
        doc_string=f"mpcq {policy.kind} policy for scenario {sc.name}: label and logits from raw states",
    )
    g.helper.set_model_props(model, _metadata(policy, opset, precision, names, provenance or {}))
    onnx.checker.check_model(model, full_check=True)
    return model


def export_onnx(
    policy: Exportable,
    path: str | Path,
    *,
    opset: int = DEFAULT_OPSET,
    precision: str = "float64",
    mask: bool = True,
    provenance: dict | None = None,
) -> Path:
    """Write ``policy`` (a surrogate, a DQN or a mapped one) as one self-contained ONNX graph.

    Parameters
    ----------
    policy : MLPPolicy or MappedPolicy
    path : str or Path
        The ``.onnx`` file, written atomically.
    opset : int
        ONNX opset (13 up to the installed onnx's newest; default 17).
    precision : {"float64", "float32"}
        The arithmetic inside the graph (inputs and ``logits`` are float32 either way); float64
        gives the Python policy's labels.
    mask : bool
        Give the graph the ``available`` input (the channel mask of each step).
    provenance : dict, optional
        Extra metadata entries (e.g. ``{"source": "surrogates/paper-N3-default"}``).

    Returns
    -------
    Path
        ``path``. The graph passes ``onnx.checker`` (full check) before it is written; a mapped
        policy whose ``O`` does not map the alphabet onto the target's is refused in one line.
    """
    model = build_model(policy, opset=opset, precision=precision, mask=mask, provenance=provenance)
    path = Path(path)
    if path.is_dir():
        raise MpcqInputError(f"{path} is a folder; give the .onnx file to write, e.g. {path / 'model.onnx'}")
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(model.SerializeToString())
    except OSError as err:
        raise MpcqInputError(f"cannot write {path}: {err.strerror or err}") from None
    return path


# ---------------------------------------------------------------------- ONNX files as policies
class OnnxPolicy(LabelPolicy):
    """An exported ONNX file used as a :class:`~mpcq.core.policy.Policy`, run by onnxruntime.

    Attributes
    ----------
    scenario : Scenario
        Rebuilt from the file's metadata (its fingerprint checked).
    kind : str
    horizon : int
    features : list of str
    meta : dict
        The file's metadata entries (JSON ones decoded).
    path : Path
    """

    def __init__(self, path: str | Path) -> None:
        ort = _ort()
        self.path = Path(path)
        if not self.path.is_file():
            raise MpcqInputError(
                f"{self.path} does not exist; write one with `mpcq export MODEL --format onnx`"
            )
        try:
            self._session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own types for a bad file
            raise MpcqInputError(f"{self.path} is not a readable ONNX model ({type(err).__name__})") from None
        props = dict(self._session.get_modelmeta().custom_metadata_map)
        if props.get("schema") != SCHEMA:
            raise MpcqInputError(
                f"{self.path} has schema {props.get('schema')!r}, this mpcq reads {SCHEMA!r}; "
                "export it with `mpcq export`"
            )
        try:
            self.scenario = Scenario.from_dict(json.loads(props["scenario"]))
            self.features = json.loads(props["features"])
            self._inputs = json.loads(props["inputs"])
            self.kind, self.horizon = props["kind"], int(props["horizon"])
        except (KeyError, ValueError) as err:
            raise MpcqInputError(
                f"{self.path}: its mpcq metadata is incomplete ({err}); re-export it"
            ) from None
        if self.scenario.fingerprint != props.get("scenario_fingerprint"):
            raise MpcqInputError(f"{self.path}: its scenario does not match its fingerprint; re-export it")
        self.meta = {key: _decoded(value) for key, value in props.items()}

    #: the graph's outputs are the scenario's labels
    has_labels = True

    @property
    def description(self) -> str:
        """``"surrogate (N=3)"`` or ``"DQN"``, as the policy it was exported from."""
        return "DQN" if self.kind == "dqn" else f"{self.kind} (N={self.horizon})"

    def __repr__(self) -> str:
        return f"OnnxPolicy({self.kind}, {self.scenario.name!r}, {str(self.path)!r})"

    def _feeds(self, Xqs: Any, Xref: Any, available: Any, u_prev: Any) -> dict:
        sc = self.scenario
        n, m = sc.n, sc.m
        X = as_states(Xqs, n, "Xqs")
        feeds = {"x_qs": X.astype(np.float32)}
        if "x_ref" in self._inputs:
            if Xref is None:
                raise MpcqInputError("this policy needs x_ref (the state of the system to emulate)")
            feeds["x_ref"] = as_states(Xref, n, "Xref").astype(np.float32)
        masks = batch_masks(available, len(X), m)
        if masks is not None and "available" not in self._inputs:
            raise MpcqInputError(f"{self.path} was exported without the channel mask (`mask=False`)")
        if "available" in self._inputs:
            feeds["available"] = np.ones((1, m), np.float32) if masks is None else masks.astype(np.float32)
        if "u_prev" in self._inputs:
            up = np.zeros((len(X), m)) if u_prev is None else previous_patterns(sc, u_prev, len(X))
            feeds["u_prev"] = np.asarray(up, np.float32)
        return feeds

    def run(
        self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(label (B,), logits (B, K))`` of the graph for states (B, n)."""
        if general.get("reference") is not None:
            raise MpcqInputError("an ONNX policy follows its training reference; it takes no reference")
        general.pop("reference", None)
        other = set(general) - {"u_prev"}
        if other:
            raise MpcqInputError(f"an ONNX policy takes u_prev only, not {', '.join(sorted(other))}")
        label, logits = self._session.run(
            list(OUTPUTS), self._feeds(Xqs, Xref, available, general.get("u_prev"))
        )
        return label.astype(np.int64), logits

    def act_batch(self, Xqs: Any, Xref: Any = None, available: Any = None, **general: Any) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` (m,) or (B, m); ``u_prev`` (m,) or (B, m)."""
        return self.run(Xqs, Xref, available, **general)[0]

    def act(self, x_qs: Any, x_ref: Any = None, available: Any = None, **general: Any) -> int:
        """The label of the chosen available move for one state (pair)."""
        n = self.scenario.n
        xq = as_state(x_qs, n, "x_qs")[None]
        xr = None if x_ref is None else as_state(x_ref, n, "x_ref")[None]
        mask = None if available is None else normalise_mask(available, self.scenario.m)
        up = general.pop("u_prev", None)
        if up is not None:
            general["u_prev"] = np.asarray(up)[None] if np.ndim(up) == 1 else up
        return int(self.act_batch(xq, xr, mask, **general)[0])

    def logits(self, x_qs: np.ndarray, x_ref: np.ndarray | None = None, **general: Any) -> np.ndarray:
        """Raw scores (B, K) float32 for states (B, n) (``u_prev`` (B, m) where the file takes it)."""
        return self.run(x_qs, x_ref, **general)[1]


def _decoded(value: str) -> Any:
    if value[:1] in "[{":
        try:
            return json.loads(value)
        except ValueError:
            return value
    return value


def load_onnx_policy(
    path: str | Path, scenario: Scenario | str | None = None, kinds: tuple[str, ...] = ("surrogate", "dqn")
) -> OnnxPolicy:
    """:class:`OnnxPolicy` of ``path``, refused (one line) when its kind is not in ``kinds`` or its
    scenario is not ``scenario`` (what :func:`mpcq.learn.checkpoint.load_policy` checks for a folder)."""
    policy = OnnxPolicy(path)
    if policy.kind not in kinds:
        raise MpcqInputError(f"{path} is a {policy.kind} policy, not a {' or '.join(kinds)}")
    if scenario is not None:
        expected = load_scenario(scenario)
        if expected.fingerprint != policy.scenario.fingerprint:
            raise MpcqInputError(
                f"{path} was exported for scenario '{policy.scenario.name}', not '{expected.name}' "
                "(their matrices differ)"
            )
    return policy


register_policy_format("onnx", lambda path: path.suffix == ".onnx", load_onnx_policy)


# ---------------------------------------------------------------------- agreement
def check_export(
    policy: Policy,
    onnx_path: str | Path,
    *,
    states: int = 2000,
    seed: int = 0,
    X: Any = None,
    Xr: Any = None,
) -> dict:
    """How often the ONNX file picks the Python policy's label: on ``X, Xr`` (default ``states``
    seeded random states around the unit disk), once with all channels and once with a random
    channel mask per row (where the file takes masks).

    The states are rounded to float32 first, as the graph's inputs are, so the two sides decide
    the same inputs. Returns ``{"states", "agreement", "masked_agreement", "seed"}``.
    """
    onnx_policy = onnx_path if isinstance(onnx_path, OnnxPolicy) else OnnxPolicy(onnx_path)
    sc = policy.scenario
    rng = np.random.default_rng(seed)
    if X is None:
        X = rng.uniform(-1, 1, (states, sc.n))
        Xr = X + rng.normal(scale=0.05, size=X.shape)
    X = np.asarray(X, np.float32).astype(float)
    Xr = None if Xr is None else np.asarray(Xr, np.float32).astype(float)
    general = {}
    if "u_prev" in onnx_policy._inputs:
        general["u_prev"] = sc.alphabet().patterns[rng.integers(0, len(sc.alphabet()), len(X))]
    out = {"states": len(X), "seed": seed}
    out["agreement"] = float(
        np.mean(policy.act_batch(X, Xr, **general) == onnx_policy.act_batch(X, Xr, **general))
    )
    if "available" in onnx_policy._inputs:
        masks = rng.random((len(X), sc.m)) > 0.3
        want = policy.act_batch(X, Xr, available=masks, **general)
        out["masked_agreement"] = float(
            np.mean(want == onnx_policy.act_batch(X, Xr, available=masks, **general))
        )
    return out
