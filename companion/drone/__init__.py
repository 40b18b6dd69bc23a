"""One drone's logic per tick, without I/O (see :mod:`companion.drone.core`)."""

from companion.drone.core import DroneCore, Setpoint, TickOut

__all__ = ["DroneCore", "Setpoint", "TickOut"]
