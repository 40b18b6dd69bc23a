"""One drone's logic per tick, without I/O: :class:`DroneCore` and the values it trades.

:class:`DroneCore` orchestrates; the policies live beside it, each with its constants:
:mod:`~companion.drone.ring_view` (who is in the ring, phases now),
:mod:`~companion.drone.watch` (failsafes, take-off and join progress),
:mod:`~companion.drone.identity` (a duplicate id, the start gate),
:mod:`~companion.drone.mode_confirm` (land, hold and return retried until confirmed),
:mod:`~companion.drone.guard` (the separation guard), :mod:`~companion.drone.accuracy` (the
positioning rule in the air), :mod:`~companion.drone.holding` (why the formation holds),
:mod:`~companion.drone.joining` (the deconflicted join),
:mod:`~companion.drone.transit` (leaving by transit layers), :mod:`~companion.drone.announce`
(what goes to the others, and when) and :mod:`~companion.drone.setpoints` (setpoint shaping).
What a move of the flight machine does to this bookkeeping is the machine's to say
(:data:`~companion.flight.machine.ON_ENTRY`, :data:`~companion.flight.machine.ON_ACTION`);
:meth:`DroneCore.handle` performs it. The asyncio shell (:mod:`companion.shell.app`) builds one
:class:`~companion.drone.observation.Observation` per tick, performs the actions the core
returns (arm, take off, …) and reports their outcomes back with :meth:`DroneCore.handle`,
:meth:`DroneCore.on_armed` and :meth:`DroneCore.on_offboard_started`.

Joining is the formation law itself with ``limits.join_speed_m_s`` as its speed limit: from
wherever the drone is, it flies to the curve point at its own phase at bounded speed, so there
is no setpoint jump when it reaches the curve and the full limits take over.

:mod:`~companion.drone.air_hold` keeps every land it took going to the ground.
"""

from companion.drone.observation import Observation, Setpoint, TickOut
from companion.drone.tick import DroneCore

__all__ = ["DroneCore", "Observation", "Setpoint", "TickOut"]
