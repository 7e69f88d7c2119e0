"""Layer ``loop`` (docs/design.md §4): the controller against the plant.

The receding-horizon controller :class:`~mpcq.loop.mpc.MPC`, the one plant step
(:class:`~mpcq.loop.plant.Plant`), the one closed-loop engine (:mod:`~mpcq.loop.rollout`:
:func:`~mpcq.loop.rollout.simulate`, :class:`~mpcq.loop.rollout.LoopState`, the controllers),
random channel dropout (:mod:`~mpcq.loop.dropout`) and the closed-loop test protocols
(:mod:`~mpcq.loop.protocol`).
"""

from mpcq.loop.dropout import ChannelDropout
from mpcq.loop.mpc import MPC, BatchSolution, Solution
from mpcq.loop.plant import Plant
from mpcq.loop.protocol import PAPER_TEST_PROTOCOL, SPHERE_TEST_PROTOCOL, ClosedLoopProtocol, default_protocol
from mpcq.loop.rollout import LoopState, Trajectory, simulate, total_cost

__all__ = [
    "MPC",
    "PAPER_TEST_PROTOCOL",
    "SPHERE_TEST_PROTOCOL",
    "BatchSolution",
    "ChannelDropout",
    "ClosedLoopProtocol",
    "LoopState",
    "Plant",
    "Solution",
    "Trajectory",
    "default_protocol",
    "simulate",
    "total_cost",
]
