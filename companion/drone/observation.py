"""What one tick of a drone sees and what it decides, as values.

The shell (:mod:`companion.shell.app`) builds one immutable :class:`Observation` per tick — the
newest position sample, the autopilot's status and one snapshot of the swarm link — and hands
it to :meth:`companion.drone.tick.DroneCore.tick`, which returns a :class:`TickOut`: the
setpoint to stream, the actions to perform, the messages to publish and the flight-log row.
Nothing in :mod:`companion.drone` reads a clock, a socket or a live object.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.flight.machine import Action
from companion.link.autopilot.protocol import AutopilotStatus, PositionSample, SetpointKind, Vec3
from companion.link.swarm.store import LinkSnapshot
from companion.link.swarm.wire import AgentState
from companion.logs.flight_log import LogRow


@dataclass(frozen=True, slots=True)
class Observation:
    """One tick's inputs. ``now_s`` is monotonic, ``unix_s`` the wall clock (for the wire)."""

    now_s: float
    unix_s: float
    sample: PositionSample | None
    status: AutopilotStatus
    link: LinkSnapshot


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One offboard setpoint, local NED (see
    :meth:`companion.link.autopilot.protocol.Autopilot`)."""

    kind: SetpointKind
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3


@dataclass(frozen=True, slots=True)
class TickOut:
    """What one tick decided. ``row`` is the flight-log row (the shell sets ``latency_ms``)."""

    actions: tuple[Action, ...] = ()
    notes: tuple[str, ...] = ()
    setpoint: Setpoint | None = None
    state_msg: AgentState | None = None
    state_due: bool = False  # the state goes to the ring neighbours this tick
    roster_due: bool = False
    neighbours: tuple[int | None, int | None] = (None, None)
    row: LogRow[float] | None = None
