"""Learned surrogates of the MPC law: a dense classifier over the direction alphabet.

Training (:func:`train_surrogate`) uses PyTorch; inference (:class:`SurrogatePolicy`) runs the same
weights in numpy (float64), so a single decision pays no torch overhead and ``act`` and
``act_batch`` share one code path. A checkpoint is a folder with ``weights.pt`` (a torch state dict,
loaded with ``weights_only=True``) and ``model.json`` (everything else; see surrogates/README.md).

Examples
--------
>>> import numpy as np
>>> from mpcq.surrogate import compute_features, default_features
>>> import mpcq
>>> sc = mpcq.load_scenario("paper")
>>> default_features(sc)
['e', 'v', 'qdir', 'qres']
>>> compute_features(["e", "v"], sc, np.array([[0.9, 0.0]]), np.array([[1.0, 0.0]])).shape
(1, 4)
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.alphabet import normalise_mask
from mpcq.checks import as_state, as_states, batch_masks, mask_groups
from mpcq.errors import MpcqInputError
from mpcq.io import atomic_path
from mpcq.scenario import Scenario, load_scenario

CHECKPOINT_VERSION = 1
WEIGHTS_FILE, META_FILE = "weights.pt", "model.json"

#: Features a policy can use, each a function of (scenario, x_qs, x_ref) over a batch.
FEATURE_DEFINITIONS = {
    "e": "x_ref - x_qs (the emulation error)",
    "v": "(Phi - I) x_ref / h (the direction of the system to emulate)",
    "x_qs": "the quantised state",
    "x_ref": "the state of the system to emulate",
    "qdir": "the alphabet direction nearest the step that would cancel the next error, "
    "(Phi x_ref - Ad x_qs), divided by h (the quantised direction)",
    "qres": "(Phi x_ref - Ad x_qs) / h - qdir (where that step lies within its direction's cell)",
}


def default_features(sc: Scenario) -> list[str]:
    """``[e, v, qdir, qres]``, plus ``x_qs`` unless ``Ad = I``.

    With ``Ad = I`` the error obeys ``e_{j+1} = e_j − h Φ^j v − d_j``: the MPC's decision is a
    function of ``(e, v)`` alone; otherwise the drift ``(Ad − Φ) Φ^j x_ref`` needs a state too. The
    quantised direction ``qdir`` and its residual ``qres`` are functions of those; they tell the
    network where the state lies relative to the direction grid (measured on ``paper``: test
    accuracy 99.2–99.5 % with them, 98.1–98.6 % with ``[e, v]`` alone).
    """
    base = ["e", "v"] if np.allclose(sc.Ad, np.eye(sc.n), atol=1e-12) else ["e", "v", "x_qs"]
    return [*base, "qdir", "qres"]


class FeatureMap:
    """The features ``names`` of a scenario as one function of batched states (B, n) -> (B, F).

    Built once per policy. Every feature but the quantised ones is linear in ``z = [x_qs, x_ref]``,
    so they come from one matrix product (with the step ``Φ x_ref − Ad x_qs`` that ``qdir`` and
    ``qres`` need); the nearest direction is a brute-force search over small alphabets.
    """

    def __init__(self, names: list[str], sc: Scenario) -> None:
        unknown = [name for name in names if name not in FEATURE_DEFINITIONS]
        if unknown:
            raise MpcqInputError(
                f"unknown feature '{unknown[0]}'; choose from {', '.join(FEATURE_DEFINITIONS)}"
            )
        n = sc.n
        eye, zero = np.eye(n), np.zeros((n, n))
        linear = {  # feature = [x_qs, x_ref] @ matrix.T
            "e": np.hstack([-eye, eye]),
            "v": np.hstack([zero, (sc.Phi - eye) / sc.h]),
            "x_qs": np.hstack([eye, zero]),
            "x_ref": np.hstack([zero, eye]),
        }
        self.names = list(names)
        self._sc = sc
        self._n = n
        self._grid = any(name in ("qdir", "qres") for name in names)
        rows = [linear[name] for name in names if name in linear]
        if self._grid:
            rows.append(np.hstack([-sc.Ad, sc.Phi]))  # the step Φ x_ref − Ad x_qs
            self._dirs = sc.alphabet().directions
        self._matrix = np.vstack(rows).T.copy()
        # column order of the output, as blocks of n: linear features in order, then qdir/qres
        self._order = [name for name in names if name in linear]

    def _nearest(self, step: np.ndarray) -> np.ndarray:
        if len(self._dirs) > 256 or len(step) > 4096:
            return self._dirs[self._sc.alphabet().nearest(step)]
        dist = ((step[:, None, :] - self._dirs[None, :, :]) ** 2).sum(axis=2)
        return self._dirs[np.argmin(dist, axis=1)]

    def __call__(self, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        lin = np.concatenate([x_qs, x_ref], axis=1) @ self._matrix
        if not self._grid:
            return lin
        n = self._n
        step = lin[:, -n:]
        nearest = self._nearest(step)
        blocks = {name: lin[:, i * n : (i + 1) * n] for i, name in enumerate(self._order)}
        blocks["qdir"] = nearest / self._sc.h
        blocks["qres"] = (step - nearest) / self._sc.h
        return np.concatenate([blocks[name] for name in self.names], axis=1)


def compute_features(names: list[str], sc: Scenario, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """The feature matrix (B, F) for states (B, n)."""
    return FeatureMap(names, sc)(x_qs, x_ref)


#: Architectures: hidden widths and the training schedule that goes with them.
ARCHITECTURES: dict[str, dict[str, Any]] = {
    # the paper's network: three hidden layers of 1200 units, 20 epochs, trained on the rows as given
    "paper": dict(hidden=[1200, 1200, 1200], epochs=20, lr=1e-3, batch=128, symmetry=False),
    "default": dict(hidden=[128, 128], epochs=120, lr=3e-3, batch=128),
}


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of :func:`train_surrogate`; ``None`` takes the architecture's value."""

    arch: str = "default"  #: key of ARCHITECTURES
    epochs: int | None = None  #: passes over the training rows
    lr: float | None = None  #: Adam learning rate (cosine-annealed to zero over the epochs)
    batch: int | None = None  #: minibatch size
    weight_decay: float = 0.0  #: Adam weight decay
    val_fraction: float = 0.15  #: fraction of *trajectories* held out for validation
    patience: int = 30  #: epochs without a better validation accuracy before stopping early
    seed: int = 0  #: seeds the split, the initialisation and the minibatch order
    symmetry: bool | None = None  #: also train on the exact mirrors (x_qs, x_ref) -> (-x_qs, -x_ref)
    features: list[str] | None = None  #: default: default_features(scenario)
    threads: int = 2  #: torch CPU threads

    def resolved(self) -> dict[str, Any]:
        if self.arch not in ARCHITECTURES:
            raise MpcqInputError(f"unknown architecture '{self.arch}'; choose {', '.join(ARCHITECTURES)}")
        base = ARCHITECTURES[self.arch]
        out = asdict(self)
        for key in ("epochs", "lr", "batch"):
            if out[key] is None:
                out[key] = base[key]
        if out["symmetry"] is None:
            out["symmetry"] = base.get("symmetry", True)
        out["hidden"] = list(base["hidden"])
        if out["epochs"] < 1 or out["batch"] < 1 or not out["lr"] > 0:
            raise MpcqInputError("epochs and batch must be >= 1 and lr > 0")
        if not 0.0 < self.val_fraction < 0.9:
            raise MpcqInputError(f"val_fraction must be in (0, 0.9), got {self.val_fraction}")
        return out


def mirror_labels(sc: Scenario) -> np.ndarray:
    """``perm[k]``: the label of ``−d_k`` (the alphabet is symmetric because the patterns are)."""
    al = sc.alphabet()
    return al.nearest(-al.directions)


# ---------------------------------------------------------------------- the policy
class SurrogatePolicy:
    """A trained classifier used as a policy (numpy inference, masked to available directions).

    Attributes
    ----------
    scenario : Scenario
    horizon : int
        The MPC horizon whose law it learned.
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
        self.scenario = scenario
        self.layers = [(np.asarray(W, float), np.asarray(b, float)) for W, b in layers]
        self.mean = np.asarray(mean, float)
        self.scale = np.asarray(scale, float)
        self.features = list(features)
        self.meta = meta
        self.horizon = int(meta.get("horizon", 0))
        self._masks: dict[bytes, np.ndarray] = {}
        self._features = FeatureMap(self.features, scenario)
        self._n = scenario.n
        # inference folds the standardisation into the first layer: W (x - mean) / scale + b
        W1, b1 = self.layers[0]
        self._first = ((W1 / self.scale).T.copy(), b1 - (W1 / self.scale) @ self.mean)
        self._rest = [(W.T.copy(), b) for W, b in self.layers[1:]]

    def __repr__(self) -> str:
        hidden = [W.shape[0] for W, _ in self.layers[:-1]]
        return f"SurrogatePolicy({self.scenario.name!r}, N={self.horizon}, hidden={hidden})"

    def logits(self, x_qs: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """Raw scores (B, K) for states (B, n)."""
        Wt, b = self._first
        h = self._features(x_qs, x_ref) @ Wt + b
        for Wt, b in self._rest:
            h = np.maximum(h, 0.0) @ Wt + b
        return h

    def _unavailable(self, mask: np.ndarray | None) -> np.ndarray | None:
        if mask is None:
            return None
        key = mask.tobytes()
        if key not in self._masks:
            blocked = np.ones(len(self.scenario.alphabet()), bool)
            blocked[self.scenario.alphabet(mask).labels] = False
            self._masks[key] = blocked
        return self._masks[key]

    def act(self, x_qs: Any, x_ref: Any, available: Any = None) -> int:
        """The label of the best *available* direction for one state pair."""
        xq = as_state(x_qs, self._n, "x_qs")[None]
        xr = as_state(x_ref, self._n, "x_ref")[None]
        scores = self.logits(xq, xr)[0]
        if available is not None:
            mask = normalise_mask(available, self.scenario.m)
            if mask is not None:
                scores[self._unavailable(mask)] = -np.inf
        return int(np.argmax(scores))

    def act_batch(self, Xqs: Any, Xref: Any, available: Any = None) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` is (m,) for all or (B, m) per row."""
        n, m = self.scenario.n, self.scenario.m
        X, Xr = as_states(Xqs, n, "Xqs"), as_states(Xref, n, "Xref")
        scores = self.logits(X, Xr)
        masks = batch_masks(available, len(X), m)
        if masks is not None:
            for mask, rows in mask_groups(masks):
                scores[np.ix_(rows, self._unavailable(mask))] = -np.inf
        return np.argmax(scores, axis=1)

    def torch_module(self):
        """The same network as a torch module (float32), e.g. for batched GPU-free inference."""
        import torch

        net = build_network(
            self.layers[0][0].shape[1], [W.shape[0] for W, _ in self.layers[:-1]], self.layers[-1][0].shape[0]
        )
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
        meta = dict(self.meta)
        meta["weights_sha256"] = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
        with atomic_path(path / META_FILE) as tmp:
            tmp.write_text(json.dumps(meta, indent=1))
        self.meta = meta
        return path


def network_layers(net) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (weight, bias) pairs of a ``torch.nn.Sequential`` MLP as float64 arrays."""
    import torch

    linears = [mod for mod in net if isinstance(mod, torch.nn.Linear)]
    return [(lin.weight.detach().double().numpy(), lin.bias.detach().double().numpy()) for lin in linears]


def checkpoint_header(kind: str, sc: Scenario) -> dict:
    """The metadata every policy checkpoint starts with: kind, version, time, scenario, alphabet."""
    from mpcq.dataset import scenario_fingerprint

    al = sc.alphabet()
    return {
        "kind": kind,
        "checkpoint_version": CHECKPOINT_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "scenario": sc.to_dict(),
        "scenario_fingerprint": scenario_fingerprint(sc),
        "alphabet": {"size": len(al), "directions": al.directions.tolist()},
    }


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


def load_surrogate(
    path: str | Path, scenario: Scenario | str | None = None, kinds: tuple[str, ...] = ("mpcq-surrogate",)
) -> SurrogatePolicy:
    """Load a checkpoint folder written by ``mpcq train-surrogate --out PATH``.

    Raises a clear MpcqInputError for a missing, corrupt or mismatched checkpoint, and when
    ``scenario`` is given and differs from the one the model was trained for.
    """
    from mpcq.dataset import scenario_fingerprint

    path = Path(path)
    meta_path, weights_path = path / META_FILE, path / WEIGHTS_FILE
    if not meta_path.exists() or not weights_path.exists():
        raise MpcqInputError(
            f"{path} is not a surrogate checkpoint (needs {META_FILE} and {WEIGHTS_FILE}); "
            "train one with `mpcq train-surrogate`"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        raise MpcqInputError(f"{meta_path} is not valid JSON ({err})") from None
    if meta.get("kind") not in kinds:
        raise MpcqInputError(
            f"{path} is not an mpcq {' or '.join(k.split('-', 1)[1] for k in kinds)} checkpoint"
        )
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
        if scenario_fingerprint(expected) != meta["scenario_fingerprint"]:
            raise MpcqInputError(
                f"{path} was trained for scenario '{sc.name}', not '{expected.name}' (their matrices "
                "differ); train a model for this scenario or transfer it with `mpcq transfer`"
            )
    al = sc.alphabet()
    if len(al) != meta["alphabet"]["size"] or not np.allclose(al.directions, meta["alphabet"]["directions"]):
        raise MpcqInputError(f"{path}: its alphabet does not match its scenario; retrain")
    count = len(meta["architecture"]["hidden"]) + 1
    try:
        layers = [(state[f"layer{i}.weight"].numpy(), state[f"layer{i}.bias"].numpy()) for i in range(count)]
        mean, scale = state["norm.mean"].numpy(), state["norm.scale"].numpy()
    except KeyError as err:
        raise MpcqInputError(f"{weights_path} lacks tensor {err}; retrain") from None
    if layers[-1][0].shape[0] != len(al):
        raise MpcqInputError(
            f"{path}: the network has {layers[-1][0].shape[0]} outputs for {len(al)} directions"
        )
    return SurrogatePolicy(sc, layers, mean, scale, meta["features"], meta)


# ---------------------------------------------------------------------- training
@dataclass
class TrainingHistory:
    """Per-epoch loss and accuracies."""

    loss: list = field(default_factory=list)
    train_accuracy: list = field(default_factory=list)
    val_accuracy: list = field(default_factory=list)
    best_epoch: int = 0
    seconds: float = 0.0


def split_by_trajectory(trajectories: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask of validation rows: whole trajectories, a seeded ``fraction`` of them."""
    ids = np.unique(trajectories)
    rng = np.random.default_rng([seed, 7])
    held = rng.choice(ids, size=max(1, int(round(fraction * len(ids)))), replace=False)
    return np.isin(trajectories, held)


def train_surrogate(
    data: str | Path,
    config: TrainConfig = TrainConfig(),
    *,
    progress: Callable[[int, int, dict], None] | None = None,
) -> tuple[SurrogatePolicy, TrainingHistory]:
    """Train a classifier on the dataset ``data`` (from ``mpcq generate``).

    Rows are split into training and validation *by trajectory*; features are standardised with
    the training rows' statistics (stored in the model); the weights kept are those of the epoch
    with the best validation accuracy (early stopping after ``patience`` epochs without one).
    Deterministic on CPU for a given seed.
    """
    import torch

    from mpcq.dataset import load_dataset, vectors

    cfg = config.resolved()
    table, dmeta = load_dataset(data)
    sc = Scenario.from_dict(dmeta["scenario"])
    features = cfg["features"] or default_features(sc)
    labels = table.column("label").to_numpy().astype(np.int64)
    keep = labels >= 0
    x_qs, x_ref = vectors(table, "x_qs")[keep], vectors(table, "x_ref")[keep]
    labels = labels[keep]
    if "mask" in table.column_names:
        raise MpcqInputError("train on a dataset without --dropout: masks are applied at decision time")
    traj = table.column("trajectory").to_numpy()[keep]
    val = split_by_trajectory(traj, cfg["val_fraction"], cfg["seed"])
    X = compute_features(features, sc, x_qs, x_ref)
    if cfg["symmetry"]:
        # (x_qs, x_ref) -> (-x_qs, -x_ref) maps every pattern sequence U to -U at the same cost, so
        # the optimal first move of the mirrored state is the mirrored direction: exact extra data
        Xm = compute_features(features, sc, -x_qs, -x_ref)
        ym = mirror_labels(sc)[labels]
    mean = X[~val].mean(axis=0)
    scale = X[~val].std(axis=0) + 1e-12
    Xtr, ytr = X[~val], labels[~val]
    if cfg["symmetry"]:
        Xtr, ytr = np.vstack([Xtr, Xm[~val]]), np.concatenate([ytr, ym[~val]])
    K = len(sc.alphabet())

    torch.manual_seed(cfg["seed"])
    torch.set_num_threads(cfg["threads"])
    torch.use_deterministic_algorithms(True)
    net = build_network(X.shape[1], cfg["hidden"], K)
    opt = torch.optim.Adam(net.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg["epochs"])
    xt = torch.tensor((Xtr - mean) / scale, dtype=torch.float32)
    yt = torch.tensor(ytr)
    xv = torch.tensor((X[val] - mean) / scale, dtype=torch.float32)
    yv = labels[val]
    gen = torch.Generator().manual_seed(cfg["seed"])
    history = TrainingHistory()
    best, best_state, stale = -1.0, None, 0
    start = time.perf_counter()
    for epoch in range(cfg["epochs"]):
        net.train()
        order = torch.randperm(len(xt), generator=gen)
        total, correct = 0.0, 0
        for i in range(0, len(xt), cfg["batch"]):
            idx = order[i : i + cfg["batch"]]
            logits = net(xt[idx])
            loss = torch.nn.functional.cross_entropy(logits, yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            correct += int((logits.argmax(1) == yt[idx]).sum())
        sched.step()
        net.eval()
        with torch.no_grad():
            val_acc = float((net(xv).argmax(1).numpy() == yv).mean())
        history.loss.append(total / len(xt))
        history.train_accuracy.append(correct / len(xt))
        history.val_accuracy.append(val_acc)
        if val_acc > best:
            best, stale, history.best_epoch = val_acc, 0, epoch
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            stale += 1
        if progress is not None:
            progress(
                epoch + 1,
                cfg["epochs"],
                dict(loss=history.loss[-1], train=history.train_accuracy[-1], val=val_acc),
            )
        if stale >= cfg["patience"]:
            break
    history.seconds = time.perf_counter() - start
    net.load_state_dict(best_state)
    layers = network_layers(net)
    meta = {
        **checkpoint_header("mpcq-surrogate", sc),
        "horizon": dmeta["horizon"],
        "features": features,
        "feature_definitions": {name: FEATURE_DEFINITIONS[name] for name in features},
        "normalisation": {
            "mean": mean.tolist(),
            "scale": scale.tolist(),
            "rule": "(features - mean) / scale, statistics of the training rows",
        },
        "architecture": {
            "type": "mlp",
            "activation": "relu",
            "hidden": cfg["hidden"],
            "inputs": X.shape[1],
            "outputs": K,
            "name": cfg["arch"],
        },
        "training": {
            **cfg,
            "epochs_run": len(history.loss),
            "best_epoch": history.best_epoch,
            "seconds": history.seconds,
            "train_rows": int((~val).sum()),
            "val_rows": int(val.sum()),
            "torch_version": torch.__version__,
        },
        "dataset": {
            "path": str(data),
            "rows": int(table.num_rows),
            "config_fingerprint": dmeta.get("config_fingerprint"),
            "created": dmeta.get("created"),
            "command": dmeta.get("command"),
            "seed": dmeta.get("seed"),
            "split": dmeta.get("split"),
            "solver": dmeta.get("solver"),
        },
        "metrics": {"train_accuracy": history.train_accuracy[history.best_epoch], "val_accuracy": best},
    }
    return SurrogatePolicy(sc, layers, mean, scale, features, meta), history


def latency(policy: SurrogatePolicy, count: int = 2000, seed: int = 0) -> dict:
    """Median single-decision latency (µs) and batched throughput (decisions/s) of ``policy.act``."""
    rng = np.random.default_rng(seed)
    n = policy.scenario.n
    X = rng.uniform(-1, 1, (count, n))
    Xr = X + rng.normal(scale=0.05, size=(count, n))
    times = []
    for i in range(count):
        t0 = time.perf_counter()
        policy.act(X[i], Xr[i])
        times.append(time.perf_counter() - t0)
    big_X, big_Xr = np.tile(X, (10, 1)), np.tile(Xr, (10, 1))
    t0 = time.perf_counter()
    policy.act_batch(big_X, big_Xr)
    batch = time.perf_counter() - t0
    return {
        "single_median_us": float(np.median(times) * 1e6),
        "single_p95_us": float(np.percentile(times, 95) * 1e6),
        "batch_per_s": float(len(big_X) / batch),
        "batch_size": len(big_X),
    }
