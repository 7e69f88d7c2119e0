"""Layer ``learn``: learned policies of the MPC law and of the emulation task (docs/design.md).

Features (:mod:`~mpcq.learn.features`), the network (:mod:`~mpcq.learn.network`, its compiled
forward pass :mod:`~mpcq.learn.forward`), the label classifier (:mod:`~mpcq.learn.mlp`), the
per-channel heads (:mod:`~mpcq.learn.heads`) and their level search alone as a baseline
(:mod:`~mpcq.learn.level_search`), the training support (:mod:`~mpcq.learn.support`),
checkpoints and :func:`~mpcq.learn.checkpoint.load_policy` (:mod:`~mpcq.learn.checkpoint`),
surrogate training (:mod:`~mpcq.learn.surrogate`) and DAgger on its own closed loop
(:mod:`~mpcq.learn.dagger`), reinforcement learning (:mod:`mpcq.learn.rl`) and
the transfer map of Section IV (:mod:`~mpcq.learn.transfer`). Importing this package registers the
policy formats its modules know (classifier and heads folders, Stable-Baselines3 zips).
"""

from mpcq.learn import dagger, heads, mlp, rl, transfer
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.heads import ChannelPolicy
from mpcq.learn.level_search import LevelSearchPolicy
from mpcq.learn.mlp import MLPPolicy
from mpcq.learn.rl import sb3
from mpcq.learn.surrogate import TrainConfig, load_surrogate, train_surrogate

__all__ = ["ChannelPolicy", "LevelSearchPolicy", "MLPPolicy", "TrainConfig", "dagger", "heads", "load_policy",
           "load_surrogate", "mlp",
           "rl", "sb3", "train_surrogate", "transfer"]  # fmt: skip
