"""The paper's generalised DQN (Algorithm 1) with the convergent loss ``max(l_DQN, l_MSBE)``.

The training loop reads top to bottom in :func:`train_dqn` (CleanRL's layout); the hyperparameters
are a dataclass with one line of doc per field; every seed is set explicitly.

* Q network: two linear layers with ``hidden`` ReLU units (the paper's 200) on the state
  ``s = [e / h, x_ref]`` (the error in grid steps; a fixed linear scaling, so Theorem 1's linear
  first layer still absorbs a change of coordinates).
* Rewards ``r = −‖e‖² / h²`` (the paper's ``−G`` in grid units: the same optimal policy, better
  conditioned Q-values). An episode that leaves the error bound ends with ``r / (1 − γ)``, the
  discounted cost of keeping that error forever, so ending an episode early never pays.
* ``loss="cdqn"``: per transition the larger of the target-network TD error ``l_DQN`` and the mean
  squared Bellman error ``l_MSBE`` of the online network (gradient through both of its Q terms),
  Wang & Ueda's C-DQN; ``loss="dqn"``: ``l_DQN`` alone.
* Channel dropout: every max and argmax over next actions is restricted to the directions available
  at that state (stored with each transition), so no unavailable action is chosen or bootstrapped.

The trained network is saved in the surrogate checkpoint format (``kind = "mpcq-dqn"``) and loads
as a policy with ``act`` / ``act_batch`` through :func:`mpcq.load_policy`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.learn.checkpoint import checkpoint_header
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.network import build_network, network_layers
from mpcq.learn.rl.env import EmulationEnv
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL, ClosedLoopProtocol
from mpcq.loop.rollout import total_cost

__all__ = [
    "DQNConfig",
    "DQNHistory",
    "cdqn_loss",
    "greedy_tracking_cost",
    "load_weights",
    "q_policy",
    "state_scale",
    "train_dqn",
]

if TYPE_CHECKING:
    from mpcq.learn.mlp import MLPPolicy


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of :func:`train_dqn`."""

    scenario: str = "paper"  #: scenario name or TOML path
    episodes: int = 300  #: training episodes (the paper's M)
    steps: int = 100  #: steps per episode (the paper's T)
    error_bound: float = 0.5  #: an episode ends early when ‖e‖ exceeds this
    gamma: float = 0.3  #: discount (0.3: closed loop within 4-8 % of the reward-matched MPC; 0.9: 28x worse)
    lr: float = 1e-3  #: Adam learning rate
    buffer: int = 50_000  #: replay memory capacity (the paper's N)
    batch: int = 128  #: minibatch size
    learning_starts: int = 1_000  #: transitions collected before the first update
    target_every: int = 250  #: gradient steps between target-network copies (the paper's C)
    eps_start: float = 1.0  #: initial exploration rate
    eps_end: float = 0.02  #: final exploration rate
    eps_fraction: float = 0.5  #: fraction of all steps over which epsilon decays linearly
    hidden: int = 200  #: hidden ReLU units (the paper's Q network)
    loss: str = "cdqn"  #: "cdqn" (max of l_DQN and l_MSBE) or "dqn"
    dropout: float = 0.0  #: per-channel dropout probability during training (0: none)
    seed: int = 0  #: seeds the environment, the network, exploration and replay sampling
    threads: int = 2  #: torch CPU threads
    eval_every: int = 10  #: episodes between greedy test-cost evaluations, from 0 (0: none)

    def __post_init__(self) -> None:
        if self.loss not in ("cdqn", "dqn"):
            raise MpcqInputError(f"loss must be cdqn or dqn, got '{self.loss}'")
        if self.episodes < 1 or self.steps < 1 or self.batch < 1 or self.hidden < 1:
            raise MpcqInputError("episodes, steps, batch and hidden must be >= 1")
        if not 0.0 <= self.dropout < 1.0:
            raise MpcqInputError(f"dropout must be a probability in [0, 1), got {self.dropout}")
        if not 0.0 < self.gamma < 1.0:
            raise MpcqInputError(f"gamma must be in (0, 1), got {self.gamma}")
        if not (self.lr > 0 and 0 <= self.eps_end <= self.eps_start <= 1 and 0 < self.eps_fraction <= 1):
            raise MpcqInputError("lr must be > 0, 0 <= eps_end <= eps_start <= 1, 0 < eps_fraction <= 1")
        if self.buffer < self.batch or self.learning_starts < 0 or self.target_every < 1:
            raise MpcqInputError("buffer must hold a batch, learning_starts >= 0, target_every >= 1")
        if self.threads < 1 or self.eval_every < 0 or not self.error_bound > 0:
            raise MpcqInputError("threads >= 1, eval_every >= 0 and error_bound > 0 are required")


def cdqn_loss(q_taken, q_next_target, q_next_online, rewards, dones, gamma: float, kind: str = "cdqn"):
    """The per-batch loss: mean of ``max(l_DQN, l_MSBE)`` (``kind="cdqn"``) or of ``l_DQN``.

    ``q_next_*`` are the (masked) maxima over next actions; ``q_next_target`` carries no gradient,
    ``q_next_online`` does (the residual gradient of the MSBE).
    """
    import torch

    not_done = 1.0 - dones
    l_dqn = (rewards + gamma * not_done * q_next_target.detach() - q_taken) ** 2
    if kind == "dqn":
        return l_dqn.mean()
    l_msbe = (rewards + gamma * not_done * q_next_online - q_taken) ** 2
    return torch.maximum(l_dqn, l_msbe).mean()


def state_scale(sc: Scenario) -> np.ndarray:
    """Scaling of ``s = [e, x_ref]`` into the network's input ``[e / h, x_ref]``."""
    return np.concatenate([np.full(sc.n, sc.h), np.ones(sc.n)])


def load_weights(net, policy: MLPPolicy, scale: np.ndarray) -> None:
    """Copy ``policy``'s layers into the torch MLP ``net`` (same shape, same input scaling)."""
    import torch

    linears = [mod for mod in net if isinstance(mod, torch.nn.Linear)]
    shapes = [lin.weight.shape for lin in linears]
    if [W.shape for W, _ in policy.layers] != [tuple(s) for s in shapes]:
        raise MpcqInputError(
            f"the initial network has layers {[W.shape for W, _ in policy.layers]}, "
            f"this configuration needs {[tuple(s) for s in shapes]}"
        )
    if not np.allclose(policy.scale, scale) or np.any(policy.mean != 0):
        raise MpcqInputError(
            "the initial network scales its input differently; it is not a DQN of this scenario"
        )
    with torch.no_grad():
        for lin, (W, b) in zip(linears, policy.layers, strict=True):
            lin.weight.copy_(torch.as_tensor(W, dtype=torch.float32))
            lin.bias.copy_(torch.as_tensor(b, dtype=torch.float32))


@dataclass
class DQNHistory:
    """Per-episode return and length, the greedy test cost every ``eval_every`` episodes, wall time."""

    returns: list = field(default_factory=list)
    lengths: list = field(default_factory=list)
    eval_episodes: list = field(default_factory=list)
    eval_costs: list = field(default_factory=list)
    seconds: float = 0.0


def train_dqn(
    config: DQNConfig = DQNConfig(),
    progress: Callable[[int, int, float], None] | None = None,
    *,
    scenario: Scenario | None = None,
    init: MLPPolicy | None = None,
) -> tuple[MLPPolicy, DQNHistory]:
    """Algorithm 1. Returns ``(policy, history)``; the policy follows the surrogate interface.

    Parameters
    ----------
    config : DQNConfig
    progress : callable, optional
        Called after each episode with ``(episode, episodes, return)``.
    scenario : Scenario, optional
        Train on this scenario instead of ``config.scenario`` (e.g. a transfer target).
    init : MLPPolicy, optional
        A DQN policy whose Q network initialises the online and target networks (transfer as
        initialisation, Theorem 1); it must have ``config.hidden`` hidden units and the same
        state scaling.

    Examples
    --------
    >>> policy, history = train_dqn(DQNConfig(episodes=300, seed=0))  # doctest: +SKIP
    >>> policy.act([0.5, 0.5], [0.52, 0.49])  # doctest: +SKIP
    """
    import torch

    sc = scenario if scenario is not None else load_scenario(config.scenario)
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True)
    env = EmulationEnv(
        sc,
        max_steps=config.steps,
        error_bound=config.error_bound,
        start="disk",
        dropout=float(config.dropout),
    )
    K, dim = int(env.action_space.n), 2 * sc.n
    scale = state_scale(sc)
    q_net = build_network(dim, [config.hidden], K)
    if init is not None:
        load_weights(q_net, init, scale)
    target = build_network(dim, [config.hidden], K)
    target.load_state_dict(q_net.state_dict())
    opt = torch.optim.Adam(q_net.parameters(), lr=config.lr)
    # replay memory of (s, a, r, s', done, mask of s')
    S = np.zeros((config.buffer, dim), np.float32)
    A = np.zeros(config.buffer, np.int64)
    R = np.zeros(config.buffer, np.float32)
    S2 = np.zeros((config.buffer, dim), np.float32)
    D = np.zeros(config.buffer, np.float32)
    M2 = np.ones((config.buffer, K), bool)
    size = ptr = updates = 0
    total_steps = config.episodes * config.steps
    decay = max(1, int(config.eps_fraction * total_steps))
    history = DQNHistory()
    if config.eval_every:  # the greedy cost of the initial network (random or transferred)
        history.eval_episodes.append(0)
        history.eval_costs.append(greedy_tracking_cost(q_policy(q_net, sc, config.hidden)))
    start = time.perf_counter()
    step = 0
    for episode in range(config.episodes):
        obs, info = env.reset(seed=int(rng.integers(2**31)))
        mask = info["action_mask"]
        ret, length = 0.0, 0
        for _ in range(config.steps):
            eps = config.eps_start + (config.eps_end - config.eps_start) * min(1.0, step / decay)
            if rng.random() < eps:
                action = int(rng.choice(np.flatnonzero(mask)))
            else:
                with torch.no_grad():
                    q = q_net(torch.as_tensor(obs / scale, dtype=torch.float32)).numpy()
                action = int(np.argmax(np.where(mask, q, -np.inf)))
            nxt, reward, terminated, truncated, info = env.step(action)
            reward /= sc.h**2
            if terminated:  # leaving the bound must not end the penalties: charge them as if forever
                reward /= 1.0 - config.gamma
            S[ptr], A[ptr], R[ptr], S2[ptr], D[ptr] = obs / scale, action, reward, nxt / scale, terminated
            M2[ptr] = info["action_mask"]
            ptr, size = (ptr + 1) % config.buffer, min(size + 1, config.buffer)
            obs, mask = nxt, info["action_mask"]
            ret += reward
            length += 1
            step += 1
            if size >= config.learning_starts:
                idx = rng.integers(0, size, config.batch)
                s, s2 = torch.as_tensor(S[idx]), torch.as_tensor(S2[idx])
                m2 = torch.as_tensor(M2[idx])
                q_taken = q_net(s).gather(1, torch.as_tensor(A[idx])[:, None]).squeeze(1)
                with torch.no_grad():
                    q_next_target = target(s2).masked_fill(~m2, -1e9).max(1).values
                q_next_online = q_net(s2).masked_fill(~m2, -1e9).max(1).values
                loss = cdqn_loss(
                    q_taken,
                    q_next_target,
                    q_next_online,
                    torch.as_tensor(R[idx]),
                    torch.as_tensor(D[idx]),
                    config.gamma,
                    config.loss,
                )
                opt.zero_grad()
                loss.backward()
                opt.step()
                updates += 1
                if updates % config.target_every == 0:
                    target.load_state_dict(q_net.state_dict())
            if terminated or truncated:
                break
        history.returns.append(ret)
        history.lengths.append(length)
        if config.eval_every and ((episode + 1) % config.eval_every == 0 or episode + 1 == config.episodes):
            history.eval_episodes.append(episode + 1)
            history.eval_costs.append(greedy_tracking_cost(q_policy(q_net, sc, config.hidden)))
        if progress is not None:
            progress(episode + 1, config.episodes, ret)
    history.seconds = time.perf_counter() - start
    meta = {
        "training": {
            **asdict(config),
            "scenario": sc.name,
            "seconds": history.seconds,
            "updates": updates,
            "torch_version": torch.__version__,
        },
        "metrics": {
            "returns": history.returns,
            "lengths": history.lengths,
            "eval_episodes": history.eval_episodes,
            "eval_costs": history.eval_costs,
        },
        "initialised_from": None if init is None else init.meta.get("path", "a given network"),
    }
    return q_policy(q_net, sc, config.hidden, meta), history


def q_policy(q_net, sc: Scenario, hidden: int, extra: dict | None = None) -> MLPPolicy:
    """The Q network ``q_net`` (inputs ``state_scale``-scaled) as a policy with DQN metadata."""
    dim, K = 2 * sc.n, len(sc.alphabet())
    scale = state_scale(sc)
    meta = {
        **checkpoint_header("mpcq-dqn", sc),
        "horizon": 0,
        "features": ["e", "x_ref"],
        "normalisation": {"mean": [0.0] * dim, "scale": scale.tolist(), "rule": "[e, x_ref] / [h.., 1..]"},
        "architecture": {
            "type": "mlp",
            "activation": "relu",
            "hidden": [hidden],
            "inputs": dim,
            "outputs": K,
            "name": "paper-q",
        },
        **(extra or {}),
    }
    return MLPPolicy(sc, network_layers(q_net), np.zeros(dim), scale, ["e", "x_ref"], meta)


def greedy_tracking_cost(policy: MLPPolicy, protocol: ClosedLoopProtocol = PAPER_TEST_PROTOCOL) -> float:
    """Σ‖e‖² of the greedy policy under the closed-loop test protocol (no dropout): the test metric."""
    return total_cost(protocol.run(policy, policy.scenario))
