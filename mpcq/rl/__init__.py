"""Reinforcement learning for the emulation task (Section III-B of the paper).

Importing this package registers the gymnasium environment ``mpcq/Emulation-v0``.
"""

from mpcq.rl.env import EmulationEnv, register

register()

__all__ = ["EmulationEnv"]
