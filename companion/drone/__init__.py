"""One drone's logic per tick, without I/O: :class:`DroneCore` and the values it trades.

See :mod:`companion.drone.tick` for the orchestration and the policy modules beside it.
"""

from companion.drone.observation import Observation, Setpoint, TickOut
from companion.drone.tick import DroneCore

__all__ = ["DroneCore", "Observation", "Setpoint", "TickOut"]
