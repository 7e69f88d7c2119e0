"""Layer ``loop`` (docs/design.md §4): the controller against the plant.

The receding-horizon controller :class:`~mpcq.loop.mpc.MPC`, the one plant step
(:class:`~mpcq.loop.plant.Plant`), the one closed-loop engine (:mod:`~mpcq.loop.rollout`:
:func:`~mpcq.loop.rollout.simulate`, :class:`~mpcq.loop.rollout.LoopState`, the controllers),
random channel dropout (:mod:`~mpcq.loop.dropout`), the closed-loop test protocols
(:mod:`~mpcq.loop.protocol`), models that move (:class:`~mpcq.loop.plant.ModelSchedule`) and the
observers of output feedback (:class:`~mpcq.loop.observer.Observer`).
"""

from mpcq.loop.dropout import ChannelDropout
from mpcq.loop.mpc import MPC, BatchSolution, Solution
from mpcq.loop.observer import Observer
from mpcq.loop.plant import ModelSchedule, Plant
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
    "ModelSchedule",
    "Observer",
    "Plant",
    "Solution",
    "Trajectory",
    "default_protocol",
    "simulate",
    "total_cost",
]
