"""Learned surrogates of the MPC law: a dense classifier over the direction alphabet.

Training (:func:`train_surrogate`) uses PyTorch; inference runs the same weights in numpy
(:class:`mpcq.learn.mlp.MLPPolicy`, float64), so a single decision pays no torch overhead and ``act``
and ``act_batch`` share one code path. The checkpoint format is :mod:`mpcq.learn.checkpoint`'s (see
surrogates/README.md); the features are :mod:`mpcq.learn.features`'.

Examples
--------
>>> from mpcq.learn.surrogate import TrainConfig
>>> cfg = TrainConfig(hidden=(64, 64), epochs=40)
>>> cfg.resolved()["hidden"], cfg.resolved()["lr"]
([64, 64], 0.003)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.scenario import Scenario
from mpcq.data.store import load_dataset, row_context, vectors
from mpcq.learn.checkpoint import checkpoint_header, load_policy
from mpcq.learn.features import FEATURE_DEFINITIONS, compute_features, default_features
from mpcq.learn.heads import DECODES, ChannelPolicy, default_decode, level_targets
from mpcq.learn.level_search import channel_grid
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.network import build_network, network_layers
from mpcq.learn.support import support_box

__all__ = [
    "ARCHITECTURES",
    "HEADS",
    "STATES",
    "SurrogatePolicy",
    "TrainConfig",
    "TrainingHistory",
    "load_surrogate",
    "train_surrogate",
]

#: A surrogate is an :class:`~mpcq.learn.mlp.MLPPolicy` of kind ``"surrogate"`` (the former class name).
SurrogatePolicy = MLPPolicy

#: Architectures: hidden widths and the training schedule that goes with them.
ARCHITECTURES: dict[str, dict[str, Any]] = {
    # the paper's network: three hidden layers of 1200 units, 20 epochs, trained on the rows as given
    "paper": dict(hidden=[1200, 1200, 1200], epochs=20, lr=1e-3, batch=128, symmetry=False),
    "default": dict(hidden=[128, 128], epochs=120, lr=3e-3, batch=128),
}


#: The states a surrogate can be trained on: the true one, or an observer's estimate of it.
STATES = ("true", "estimate")

#: Output heads: ``classes`` (a softmax over the direction alphabet's labels) and ``channels``
#: (one softmax over the levels of each channel, :mod:`mpcq.learn.heads`; the only one past the alphabet).
HEADS = ("classes", "channels")


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of :func:`train_surrogate`; ``None`` takes the architecture's value.

    Validated when built: a bad value raises one MpcqInputError.
    """

    arch: str = "default"  #: key of ARCHITECTURES (the schedule and widths taken by default)
    hidden: tuple[int, ...] | None = None  #: hidden layer widths (default: the architecture's)
    epochs: int | None = None  #: passes over the training rows
    lr: float | None = None  #: Adam learning rate (cosine-annealed to zero over the epochs)
    batch: int | None = None  #: minibatch size
    weight_decay: float = 0.0  #: Adam weight decay
    val_fraction: float = 0.15  #: fraction of *trajectories* held out for validation
    patience: int = 30  #: epochs without a better validation accuracy before stopping early
    seed: int = 0  #: seeds the split, the initialisation and the minibatch order
    #: also train on the exact mirrors (x_qs, x_ref, u_prev) -> (-x_qs, -x_ref, -u_prev) where they
    #: are exact (see mirror_labels)
    symmetry: bool | None = None
    features: list[str] | None = None  #: default: default_features(scenario)
    threads: int = 2  #: torch CPU threads
    #: ``classes`` or ``channels`` (see :data:`HEADS`); default: ``classes`` where the scenario's
    #: alphabet can be enumerated, else ``channels``
    head: str | None = None
    #: how a ``channels`` head decodes (:data:`mpcq.learn.heads.DECODES`): ``argmax`` per channel,
    #: ``search`` (a level search on the MPC's cost from it), ``pairs`` (that search, then
    #: two-variable moves) or ``drops`` (pairs, then restarts with a move dropped); default for the
    #: standard class: ``drops`` from N = 4 on, else ``search``
    #: (:func:`mpcq.learn.heads.default_decode`); ``argmax`` outside it
    decode: str | None = None
    #: the state the features see: ``true`` (the ``x_qs`` column) or ``estimate`` (``x_hat``, in a
    #: dataset generated with ``measure``: the policy learns the move best for the state behind
    #: the estimate, for output feedback, docs/design.md §9)
    state: str = "true"

    def __post_init__(self) -> None:
        if self.state not in STATES:
            raise MpcqInputError(f"unknown state '{self.state}'; choose {' or '.join(STATES)}")
        if self.head is not None and self.head not in HEADS:
            raise MpcqInputError(f"unknown head '{self.head}'; choose {' or '.join(HEADS)}")
        if self.decode is not None and self.decode not in DECODES:
            raise MpcqInputError(f"unknown decode '{self.decode}'; choose {' or '.join(DECODES)}")
        if self.decode is not None and self.head == "classes":
            raise MpcqInputError("`decode` applies to `head='channels'` only; leave it out for a classifier")
        if self.arch not in ARCHITECTURES:
            raise MpcqInputError(f"unknown architecture '{self.arch}'; choose {', '.join(ARCHITECTURES)}")
        if self.hidden is not None:
            widths = tuple(self.hidden)
            if not widths or any(not isinstance(w, int) or w < 1 for w in widths):
                raise MpcqInputError(f"hidden must be positive layer widths, e.g. 128,128; got {self.hidden}")
            object.__setattr__(self, "hidden", widths)
        for key in ("epochs", "batch"):
            value = getattr(self, key)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise MpcqInputError(f"{key} must be an integer >= 1, got {value!r}")
        if self.lr is not None and not self.lr > 0:
            raise MpcqInputError(f"lr must be > 0, got {self.lr}")
        if not 0.0 < self.val_fraction < 0.9:
            raise MpcqInputError(f"val_fraction must be in (0, 0.9), got {self.val_fraction}")
        if self.patience < 1 or self.threads < 1:
            raise MpcqInputError("patience and threads must be >= 1")
        if not self.weight_decay >= 0:
            raise MpcqInputError(f"weight_decay must be >= 0, got {self.weight_decay}")

    def resolved(self) -> dict[str, Any]:
        """Every hyperparameter with the architecture's defaults filled in."""
        base = ARCHITECTURES[self.arch]
        out = asdict(self)
        for key in ("epochs", "lr", "batch"):
            if out[key] is None:
                out[key] = base[key]
        if out["symmetry"] is None:
            out["symmetry"] = base.get("symmetry", True)
        out["hidden"] = list(self.hidden if self.hidden is not None else base["hidden"])
        return out


def mirror_labels(sc: Scenario) -> np.ndarray | None:
    """``perm[k]``: the label of the mirrored move of label ``k``, or None where mirroring is not exact.

    ``(x_qs, x_ref) -> (−x_qs, −x_ref)`` maps the problem onto itself with every move mirrored when
    there is no affine term ``w``, the reference is odd in the state (``C Φ^j x_ref``, or a tracking
    scenario's zero reference) and the moves are: over directions, when ``−d`` is a direction of the
    same cost for every ``d`` (the ternary alphabets, and binary ones with agonist/antagonist
    pairs); over patterns (switching terms; ``u_prev -> −u_prev`` too), when every level set is
    symmetric.
    """
    al = sc.alphabet()
    if sc.w is not None:
        return None
    if sc.switching:  # labels are patterns
        if any(tuple(sorted(-v for v in lv)) != tuple(lv) for lv in sc.levels):
            return None
        return np.asarray(al.label_of_pattern(-al.patterns.astype(np.int64)), dtype=np.int64)
    perm = al.nearest(-al.directions)
    exact = np.allclose(al.directions[perm], -al.directions, atol=1e-9) and np.allclose(
        al.costs[perm], al.costs
    )
    return perm if exact else None


def load_surrogate(path: str | Path, scenario: Scenario | str | None = None) -> MLPPolicy:
    """Load a checkpoint folder written by ``mpcq train-surrogate --out PATH`` (a surrogate only;
    :func:`mpcq.learn.checkpoint.load_policy` takes a DQN too)."""
    return load_policy(path, scenario, kinds=("surrogate",))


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
) -> tuple[MLPPolicy, TrainingHistory]:
    """Train a surrogate on the dataset ``data`` (from ``mpcq generate``): a classifier over the
    direction labels, or per-channel level heads (``head="channels"``, :mod:`mpcq.learn.heads`; the
    default when the scenario's patterns cannot be enumerated). The checkpoint records the support
    of its training inputs (:func:`mpcq.learn.support.support_box`).

    Rows are split into training and validation *by trajectory*; features are standardised with
    the training rows' statistics (stored in the model); the weights kept are those of the epoch
    with the best validation accuracy (early stopping after ``patience`` epochs without one).
    Deterministic on CPU for a given seed.
    """
    import torch

    cfg = config.resolved()
    table, dmeta = load_dataset(data)
    sc = Scenario.from_dict(dmeta["scenario"])
    features = cfg["features"] or default_features(sc)
    head = cfg["head"] or ("classes" if sc.enumerable else "channels")
    cfg["head"] = head
    channels = head == "channels"
    if not (channels or sc.enumerable):
        raise MpcqInputError(
            f"scenario '{sc.name}' has too many patterns for a classifier over directions: "
            "use `head='channels'`"
        )
    if channels and sc.max_step is not None:
        raise MpcqInputError(
            f"scenario '{sc.name}' has step limits (max_step): per-channel heads do not support them, "
            "use `head='classes'`"
        )
    if channels:
        cfg["decode"] = cfg["decode"] or (default_decode(int(dmeta["horizon"])) if sc.standard else "argmax")
        if cfg["decode"] != "argmax" and not sc.standard:
            raise MpcqInputError(
                f"scenario '{sc.name}' has switching terms: the level search decodes the standard class "
                "only, use `decode='argmax'`"
            )
    elif cfg["decode"] is not None:
        raise MpcqInputError("`decode` applies to `head='channels'` only; leave it out for a classifier")
    if channels:
        # the target is the optimal first pattern itself, channel by channel (as level indices)
        grid, allowed = channel_grid(sc)
        keep = table.column("status").to_numpy(zero_copy_only=False) == "optimal"
        labels = level_targets(vectors(table, "pattern")[keep].astype(np.int64), grid)
    else:
        labels = table.column("label").to_numpy().astype(np.int64)
        keep = labels >= 0
    if cfg["state"] == "estimate" and "x_hat" not in table.column_names:
        raise MpcqInputError(
            f"dataset {data} has no estimates (x_hat): generate it with `measure` (the rows of Cm) "
            "and `measurement_noise`, or train on the true state"
        )
    x_qs = vectors(table, "x_hat" if cfg["state"] == "estimate" else "x_qs")[keep]
    x_ref = vectors(table, "x_ref")[keep] if "x_ref" in table.column_names else None
    context = row_context(table, dmeta["horizon"])
    u_prev = None if context.get("u_prev") is None else context["u_prev"][keep]
    # a model that moves: the feature is each row's first-stage input matrix
    model = None if context.get("Bd") is None else context["Bd"][keep][:, 0]
    if "Bd" in features and (model is None or channels):
        raise MpcqInputError(
            f"feature 'Bd' needs a dataset whose rows carry their model (the Bd column: `mpcq generate "
            f"--scenario pmsm-drive`) and head='classes'; {data} has "
            + ("per-channel heads asked" if model is not None else "no Bd column")
        )
    if not channels:
        labels = labels[keep]
    if "mask" in table.column_names:
        raise MpcqInputError(
            "train on a dataset generated without dropout: masks are applied at decision time"
        )
    traj = table.column("trajectory").to_numpy()[keep]
    val = split_by_trajectory(traj, cfg["val_fraction"], cfg["seed"])
    X = compute_features(features, sc, x_qs, x_ref, u_prev, model)
    if channels:
        # -u is as good for the mirrored state as u is for the state when w = 0 and the level sets
        # are symmetric; the grid is then symmetric too, so level index g mirrors to G - 1 - g
        exact = sc.w is None and all(tuple(sorted(-v for v in lv)) == tuple(lv) for lv in sc.levels)
        mirror = np.arange(len(grid))[::-1] if cfg["symmetry"] and exact else None
    else:
        mirror = mirror_labels(sc) if cfg["symmetry"] else None
    if mirror is not None:
        # the mirrored state's optimal first move is the mirrored move (mirror_labels): exact extra data
        Xm = compute_features(
            features,
            sc,
            -x_qs,
            None if x_ref is None else -x_ref,
            None if u_prev is None else -u_prev,
            model,
        )
        ym = mirror[labels]
    mean = X[~val].mean(axis=0)
    scale = X[~val].std(axis=0) + 1e-12
    Xtr, ytr = X[~val], labels[~val]
    if mirror is not None:
        Xtr, ytr = np.vstack([Xtr, Xm[~val]]), np.concatenate([ytr, ym[~val]])
    K = sc.m * len(grid) if channels else len(sc.alphabet())
    if channels:
        G = len(grid)
        blocked = torch.tensor(np.where(allowed, 0.0, -1e9), dtype=torch.float32)

        def loss_of(logits, y):  # the channels' cross-entropies summed, averaged over rows
            scores = (logits.view(len(y), sc.m, G) + blocked).reshape(-1, G)
            return torch.nn.functional.cross_entropy(scores, y.reshape(-1), reduction="sum") / len(y)

        def hits(logits, y):  # per row, the fraction of channels given their optimal level
            pred = (logits.view(len(y), sc.m, G) + blocked).argmax(2)
            return (pred == torch.as_tensor(y)).double().mean(1)
    else:

        def loss_of(logits, y):
            return torch.nn.functional.cross_entropy(logits, y)

        def hits(logits, y):
            return (logits.argmax(1) == torch.as_tensor(y)).double()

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
            loss = loss_of(logits, yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            correct += float(hits(logits.detach(), yt[idx]).sum())
        sched.step()
        net.eval()
        with torch.no_grad():
            val_acc = float(hits(net(xv), yv).mean())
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
    extra: dict[str, Any] = {}
    if channels:
        with torch.no_grad():
            pred = (net(xv).view(len(yv), sc.m, G) + blocked).argmax(2).numpy()
        extra["val_pattern_match"] = float(np.all(pred == yv, axis=1).mean())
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
            **(
                {
                    "output": "channels",
                    "levels": grid.tolist(),
                    "decode": cfg["decode"],
                }
                if channels
                else {"output": "classes"}
            ),
        },
        # every row of the dataset (and its exact mirror) is a training input of the policy's law
        "support": support_box(X if mirror is None else np.vstack([X, Xm]), features),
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
            "measurement": dmeta.get("measurement"),
        },
        "metrics": {
            "train_accuracy": history.train_accuracy[history.best_epoch],
            "val_accuracy": best,
            **extra,
            **(
                {"accuracy": "per channel: the fraction of channels at their optimal level"}
                if channels
                else {}
            ),
        },
    }
    if channels:
        return ChannelPolicy(sc, layers, mean, scale, features, meta), history
    return MLPPolicy(sc, layers, mean, scale, features, meta), history
