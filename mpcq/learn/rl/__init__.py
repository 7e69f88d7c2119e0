"""Reinforcement learning for the emulation task (Section III-B of the paper).

Importing this package registers the gymnasium environment ``mpcq/Emulation-v0``. Our DQN is
:mod:`mpcq.learn.rl.dqn`; :mod:`mpcq.learn.rl.sb3` runs Stable-Baselines3 models trained on the environment as
mpcq policies (``pip install 'mpcq[rl]'``).
"""

from mpcq.learn.rl.env import EmulationEnv, register

register()

__all__ = ["EmulationEnv"]
