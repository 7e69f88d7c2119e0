"""Stable-Baselines3 models trained on ``mpcq/Emulation-v0`` as mpcq policies.

:func:`sb3_policy` wraps a trained model (SB3's ``DQN``, ``PPO``, ``A2C`` or sb3-contrib's
``MaskablePPO``) in the :class:`~mpcq.core.policy.Policy` interface, so it runs in
:func:`mpcq.simulate`, :func:`mpcq.evaluate.closed_loop.closed_loop_report` and ``mpcq evaluate``
beside our own DQN. Its decisions see exactly the environment's observation and action masks
(:func:`mpcq.learn.rl.env.observation`, :func:`mpcq.learn.rl.env.action_mask`):

* ``MaskablePPO`` decides by ``model.predict(obs, deterministic=True, action_masks=masks)``;
* the others have no masked ``predict``: the policy takes the arg-max of the network's scores over
  the available directions (the Q-values of a DQN, the action logits of PPO / A2C), which is
  ``model.predict(obs, deterministic=True)`` whenever every direction is available.

Its :attr:`kind` is ``"dqn"``: like our DQN it is rewarded with ``−‖e‖²`` and learned no MPC law, so
reports judge it against the same yardsticks (the reward-matched MPC at N = 3 first);
``meta["algorithm"]`` names the algorithm. :func:`save_model` writes SB3's zip with the scenario
recorded in it, and :func:`load_sb3_policy` reads it back (``mpcq evaluate model.zip``). Loading
an SB3 zip unpickles objects: load only files you trust.

Examples
--------
>>> import gymnasium as gym, mpcq.learn.rl
>>> from stable_baselines3 import DQN
>>> model = DQN("MlpPolicy", gym.make("mpcq/Emulation-v0"), seed=0, device="cpu")
>>> policy = sb3_policy(model)
>>> policy.kind, policy.meta["algorithm"], 0 <= policy.act([0.5, 0.0], [0.52, 0.01]) < 25
('dqn', 'dqn', True)
"""

from __future__ import annotations

import json
import time
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mpcq.common.checks import as_state, as_states, batch_masks
from mpcq.common.errors import MpcqInputError
from mpcq.common.io import atomic_path
from mpcq.core.loading import load_scenario
from mpcq.core.policy import LabelPolicy
from mpcq.core.scenario import Scenario
from mpcq.learn.checkpoint import register_policy_format
from mpcq.learn.rl.dqn import DQNConfig
from mpcq.learn.rl.env import ENV_ID, action_mask, observation, register

__all__ = [
    "ALGORITHMS",
    "SB3Policy",
    "detect_algorithm",
    "dqn_like",
    "load_sb3_policy",
    "save_model",
    "sb3_policy",
    "train_sb3",
]

#: ``--algo`` name -> (module, class)
ALGORITHMS = {
    "dqn": ("stable_baselines3", "DQN"),
    "ppo": ("stable_baselines3", "PPO"),
    "a2c": ("stable_baselines3", "A2C"),
    "maskable-ppo": ("sb3_contrib", "MaskablePPO"),
}
_BY_CLASS = {cls: name for name, (_, cls) in ALGORITHMS.items()}
#: the attribute :func:`save_model` sets; SB3 saves a model's plain attributes into the zip's JSON
META_ATTRIBUTE = "mpcq_metadata"
SCHEMA = "mpcq-sb3/1"


def _algorithm_class(name: str):
    if name not in ALGORITHMS:
        raise MpcqInputError(f"unknown algorithm '{name}'; choose from {', '.join(ALGORITHMS)}")
    module, cls = ALGORITHMS[name]
    try:
        return getattr(__import__(module), cls)
    except ImportError:
        raise MpcqInputError(f"{module} is not installed; pip install 'mpcq[rl]'") from None


def algorithm_of(model: Any) -> str:
    """The ``ALGORITHMS`` name of an SB3 model (by its class or the nearest known base class)."""
    for cls in type(model).__mro__:
        if cls.__name__ in _BY_CLASS:
            return _BY_CLASS[cls.__name__]
    raise MpcqInputError(
        f"{type(model).__name__} is not one of the supported algorithms ({', '.join(_BY_CLASS)})"
    )


def _architecture(model: Any, inputs: int, outputs: int, algorithm: str) -> dict:
    """The model's network as the architecture record reports print (see ``mpcq.evaluate.reports``)."""
    arch = getattr(model.policy, "net_arch", None)
    if isinstance(arch, dict):  # actor-critic: the actor's layers decide
        arch = arch.get("pi", [])
    activation = getattr(model.policy, "activation_fn", None)
    return {
        "type": "mlp",
        "activation": None if activation is None else activation.__name__.lower(),
        "hidden": [int(w) for w in (arch or [])],
        "inputs": inputs,
        "outputs": outputs,
        "name": f"SB3 {ALGORITHMS[algorithm][1]}",
    }


class SB3Policy(LabelPolicy):
    """A trained SB3 model as a :class:`~mpcq.core.policy.Policy` (see the module docs).

    Attributes
    ----------
    model : BaseAlgorithm
    scenario : Scenario
    kind : str
        ``"dqn"``: judged like our DQN (rewarded with ``−‖e‖²``).
    horizon : int
        0 (no MPC law).
    meta : dict
        ``algorithm``, ``architecture`` and, for a loaded zip, its ``path`` and recorded metadata.
    """

    kind = "dqn"
    horizon = 0
    has_labels = True

    def __init__(
        self, model: Any, scenario: Scenario, *, algorithm: str | None = None, meta: dict | None = None
    ):
        self.model = model
        self.scenario = scenario
        self.algorithm = algorithm or algorithm_of(model)
        self._maskable = self.algorithm == "maskable-ppo"
        size = observation(scenario, np.zeros(scenario.n), np.zeros(scenario.n)).shape[0]
        K = len(scenario.alphabet())
        space, actions = model.observation_space, model.action_space
        if tuple(space.shape) != (size,) or int(getattr(actions, "n", -1)) != K:
            raise MpcqInputError(
                f"the model observes {tuple(space.shape)} and has {getattr(actions, 'n', '?')} actions; "
                f"scenario '{scenario.name}' needs ({size},) observations and {K} actions: it was "
                "trained on another scenario"
            )
        self.meta = {
            "algorithm": self.algorithm,
            "architecture": _architecture(model, size, K, self.algorithm),
            "scenario": scenario.to_dict(),
            "scenario_fingerprint": scenario.fingerprint,
            **(meta or {}),
        }
        self._masks: dict[bytes, np.ndarray] = {}

    @property
    def description(self) -> str:
        """The algorithm's name (``"SB3 DQN"``, ``"SB3 MaskablePPO"``): judged as a DQN, named as itself."""
        return self.meta["architecture"]["name"]

    def __repr__(self) -> str:
        return f"SB3Policy({self.meta['architecture']['name']}, {self.scenario.name!r})"

    def _mask(self, channels: np.ndarray | None, u_prev: np.ndarray | None) -> np.ndarray:
        key = b"" if channels is None else channels.tobytes()
        key += b"|" + (b"" if u_prev is None else np.asarray(u_prev, np.int8).tobytes())
        if key not in self._masks:
            self._masks[key] = action_mask(self.scenario, channels, u_prev)
        return self._masks[key]

    def scores(self, obs: np.ndarray) -> np.ndarray:
        """The network's scores (B, K) for observations (B, d): Q-values of a DQN, action logits
        of an actor-critic model (their arg-max is ``model.predict(obs, deterministic=True)``)."""
        import torch

        with torch.no_grad():
            tensor, _ = self.model.policy.obs_to_tensor(np.asarray(obs, np.float32))
            if self.algorithm == "dqn":
                out = self.model.policy.q_net(tensor)
            else:
                out = self.model.policy.get_distribution(tensor).distribution.logits
        return out.cpu().numpy().astype(float)

    def _decide(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        if self._maskable:
            actions, _ = self.model.predict(obs, deterministic=True, action_masks=masks)
            return np.asarray(actions, dtype=np.int64).reshape(len(obs))
        scores = self.scores(obs)
        return np.argmax(np.where(masks, scores, -np.inf), axis=1)

    def act(
        self,
        x_qs: Any,
        x_ref: Any = None,
        available: Any = None,
        *,
        u_prev: Any = None,
        reference: Any = None,
    ) -> int:
        """The label of the model's direction for one state pair, among the available ones."""
        _no_reference(reference)
        labels = self.act_batch(
            as_state(x_qs, self.scenario.n, "x_qs")[None],
            as_state(self._reference(x_ref), self.scenario.n, "x_ref")[None],
            None if available is None else np.asarray(available)[None],
            u_prev=None if u_prev is None else np.asarray(u_prev)[None],
        )
        return int(labels[0])

    def act_batch(
        self, Xqs: Any, Xref: Any = None, available: Any = None, *, u_prev: Any = None, reference: Any = None
    ) -> np.ndarray:
        """Labels (B,) for states (B, n); ``available`` (m,) or (B, m); ``u_prev`` (m,) or (B, m)."""
        _no_reference(reference)
        sc = self.scenario
        X, Xr = as_states(Xqs, sc.n, "Xqs"), as_states(self._reference(Xref), sc.n, "Xref")
        if len(X) != len(Xr):
            raise MpcqInputError(f"Xqs and Xref must have the same length, got {len(X)} and {len(Xr)}")
        channels = batch_masks(available, len(X), sc.m)
        last = None if u_prev is None else np.broadcast_to(np.asarray(u_prev), (len(X), sc.m))
        masks = np.array(
            [
                self._mask(None if channels is None else channels[i], None if last is None else last[i])
                for i in range(len(X))
            ]
        )
        if not masks.any(axis=1).all():
            raise MpcqInputError("no direction is available under this channel mask")
        return self._decide(observation(sc, X, Xr, last), masks)

    def _reference(self, x_ref: Any) -> Any:
        if x_ref is None:
            raise MpcqInputError("x_ref is required: the emulation environment's observation contains it")
        return x_ref


def _no_reference(reference: Any) -> None:
    if reference is not None:
        raise MpcqInputError("an SB3 agent of the emulation environment takes no reference")


def sb3_policy(
    model: Any, scenario: Scenario | str | None = None, *, algorithm: str | None = None
) -> SB3Policy:
    """A trained SB3 model as a policy of ``scenario`` (default: the scenario of the model's
    environment, or the one :func:`save_model` recorded).

    Raises
    ------
    MpcqInputError
        No scenario given or found, an algorithm that is not supported, or a model whose spaces do
        not fit the scenario.
    """
    recorded = getattr(model, META_ATTRIBUTE, None)
    if scenario is None:
        if isinstance(recorded, dict) and "scenario" in recorded:
            scenario = Scenario.from_dict(recorded["scenario"])
        elif model.get_env() is not None:
            scenario = model.get_env().get_attr("scenario")[0]
        else:
            raise MpcqInputError("the model has no environment and records no scenario: pass scenario=...")
    return SB3Policy(model, load_scenario(scenario), algorithm=algorithm)


def save_model(model: Any, path: str | Path, scenario: Scenario | str | None = None) -> Path:
    """Write ``model`` as SB3's zip (``model.save``), atomically, with the scenario recorded in it
    (so ``mpcq evaluate PATH`` needs no ``--scenario``); ``.zip`` is appended when missing."""
    policy = sb3_policy(model, scenario)
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    setattr(
        model,
        META_ATTRIBUTE,
        {
            "schema": SCHEMA,
            "algorithm": policy.algorithm,
            "scenario": policy.scenario.to_dict(),
            "scenario_fingerprint": policy.scenario.fingerprint,
        },
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as stream:
        model.save(stream)
    return path


def dqn_like(config: Any = None) -> dict:
    """SB3 ``DQN`` keyword arguments matching our :class:`~mpcq.learn.rl.dqn.DQNConfig` (default
    ``DQNConfig()``): its γ, learning rate, replay size, batch, warm-up, target period (SB3 counts it
    in environment steps; ours copies every ``target_every`` updates of one update per step), the
    linear ε schedule, one update per step and the hidden layer. What SB3 cannot take from a config
    stays SB3's: the Huber loss, raw observations and rewards (ours scales ``e / h`` and ``r / h²``)
    and no charge for leaving the error bound.
    """
    c = config or DQNConfig()
    return {
        "gamma": c.gamma,
        "learning_rate": c.lr,
        "buffer_size": c.buffer,
        "batch_size": c.batch,
        "learning_starts": c.learning_starts,
        "target_update_interval": c.target_every,
        "exploration_initial_eps": c.eps_start,
        "exploration_final_eps": c.eps_end,
        "exploration_fraction": c.eps_fraction,
        "train_freq": 1,
        "gradient_steps": 1,
        "policy_kwargs": {"net_arch": [c.hidden]},
    }


def train_sb3(
    algorithm: str,
    timesteps: int,
    *,
    scenario: Scenario | str = "paper",
    dropout: float = 0.0,
    seed: int = 0,
    max_steps: int = 100,
    error_bound: float = 0.5,
    threads: int = 1,
    **hyperparameters: Any,
) -> SB3Policy:
    """Train an SB3 ``algorithm`` (an ``ALGORITHMS`` name) for ``timesteps`` environment steps on
    ``mpcq/Emulation-v0`` (episodes of ``max_steps`` from the unit disk, ended when ``‖e‖`` exceeds
    ``error_bound``: our DQN's training environment) with per-channel ``dropout``; returns it as a
    policy, with the training time in ``meta["training"]``.

    ``hyperparameters`` go to the algorithm's constructor (SB3's defaults otherwise); ``seed`` seeds
    the model, its exploration and the environment.
    """
    import torch

    cls = _algorithm_class(algorithm)
    if timesteps < 1:
        raise MpcqInputError(f"timesteps must be >= 1, got {timesteps}")
    register()
    sc = load_scenario(scenario)
    env = gym.make(
        ENV_ID,
        scenario=sc,
        max_steps=max_steps,
        error_bound=error_bound,
        start="disk",
        dropout=float(dropout),
    )
    torch.set_num_threads(threads)
    model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **hyperparameters)
    start = time.perf_counter()
    model.learn(total_timesteps=int(timesteps))
    seconds = time.perf_counter() - start
    training = {
        "algorithm": algorithm,
        "timesteps": int(model.num_timesteps),
        "seconds": seconds,
        "seed": seed,
        "dropout": float(dropout),
        "max_steps": max_steps,
        "error_bound": error_bound,
        "threads": threads,
        "hyperparameters": hyperparameters,
    }
    return SB3Policy(model, sc, algorithm=algorithm, meta={"training": training})


def _zip_data(path: Path) -> dict:
    """The JSON part of an SB3 zip (read without unpickling anything)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise MpcqInputError(f"{path} is not a Stable-Baselines3 model zip ({err})") from None


def detect_algorithm(data: dict) -> str:
    """The algorithm of an SB3 zip from its JSON part: the recorded one, else by the policy class."""
    recorded = data.get(META_ATTRIBUTE)
    if isinstance(recorded, dict) and recorded.get("algorithm") in ALGORITHMS:
        return recorded["algorithm"]
    module = (data.get("policy_class") or {}).get("__module__", "")
    if module.startswith("stable_baselines3.dqn"):
        return "dqn"
    if module.startswith("sb3_contrib.common.maskable"):
        return "maskable-ppo"
    if module == "stable_baselines3.common.policies":  # PPO and A2C share the actor-critic policy
        return "ppo" if "clip_range" in data else "a2c"
    raise MpcqInputError(f"cannot tell the algorithm of this model (policy from '{module}'): give `algo`")


def load_sb3_policy(
    path: str | Path, scenario: Scenario | str | None = None, algorithm: str | None = None
) -> SB3Policy:
    """An SB3 zip as a policy: the algorithm detected (or ``algorithm``), the scenario the one
    :func:`save_model` recorded (or ``scenario``; both given: they must be the same system)."""
    path = Path(path)
    if not path.is_file():
        raise MpcqInputError(f"no model zip at {path}")
    data = _zip_data(path)
    name = algorithm or detect_algorithm(data)
    recorded = data.get(META_ATTRIBUTE) if isinstance(data.get(META_ATTRIBUTE), dict) else {}
    sc = None if "scenario" not in recorded else Scenario.from_dict(recorded["scenario"])
    if scenario is not None:
        given = load_scenario(scenario)
        if sc is not None and given.fingerprint != sc.fingerprint:
            raise MpcqInputError(
                f"{path} was trained for scenario '{sc.name}', not '{given.name}' (their matrices differ)"
            )
        sc = given
    if sc is None:
        raise MpcqInputError(
            f"{path} records no scenario (saved with model.save): pass `scenario`, or save it with "
            "mpcq.learn.rl.sb3.save_model"
        )
    cls = _algorithm_class(name)
    try:
        model = cls.load(path, device="cpu")
    except Exception as err:  # SB3 raises many kinds for a zip of another algorithm or version
        raise MpcqInputError(f"cannot load {path} as {ALGORITHMS[name][1]}: {err}") from None
    return SB3Policy(model, sc, algorithm=name, meta={"path": str(path)})


def _load_zip(
    path: Path, scenario: Scenario | str | None, kinds: tuple[str, ...], algo: str | None = None
) -> SB3Policy:
    """:func:`load_sb3_policy` as a :func:`~mpcq.learn.checkpoint.load_policy` format (an SB3 agent
    is judged as a DQN)."""
    if "dqn" not in kinds:
        raise MpcqInputError(
            f"{path} is a Stable-Baselines3 agent (judged as a DQN), not a {' or '.join(kinds)}"
        )
    return load_sb3_policy(path, scenario, algo)


register_policy_format("sb3-zip", lambda path: path.suffix == ".zip", _load_zip)
