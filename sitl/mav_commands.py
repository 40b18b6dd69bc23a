"""COMMAND_LONG / COMMAND_INT: one handler per MAV_CMD, always answered by one COMMAND_ACK.

A handler (:data:`COMMANDS`) looks at the seven parameters and the vehicle's
:class:`~sitl.state.VehicleState` and returns a :class:`Reply`: a MAV_RESULT, optionally a
mode-machine :class:`~sitl.modes.Input` to run, and optionally a stream to send once after the
ack (REQUEST_MESSAGE sends the message after acknowledging it, as PX4 does). :func:`decide`
picks the handler; the vehicle (``sitl.vehicle``) runs the input and queues the ack with
:func:`ack_result`: if the mode machine refuses the input the ack becomes TEMPORARILY_REJECTED
and the reason goes out as a critical STATUSTEXT. A command nobody handles is UNSUPPORTED
(counted as ``unknown_command``); DENIED means malformed parameters (``rejected_command``).

PX4 conventions kept: ARM_DISARM with param2 = 21196 forces the disarm (MAVSDK ``kill``);
NAV_TAKEOFF param7 is an AMSL altitude (relative to ``home_lla``) that, when more than 0.5 m
above home, replaces MIS_TAKEOFF_ALT for this and later takeoffs; DO_SET_MODE takes PX4's
custom main/sub mode in param2/param3 (``sitl.modes.SET_MODE_INPUTS``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import modes, physics, telemetry
from .modes import Input
from .peer_link import Link
from .state import VehicleState

PX4_FORCE_DISARM_MAGIC = 21196  # ARM_DISARM param2: disarm even in the air (PX4 convention)
MIN_TAKEOFF_ALT_M = 0.5  # a NAV_TAKEOFF altitude at most this far above home is ignored

Params = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class Reply:
    """What a command handler decided (before the mode machine has its say)."""

    result: int = mavlink.MAV_RESULT_ACCEPTED
    inp: Input | None = None
    stream: int | None = None  # a stream (telemetry.ENCODERS) to send after the COMMAND_ACK


def params_of(msg: Any) -> Params:
    """The seven parameters of a COMMAND_LONG, or of a COMMAND_INT (x, y as floats)."""
    if msg.get_type() == "COMMAND_LONG":
        return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                msg.param7)
    return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)


def decide(v: VehicleState, cmd: int, ps: Params, link: Link) -> Reply:
    """What to do about command ``cmd`` arriving on ``link``: its handler's :class:`Reply`."""
    handler = COMMANDS.get(cmd)
    if handler is None:
        v.counters.unknown_command += 1
        return Reply(mavlink.MAV_RESULT_UNSUPPORTED)
    return handler(v, ps, link)


def ack_result(v: VehicleState, reply: Reply, refused: bool) -> int:
    """The COMMAND_ACK's MAV_RESULT once the mode machine has run ``reply.inp`` (``refused``:
    it did not accept it); counts ``rejected_command``."""
    if refused:
        v.counters.rejected_command += 1
        return int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    if reply.inp is None and reply.result == mavlink.MAV_RESULT_DENIED:
        v.counters.rejected_command += 1
    return reply.result


def _msgid(p: float) -> int:
    return int(p) if math.isfinite(p) else -1


def _arm_disarm(v: VehicleState, ps: Params, link: Link) -> Reply:
    if ps[0] == 1.0:
        return Reply(inp=Input.ARM)
    if ps[0] == 0.0:
        return Reply(inp=Input.FORCE_DISARM if ps[1] == PX4_FORCE_DISARM_MAGIC else Input.DISARM)
    return Reply(mavlink.MAV_RESULT_DENIED)


def _takeoff(v: VehicleState, ps: Params, link: Link) -> Reply:
    above_home_m = ps[6] - v.home_lla[2]
    v.takeoff_alt_override = (
        above_home_m if math.isfinite(ps[6]) and above_home_m > MIN_TAKEOFF_ALT_M else None
    )
    return Reply(inp=Input.TAKEOFF)


def _mode_input(inp: Input) -> Callable[[VehicleState, Params, Link], Reply]:
    """A command that is just one mode-machine input (LAND, RTL)."""
    return lambda v, ps, link: Reply(inp=inp)


def _set_mode(v: VehicleState, ps: Params, link: Link) -> Reply:
    offboard = math.isfinite(ps[1]) and ps[1] == modes.PX4_MAIN_OFFBOARD
    if not physics.finite(ps[1], ps[2]) and not offboard:  # offboard needs no sub mode
        return Reply(mavlink.MAV_RESULT_DENIED)
    sub = int(ps[2]) if math.isfinite(ps[2]) else 0
    main = int(ps[1])
    inp = modes.SET_MODE_INPUTS.get((main, 0 if main == modes.PX4_MAIN_OFFBOARD else sub))
    if inp is None:
        telemetry.statustext(v, mavlink.MAV_SEVERITY_WARNING, f"mode {main}/{sub} not supported",
                             link)
        return Reply(mavlink.MAV_RESULT_UNSUPPORTED)
    return Reply(inp=inp)


def _set_message_interval(v: VehicleState, ps: Params, link: Link) -> Reply:
    """param1 msgid, param2 interval µs: 0 = default rate, < 0 = off."""
    if not physics.finite(ps[0], ps[1]):
        v.counters.rejected_command += 1  # and once more by ack_result(), for DENIED
        return Reply(mavlink.MAV_RESULT_DENIED)
    mid, us = int(ps[0]), ps[1]
    if mid not in telemetry.ENCODERS or mid == telemetry.AUTOPILOT_VERSION:
        return Reply(mavlink.MAV_RESULT_UNSUPPORTED)
    if us == 0:
        link.reset_interval(mid, v.now)
    elif us < 0:
        link.set_interval(mid, 0.0, v.now)
    else:
        link.set_interval(mid, max(us / 1e6, telemetry.MIN_STREAM_INTERVAL_S), v.now)
    return Reply()


def _get_message_interval(v: VehicleState, ps: Params, link: Link) -> Reply:
    mid = _msgid(ps[0])
    if mid not in link.intervals:
        return Reply(mavlink.MAV_RESULT_UNSUPPORTED)
    iv = link.intervals[mid]
    link.mav.message_interval_send(mid, int(iv * 1e6) if iv > 0 else -1)
    return Reply()


def _request_message(v: VehicleState, ps: Params, link: Link) -> Reply:
    mid = _msgid(ps[0])
    if mid not in telemetry.ENCODERS:
        return Reply(mavlink.MAV_RESULT_UNSUPPORTED)
    return Reply(stream=mid)


def _request_capabilities(v: VehicleState, ps: Params, link: Link) -> Reply:
    return Reply(stream=telemetry.AUTOPILOT_VERSION)


COMMANDS: dict[int, Callable[[VehicleState, Params, Link], Reply]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: _mode_input(Input.LAND),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _mode_input(Input.RTL),
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
}
