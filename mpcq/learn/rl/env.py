"""``EmulationEnv``: the emulation task as a gymnasium environment.

State ``s = [e, x_ref]`` with ``e = x_ref − x_qs`` (the paper's ``s_t = {e(t), x_ref(t)}``); an
action is a direction label (``Discrete(K)``); a step applies the direction's cheapest available
pattern, ``x_qs ← Ad x_qs + Bd u`` and ``x_ref ← Φ x_ref`` (:func:`mpcq.simulate`'s dynamics,
through the same :class:`~mpcq.loop.rollout.LoopState`), and pays ``r = −‖e‖²`` of the new error
(the paper's metric ``G``). On the general class
(docs/design.md §2, emulation scenarios): the affine ``w`` joins the dynamics, the error is ``C e``, the
switching effort ``ΔuᵀSΔu + s1ᵀ|Δu|`` joins the penalty, the last pattern joins the state and
the action masks leave out the patterns a step limit forbids from it (when a dropout leaves none,
the dropped channels, forced to 0, are exempt from their limits). An episode is
truncated after ``max_steps`` and terminated when ``‖e‖`` exceeds ``error_bound``.

With channel dropout the channels available for the *next* action are drawn after every step
(and at reset); ``info["action_mask"]`` and :meth:`EmulationEnv.action_masks` give the available
directions. An unavailable action is not applied: the system makes the zero move and
``info["invalid_action"]`` is True (a masked policy never does this).

Examples
--------
>>> import gymnasium as gym, mpcq.learn.rl
>>> env = gym.make("mpcq/Emulation-v0", max_steps=5)
>>> obs, info = env.reset(seed=0)
>>> obs.shape, int(env.action_space.n), bool(info["action_mask"].all())
((4,), 25, True)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mpcq.common.errors import MpcqInputError
from mpcq.core.horizon import switching_effort
from mpcq.core.loading import load_scenario
from mpcq.core.scenario import Scenario
from mpcq.loop.dropout import ChannelDropout
from mpcq.loop.plant import Plant
from mpcq.loop.rollout import LoopState, held_pattern, label_decision

__all__ = ["ENV_ID", "EmulationEnv", "action_mask", "observation", "register"]

ENV_ID = "mpcq/Emulation-v0"


class EmulationEnv(gym.Env):
    """The quantised system emulating ``ẋ = Hx``, one direction per step.

    Parameters
    ----------
    scenario : Scenario or str
    max_steps : int
        Steps before truncation (the paper's T).
    error_bound : float
        The episode terminates when ``‖e‖`` exceeds it.
    start : str
        ``"disk"``: initial points uniform in the unit disk (ball), for training; ``"circle"``:
        uniform on the unit circle (sphere), for tests. ``reset(options={"x0": ...})`` overrides.
    dropout : int or float
        Channels dropped at random per step (int), or the probability that each drops (float).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str = "paper",
        max_steps: int = 100,
        error_bound: float = 1.0,
        start: str = "disk",
        dropout: int | float = 0,
    ) -> None:
        super().__init__()
        self.scenario = load_scenario(scenario)
        if start not in ("disk", "circle"):
            raise MpcqInputError(f"start must be 'disk' or 'circle', got '{start}'")
        if max_steps < 1 or not error_bound > 0:
            raise MpcqInputError("max_steps must be >= 1 and error_bound > 0")
        self.max_steps, self.error_bound, self.start = int(max_steps), float(error_bound), start
        if isinstance(dropout, bool) or not isinstance(dropout, (int, float)):
            raise MpcqInputError(f"dropout must be a channel count or a probability, got {dropout!r}")
        self.dropout = (
            ChannelDropout(count=dropout) if isinstance(dropout, int) else ChannelDropout(p=dropout)
        )
        sc = self.scenario
        if sc.tracking:
            raise MpcqInputError(
                f"scenario '{sc.name}' is a tracking scenario (no H): the emulation environment needs "
                "a system to emulate"
            )
        self._full = sc.alphabet()
        K, n = len(self._full), sc.n
        self.action_space = gym.spaces.Discrete(K)
        # with switching terms the state includes the last pattern (the decision depends on it)
        size = 2 * n + (sc.m if sc.switching else 0)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float64)
        self._plant = Plant(sc)
        self._loop = LoopState(self._plant, np.zeros(n), np.zeros(n))
        self.mask: np.ndarray | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        n = self.scenario.n
        if options and "x0" in options:
            x0 = np.asarray(options["x0"], dtype=float)
            if x0.shape != (n,) or not np.all(np.isfinite(x0)):
                raise MpcqInputError(f"options['x0'] must be {n} finite numbers")
        else:
            d = self.np_random.normal(size=n)
            d /= np.linalg.norm(d)
            x0 = d if self.start == "circle" else d * self.np_random.random() ** (1.0 / n)
        self._loop = LoopState(self._plant, x0.copy(), x0.copy())
        self._draw_mask()
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        sc = self.scenario
        label = int(action)
        if not 0 <= label < self.action_space.n:
            raise ValueError(f"action {action} is outside Discrete({self.action_space.n})")
        invalid = not self.action_masks()[label]
        if invalid:  # not applied: the channels hold (dropped ones at 0), a move every limit allows
            pattern = held_pattern(self.u_prev, self.mask) if sc.switching else np.zeros(sc.m, dtype=np.int8)
        else:
            pattern = label_decision(sc, label, self.mask)
        delta = np.asarray(pattern, float) - self.u_prev
        self._loop.advance(pattern)
        err = self.x_ref - self.x_qs if sc.C is None else sc.C @ (self.x_ref - self.x_qs)
        reward = -float(err @ err)
        reward -= float(switching_effort(sc, delta))
        terminated = bool(np.linalg.norm(err) > self.error_bound)
        truncated = self.steps >= self.max_steps
        self._draw_mask()
        info = self._info()
        info["invalid_action"] = invalid
        info["pattern"] = np.array(pattern, dtype=np.int8)  # a copy: infos must not share arrays
        return self._obs(), reward, terminated, truncated, info

    # ------------------------------------------------------------------ the loop's state
    @property
    def x_qs(self) -> np.ndarray:
        """The quantised state."""
        return self._loop.x_qs

    @property
    def x_ref(self) -> np.ndarray:
        """The state of the system to emulate."""
        return self._loop.x_ref

    @property
    def u_prev(self) -> np.ndarray:
        """The last pattern applied (0 at the start of an episode)."""
        return self._loop.u_prev

    @property
    def steps(self) -> int:
        """Steps taken in this episode."""
        return self._loop.k

    # ------------------------------------------------------------------ masks
    def action_masks(self) -> np.ndarray:
        """Bool (K,): the directions available for the next action."""
        return action_mask(self.scenario, self.mask, self.u_prev)

    def _draw_mask(self) -> None:
        self.mask = self.dropout.sample(self.np_random, self.scenario.m) if self.dropout.active else None
        if self.mask is not None and self.mask.all():
            self.mask = None

    def _obs(self) -> np.ndarray:
        return observation(self.scenario, self.x_qs, self.x_ref, self.u_prev)

    def _info(self) -> dict:
        return {
            "action_mask": self.action_masks(),
            "channel_mask": np.ones(self.scenario.m, bool) if self.mask is None else self.mask.copy(),
        }


def observation(sc: Scenario, x_qs: Any, x_ref: Any, u_prev: Any = None) -> np.ndarray:
    """The environment's state for states ``x_qs, x_ref`` (n,) or (B, n): ``[e, x_ref]`` with
    ``e = x_ref − x_qs``, and the last pattern ``u_prev`` (default 0) where switching terms make
    the decision depend on it. What a policy trained on the environment is given (e.g. by
    :func:`mpcq.learn.rl.sb3.sb3_policy`).

    >>> import mpcq
    >>> observation(mpcq.load_scenario("paper"), [0.5, 0.0], [0.6, 0.1]).round(3).tolist()
    [0.1, 0.1, 0.6, 0.1]
    """
    x_qs, x_ref = np.asarray(x_qs, float), np.asarray(x_ref, float)
    parts = [x_ref - x_qs, x_ref]
    if sc.switching:
        last = np.zeros(sc.m) if u_prev is None else np.asarray(u_prev, float)
        parts.append(np.broadcast_to(last, (*x_ref.shape[:-1], sc.m)))
    return np.concatenate(parts, axis=-1)


def action_mask(sc: Scenario, channel_mask: np.ndarray | None = None, u_prev: Any = None) -> np.ndarray:
    """Bool (K,): the directions available with the channels ``channel_mask`` (None: all) and,
    under step limits, reachable in one step from the last pattern ``u_prev`` (default 0)."""
    out = np.zeros(len(sc.alphabet()), dtype=bool)
    al = sc.alphabet(channel_mask)
    out[al.labels] = True
    if sc.max_step is not None:  # and reachable from the last pattern in one step
        last = np.zeros(sc.m) if u_prev is None else np.asarray(u_prev)
        within = np.abs(al.patterns - last) <= sc.max_step
        reachable = np.all(within, axis=1)
        if not reachable.any() and channel_mask is not None:
            # a dropped channel is forced to 0, whatever its limit: waive the dropped ones'
            reachable = np.all(within | ~channel_mask, axis=1)
        out[al.labels] &= reachable
    return out


def register() -> None:
    """Register ``mpcq/Emulation-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="mpcq.learn.rl.env:EmulationEnv")
