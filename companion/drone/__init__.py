"""One drone's logic per tick, without I/O: :class:`DroneCore` and the values it trades.

See :mod:`companion.drone.core` for the orchestration and the policy modules beside it.
"""

from companion.drone.core import DroneCore
from companion.drone.observation import Observation, Setpoint, TickOut

__all__ = ["DroneCore", "Observation", "Setpoint", "TickOut"]
