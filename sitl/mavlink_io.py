"""MAVLink input of one vehicle: parse, check the target, dispatch; setpoints; parameters.

:meth:`MavlinkIO.parse` parses one datagram from a link; the vehicle (``sitl.vehicle``) hands
every message to :meth:`MavlinkIO.handle`, which runs the handler for its type in
:data:`HANDLERS` (any other type is counted as ``ignored_message``) and returns what only the
vehicle can carry out, an :data:`Intent`: a decided command (:class:`Command`: run its
mode-machine input, then the ack), a new setpoint for the autopilot (:class:`NewSetpoint`),
changed parameters (:class:`ParamsChanged`) or a mission-protocol message for the geofence
(:class:`Mission`). Nothing raises on bad input: garbage is counted as ``malformed`` (an
exception while handling a message too, with a rate-limited warning, :meth:`MavlinkIO.failed`),
messages addressed to another system or component as ``foreign_target``. Replies go out on the
link the request came in on, except PARAM_VALUE after PARAM_SET, which PX4 broadcasts on every
link.

* SET_POSITION_TARGET_LOCAL_NED is decoded by :func:`decode_setpoint`: only MAV_FRAME_LOCAL_NED,
  and each of the position, velocity and acceleration groups of ``type_mask`` is used whole or
  ignored whole (as MAVSDK sends them); force, partial groups and "nothing used" are refused,
  and so is NaN/inf in a used field. The autopilot flies the last accepted setpoint.
* COMMAND_LONG / COMMAND_INT go to ``sitl.mav_commands`` (one COMMAND_ACK each).
* PARAM_REQUEST_LIST / _READ / PARAM_SET: the table of ``sitl.params``.
* MISSION_COUNT / _ITEM_INT / _REQUEST(_INT) / _REQUEST_LIST / _CLEAR_ALL / _ACK: the
  geofence's mission protocol (:class:`~sitl.fence.Geofence`, ``mission_type`` FENCE).
* SET_GPS_GLOBAL_ORIGIN moves the vehicle's local origin (an EKF origin reset, see
  :meth:`~sitl.state.VehicleState.set_origin`); GPS_GLOBAL_ORIGIN then goes out on every link.
* PING and TIMESYNC requests are answered; HEARTBEAT of peers is accepted silently.

Warnings (STATUSTEXT) about bad input are sent at most once a second per kind, so a bad stream
cannot flood the link.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import mav_commands, mavlink_wire, physics
from .fence import MISSION_HANDLERS
from .geodesy import lla_to_ned
from .navigator import Setpoint
from .peer_link import COMPONENT_ID, Link
from .state import VehicleState
from .telemetry import statustext

WARN_INTERVAL_S = 1.0

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (1 = ignore)
IGNORE_POS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
IGNORE_VEL = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
IGNORE_ACC = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
FORCE_SET = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


@dataclass(frozen=True)
class Refused:
    """Why a setpoint was refused: ``bad`` = NaN/inf (else unsupported), warning key and text."""

    bad: bool
    key: str
    text: str


def _group_used(mask: int, bits: int) -> bool | None:
    """A type_mask group: True = used, False = ignored, None = partly ignored (unsupported)."""
    if mask & bits == bits:
        return False
    return True if mask & bits == 0 else None


def decode_setpoint(msg: Any) -> Setpoint | Refused:
    """SET_POSITION_TARGET_LOCAL_NED → :class:`Setpoint`, or why it is refused."""
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        return Refused(False, "frame", f"setpoint frame {msg.coordinate_frame} unsupported")
    m = msg.type_mask
    groups = [_group_used(m, bits) for bits in (IGNORE_POS, IGNORE_VEL, IGNORE_ACC)]
    if None in groups or m & FORCE_SET or not any(groups):
        return Refused(False, "mask", f"setpoint type_mask 0x{m:04X} unsupported")
    use_pos, use_vel, use_acc = groups
    sp = Setpoint()
    vals: list[float] = []
    if use_pos:
        sp.pos = (msg.x, msg.y, msg.z)
        vals += sp.pos
    if use_vel:
        sp.vel = (msg.vx, msg.vy, msg.vz)
        vals += sp.vel
    if use_acc:
        sp.acc = (msg.afx, msg.afy, msg.afz)
        vals += sp.acc
    if not m & IGNORE_YAW:
        sp.yaw = msg.yaw
        vals.append(msg.yaw)
    if not m & IGNORE_YAW_RATE:
        sp.yaw_rate = msg.yaw_rate
        vals.append(msg.yaw_rate)
    if not physics.finite(*vals):
        return Refused(True, "nan", "setpoint rejected: NaN/inf in a used field")
    return sp


@dataclass(frozen=True)
class Command:
    """A command decided by ``sitl.mav_commands``: its id, the handler's reply, the message."""

    command: int
    reply: mav_commands.Reply
    src: Any


@dataclass(frozen=True)
class NewSetpoint:
    """An accepted offboard setpoint, for the autopilot."""

    setpoint: Setpoint


@dataclass(frozen=True)
class ParamsChanged:
    """A PARAM_SET changed a value: the controller limits are to be recomputed."""


@dataclass(frozen=True)
class Mission:
    """A mission-protocol message addressed to this vehicle, for its geofence."""

    msg: Any


#: What a handled message leaves for the vehicle to do (``None``: nothing).
Intent = Command | NewSetpoint | ParamsChanged | Mission | None


def _param_name(msg: Any) -> str:
    return msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""


class MavlinkIO:
    """Receives and answers MAVLink for the vehicle whose state is ``vs``; also its acks."""

    def __init__(self, vs: VehicleState) -> None:
        self.vs = vs
        self._last_warn: dict[str, float] = {}

    # ---------------------------------------------------------------- output
    def warn_limited(self, key: str, text: str, link: Link | None) -> None:
        """STATUSTEXT at most once a second per kind, so a bad stream cannot flood the link."""
        now = self.vs.now
        if now - self._last_warn.get(key, -math.inf) >= WARN_INTERVAL_S:
            self._last_warn[key] = now
            statustext(self.vs, mavlink.MAV_SEVERITY_WARNING, text, link)

    def ack(self, link: Link, command: int, result: int, src: Any) -> None:
        link.mav.command_ack_send(command, result, 0, 0, src.get_srcSystem(),
                                  src.get_srcComponent())

    # ---------------------------------------------------------------- input
    def parse(self, data: bytes, link: Link) -> list[Any]:
        """The good messages of one datagram from a peer (garbage counted). Never raises."""
        counters = self.vs.counters
        fast = mavlink_wire.parse_setpoint(data, link.mav)  # the hot message, without pymavlink
        if fast is not None:
            counters.rx_packets += 1
            return [fast]
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even in robust mode
            counters.malformed += 1
            return []
        good = []
        for msg in msgs:
            counters.rx_packets += 1
            if msg.get_type() == "BAD_DATA":
                counters.malformed += 1
            else:
                good.append(msg)
        return good

    def failed(self, e: Exception, link: Link) -> None:
        """Handling a message raised ``e``: a bug must not kill the fleet; count it as
        malformed."""
        self.vs.counters.malformed += 1
        self.warn_limited("exc", f"input error: {type(e).__name__}", link)

    def handle(self, msg: Any, link: Link) -> Intent:
        """Handle one decoded MAVLink message arriving on ``link``; what is left to do."""
        handler = HANDLERS.get(msg.get_type())
        if handler is None:
            self.vs.counters.ignored_message += 1
            return None
        return handler(self, msg, link)

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.vs.sysid) or tc not in (0, COMPONENT_ID):
            self.vs.counters.foreign_target += 1
            return False
        return True

    # ---------------------------------------------------------------- handlers
    def _heartbeat(self, msg: Any, link: Link) -> Intent:
        return None  # a peer's heartbeat: nothing to do (the fleet already learnt its address)

    def _set_position_target(self, msg: Any, link: Link) -> Intent:
        if not self._for_me(msg):
            return None
        sp = decode_setpoint(msg)
        if isinstance(sp, Refused):
            if sp.bad:
                self.vs.counters.bad_setpoint += 1
            else:
                self.vs.counters.unsupported_setpoint += 1
            self.warn_limited(sp.key, sp.text, link)
            return None
        return NewSetpoint(sp)

    def _command(self, msg: Any, link: Link) -> Intent:
        if not self._for_me(msg):
            return None
        reply = mav_commands.decide(self.vs, msg.command, mav_commands.params_of(msg), link)
        return Command(msg.command, reply, msg)

    def _param_request_list(self, msg: Any, link: Link) -> Intent:
        if self._for_me(msg):
            for i in range(len(self.vs.params)):
                self.send_param(i, link)
        return None

    def _param_request_read(self, msg: Any, link: Link) -> Intent:
        if not self._for_me(msg):
            return None
        params, name = self.vs.params, _param_name(msg)
        idx = params.index(name, -1) if msg.param_index < 0 else msg.param_index
        if idx is None or not 0 <= idx < len(params):
            self.vs.counters.bad_param += 1
            self.warn_limited("param", f"unknown parameter {name[:30]}", link)
            return None
        self.send_param(idx, link)
        return None

    def _param_set(self, msg: Any, link: Link) -> Intent:
        if not self._for_me(msg):
            return None
        v, name = self.vs, _param_name(msg)
        idx = v.params.index(name)
        if idx is None:
            v.counters.bad_param += 1
            self.warn_limited("param", f"unknown parameter {name[:30]}", link)
            return None
        p = v.params[idx]
        value = p.decode(msg.param_value, msg.param_type)
        changed = p.accepts(value)
        if changed:
            p.set(value)
        else:
            v.counters.bad_param += 1
            self.warn_limited("param", f"{name}: value refused", link)
        for lk in v.links:  # PX4 broadcasts the (new or unchanged) value
            self.send_param(idx, lk)
        return ParamsChanged() if changed else None

    def send_param(self, i: int, link: Link) -> None:
        p = self.vs.params[i]
        link.mav.param_value_send(p.name.encode(), p.wire_value, p.wire_type, len(self.vs.params),
                                  i)

    def _set_gps_global_origin(self, msg: Any, link: Link) -> Intent:
        if not self._for_me(msg):
            return None
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.vs.counters.ignored_message += 1
            self.warn_limited("origin", "SET_GPS_GLOBAL_ORIGIN out of range", link)
            return None
        self.vs.set_origin(lla_to_ned((lat, lon, msg.altitude / 1000.0), self.vs.home_lla))
        return None

    def _mission(self, msg: Any, link: Link) -> Intent:
        return Mission(msg) if self._for_me(msg) else None

    def _ping(self, msg: Any, link: Link) -> Intent:
        if msg.target_system == 0:  # a request (a reply names its target)
            link.mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(),
                               msg.get_srcComponent())
        return None

    def _timesync(self, msg: Any, link: Link) -> Intent:
        if msg.tc1 == 0:  # a request (a reply carries our time in tc1)
            link.mav.timesync_send(int(self.vs.now * 1e9), msg.ts1)
        return None


# message type -> handler; any other type is counted as ignored_message
HANDLERS: dict[str, Callable[[MavlinkIO, Any, Link], Intent]] = {
    "HEARTBEAT": MavlinkIO._heartbeat,
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkIO._set_position_target,
    "COMMAND_LONG": MavlinkIO._command,
    "COMMAND_INT": MavlinkIO._command,
    "PARAM_REQUEST_LIST": MavlinkIO._param_request_list,
    "PARAM_REQUEST_READ": MavlinkIO._param_request_read,
    "PARAM_SET": MavlinkIO._param_set,
    "SET_GPS_GLOBAL_ORIGIN": MavlinkIO._set_gps_global_origin,
    "PING": MavlinkIO._ping,
    "TIMESYNC": MavlinkIO._timesync,
    **{name: MavlinkIO._mission for name in MISSION_HANDLERS},
}
