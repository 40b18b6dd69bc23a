"""Compact, versioned binary encodings of what drones say to each other over the swarm link.

Pure: ``struct`` and ``math`` only (plus the project's error classes). Both messages are
little-endian, fixed length, and start with a two-byte header ``(magic, version)``; the magic
byte names the message kind, so a state sent to a command key (or garbage) is rejected instead
of misread.

``AgentState`` (96 bytes, magic ``b"S"``, version 5)::

    B magic  B version  H agent_id  I seq  d time_s  d phase_rad  d phase_rate_rad_s
    B flight_state  H n_live  f pos_error_m (NaN = no reference)
    f north_m  f east_m  f down_m (local NED position, NaN = unknown; for separation)
    H cmd_accepted  H cmd_rejected (operator commands this drone took / refused, saturating)
    I instance (random per companion process)  f uptime_s (seconds since that process started)
    B flags (bit 0 armed, 1 in air, 2 local position ok, 3 global origin ok: the autopilot's
      own view; bit 4 the sender's formation holds for a reason of its own; bit 5 its
      separation guard pushes it off another drone, drone/guard.py)
    B battery % (255 = unknown)  B GPS fix type (MAVLink GPS_FIX_TYPE, 255 = unknown)
    B the autopilot's flight mode (index in :data:`FLIGHT_MODES`)
    — the autopilot's own view, for ``companion status``
    B transit layer (1.. while leaving: the layer it climbs to and crosses at; 0 none)
    B hold_why (why it holds in the air: drone/air_hold.py's HoldWhy; 0 it does not)
    f state_age_s (seconds in its flight state)
    B obl_action  f obl_loss_s  f land_speed_m_s (its PX4's COM_OBL_RC_ACT, COM_OF_LOSS_T and
      MPC_LAND_SPEED: what its vehicle does when its companion dies, drone/orphan_plan.py;
      255 / −1 unknown)
    B refused_code  I refused_tag (the last operator command it refused and why: a code of
      :data:`REFUSALS`, and :func:`command_tag` of that command's counter; 0 none)
    f eph_m  f epv_m (its autopilot's reported accuracy, m, 1 σ; −1 unknown)
    B failsafe (its last failsafe's reason: a code of flight/checks.py's FAILSAFE_REASONS;
      0 none)

A roster entry is an ``AgentState`` followed by the ids whose liveliness the sender sees
(itself included), ``H`` each, strictly increasing, at most :data:`MAX_HEARD`
(:func:`encode_roster`): a drone knows by the others' entries whether they hear it. A bare state
(no ids) is an entry that says nothing about whom its sender hears.

``OperatorCommand`` (23 bytes, magic ``b"C"``, version 3)::

    B magic  B version  B command code  H target (0xFFFF = whole swarm)  H operator_id
    Q counter  d time_s

``counter`` is the sending tool's random session (high 32 bits) and the command's sequence in
that session (low 32 bits): a receiver takes a command only if its sequence is above the last
one it took from that session of that ``operator_id`` (:func:`operator_id` of the operator's
name), so a captured command cannot be replayed after a later one, and no wall clock decides
(:mod:`companion.link.swarm.command_gate`). ``time_s`` is informational.

Agent ids are ``0 .. MAX_AGENT_ID`` (65534; 65535 is reserved for "whole swarm").
``decode_*`` raises :class:`WireError` for a wrong length, magic or version, a non-finite,
out-of-range or physically absurd number (a time beyond :data:`MAX_TIME_S`, a phase beyond
±2π, a phase rate beyond :data:`MAX_PHASE_RATE_RAD_S`, a position beyond :data:`MAX_POS_M`), or
an unknown command; ``encode_*`` raises it for values that cannot be encoded. Nothing else
escapes either function.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Final

from companion.link.swarm.wire_checks import (
    WireError,
    as_bytes,
    check_header,
    check_int,
    check_within,
)

__all__ = [
    "COMMANDS",
    "COMMAND_CODES",
    "MAX_AGENT_ID",
    "MAX_SEQ",
    "MAX_TIME_S",
    "AgentState",
    "OperatorCommand",
    "WireError",
    "decode_command",
    "decode_roster",
    "decode_state",
    "encode_command",
    "encode_roster",
    "encode_state",
    "operator_id",
]

VERSION: Final = 3  # of the command message
STATE_VERSION: Final = 5
MAX_AGENT_ID: Final = 0xFFFE
_ALL_TARGET: Final = 0xFFFF
MAX_SEQ: Final = 0xFFFF_FFFF
MAX_COUNTER: Final = 0xFFFF_FFFF_FFFF_FFFF
MAX_FLIGHT_STATE: Final = 0xFF
MAX_N_LIVE: Final = 0xFFFF
MAX_U16: Final = 0xFFFF
#: Plausibility bounds: anything beyond is rejected as absurd, not merely out of range.
MAX_TIME_S: Final = 1e10  # UNIX seconds (the year 2286); 0 is allowed (a board without an RTC)
MAX_PHASE_RAD: Final = 2.0 * math.pi
MAX_PHASE_RATE_RAD_S: Final = 50.0
MAX_POS_M: Final = 1e5
MAX_UPTIME_S: Final = 1e8  # three years of one process
UNKNOWN_U8: Final = 0xFF
#: An unknown non-negative float field (not NaN: states compare equal field by field).
UNKNOWN_F: Final = -1.0
AP_ARMED, AP_IN_AIR, AP_LOCAL_OK, AP_ORIGIN_OK = 1, 2, 4, 8
#: Not the autopilot's: the sender's formation holds for a reason of its own (drone/holding.py).
FORMATION_HELD: Final = 16
#: Not the autopilot's: the sender's separation guard pushes it off another drone (guard.py).
GUARD_ACTIVE: Final = 32
MAX_FLAGS: Final = 0x3F
#: A reported accuracy beyond this (m) is absurd.
MAX_ACCURACY_M: Final = 1e4
MAX_HOLD_WHY: Final = 15
#: Why a drone refused an operator command it had received whole and for itself.
REFUSALS: Final[dict[int, str]] = {
    1: "not accepted in its flight state",
    2: "the start gate: not enough of the swarm in sight, or its id unconfirmed",
}
REFUSED_NOT_NOW, REFUSED_START_GATE = 1, 2
MAX_OBL_ACTION: Final = 7
#: Autopilot flight modes by wire code (MAVSDK's FlightMode names, in its order).
FLIGHT_MODES: Final[tuple[str, ...]] = (
    "UNKNOWN", "READY", "TAKEOFF", "HOLD", "MISSION", "RETURN_TO_LAUNCH", "LAND", "OFFBOARD",
    "FOLLOW_ME", "MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE")

#: A roster entry lists at most this many ids its sender hears (``swarm.drones``' own bound).
MAX_HEARD: Final = 1000

_STATE_MAGIC: Final = 0x53  # "S"
_COMMAND_MAGIC: Final = 0x43  # "C"
_STATE: Final = struct.Struct("<BBHIdddBHffffHHIfBBBBBBfBffBIffB")
_COMMAND: Final = struct.Struct("<BBBHHQd")
#: An encoded state's length, bytes.
STATE_BYTES: Final = _STATE.size

#: Each operator command's code on the wire, written out: a code, once sent, never changes
#: (the names are :data:`companion.flight.machine.OPERATOR_COMMANDS`' keys).
COMMAND_CODES: Final[dict[str, int]] = {"start": 1, "hold": 2, "land": 3, "return": 4, "stop": 5}
#: The operator commands in wire-code order.
COMMANDS: Final[tuple[str, ...]] = ("start", "hold", "land", "return", "stop")
_COMMAND_NAME: Final = {code: name for name, code in COMMAND_CODES.items()}


@dataclass(frozen=True, slots=True, kw_only=True)
class AgentState:
    """One drone's ring state, as published at ``control.state_rate_hz`` and in the roster.
    Built with keywords only (28 fields).

    ``time_s`` is the sender's UNIX time (s) at which ``phase_rad`` was sampled, so that the
    receiver can extrapolate by ``phase_rate_rad_s``. ``seq`` counts the sender's messages.
    ``flight_state`` is the flight sequence's state code (0..255, defined by ``flight/``).
    ``n_live`` is how many agents the sender currently counts in the ring (itself included).
    """

    agent_id: int
    seq: int
    time_s: float
    phase_rad: float
    phase_rate_rad_s: float
    flight_state: int
    n_live: int
    pos_error_m: float = math.nan
    """Distance from the drone to its reference point (m); NaN when it has none (status only)."""
    pos_ned_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """Local NED position (m, float32 on the wire); ring neighbours keep their distance by it."""
    cmd_accepted: int = 0
    """Operator commands this drone has taken since it started (saturates at 65535)."""
    cmd_rejected: int = 0
    """Operator commands it refused: malformed, replayed, not for it (saturates at 65535)."""
    instance: int = 0
    """Random per companion process: two processes announcing one id tell each other apart."""
    uptime_s: float = 0.0
    """Seconds since that process started (float32): the newcomer of two is the younger."""
    autopilot_flags: int = 0
    """Bit 0 armed, 1 in air, 2 local position ok, 3 global origin ok (see :data:`AP_ARMED`);
    bit 4 :data:`FORMATION_HELD`."""
    battery_pct: int = UNKNOWN_U8
    """The autopilot's battery charge, 0..100 %, or 255 when not reported."""
    gps_fix: int = UNKNOWN_U8
    """MAVLink GPS_FIX_TYPE (0 none … 6 RTK fixed), or 255 when not reported."""
    flight_mode: int = 0
    """The autopilot's flight mode: an index in :data:`FLIGHT_MODES` (0 unknown)."""
    layer: int = 0
    """While leaving: the transit layer it flies to (1 the lowest; drone/leaving.py); 0 none."""
    hold_why: int = 0
    """Why it holds in the air (drone/air_hold.py's ``HoldWhy``, 0..:data:`MAX_HOLD_WHY`)."""
    state_age_s: float = 0.0
    """Seconds since it entered its flight state (float32)."""
    obl_action: int = UNKNOWN_U8
    """Its PX4's ``COM_OBL_RC_ACT`` (0..7), 255 unknown: what its vehicle does when its
    companion dies (drone/orphan_plan.py)."""
    obl_loss_s: float = UNKNOWN_F
    """Its PX4's ``COM_OF_LOSS_T`` (s, float32), :data:`UNKNOWN_F` (−1) unknown."""
    land_speed_m_s: float = UNKNOWN_F
    """Its PX4's ``MPC_LAND_SPEED`` (m/s, float32), :data:`UNKNOWN_F` (−1) unknown."""
    refused_code: int = 0
    """Why it refused the last operator command it refused (:data:`REFUSALS`; 0 none)."""
    refused_tag: int = 0
    """:func:`command_tag` of that command's counter: the tool that sent it knows it."""
    eph_m: float = UNKNOWN_F
    """Its autopilot's reported horizontal accuracy (m, 1 σ, float32), −1 unknown."""
    epv_m: float = UNKNOWN_F
    """Its autopilot's reported vertical accuracy (m, 1 σ, float32), −1 unknown."""
    failsafe: int = 0
    """Its last failsafe's reason (flight/checks.py's ``FAILSAFE_REASONS``; 0 none)."""


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """An operator's command to one drone (``target_id``) or to the whole swarm (``None``).

    ``counter``: the sender's session (high 32 bits) and the command's sequence in it (low 32
    bits); receivers take only a sequence above the last one taken from that session of
    operator ``operator_id`` (repeats of one command share it); ``time_s`` is the sender's UNIX
    time when it was issued (informational: no decision depends on it).
    """

    command: str
    target_id: int | None
    counter: int
    time_s: float
    operator_id: int = 0


def command_tag(counter: int) -> int:
    """A command's 32-bit tag, for a drone to name the command it refused: its counter's
    session and sequence folded together."""
    return (counter ^ (counter >> 32)) & MAX_SEQ


def operator_id(name: str) -> int:
    """The 16-bit wire id of the operator called ``name`` (CRC-32 of the name, low 16 bits)."""
    return zlib.crc32(name.encode("utf-8")) & MAX_U16


def _check_state(s: AgentState) -> None:
    check_int("agent_id", s.agent_id, 0, MAX_AGENT_ID)
    check_int("seq", s.seq, 0, MAX_SEQ)
    check_within("time_s", s.time_s, 0.0, MAX_TIME_S)
    check_within("phase_rad", s.phase_rad, -MAX_PHASE_RAD, MAX_PHASE_RAD)
    check_within("phase_rate_rad_s", s.phase_rate_rad_s, -MAX_PHASE_RATE_RAD_S,
                  MAX_PHASE_RATE_RAD_S)
    check_int("flight_state", s.flight_state, 0, MAX_FLIGHT_STATE)
    check_int("n_live", s.n_live, 1, MAX_N_LIVE)
    if not (math.isnan(s.pos_error_m) or 0.0 <= s.pos_error_m <= MAX_POS_M):
        raise WireError(f"pos_error_m must be in [0, {MAX_POS_M:g}] m, or NaN, "
                        f"got {s.pos_error_m!r}")
    if len(s.pos_ned_m) != 3 or any(math.isinf(v) or abs(v) > MAX_POS_M for v in s.pos_ned_m):
        raise WireError(f"pos_ned_m must be 3 numbers within ±{MAX_POS_M:g} m, or NaN, "
                        f"got {s.pos_ned_m!r}")
    check_int("cmd_accepted", s.cmd_accepted, 0, MAX_U16)
    check_int("cmd_rejected", s.cmd_rejected, 0, MAX_U16)
    check_int("instance", s.instance, 0, MAX_SEQ)
    check_int("autopilot_flags", s.autopilot_flags, 0, MAX_FLAGS)
    if s.battery_pct != UNKNOWN_U8:
        check_int("battery_pct", s.battery_pct, 0, 100)
    if s.gps_fix != UNKNOWN_U8:
        check_int("gps_fix", s.gps_fix, 0, 8)
    check_int("flight_mode", s.flight_mode, 0, len(FLIGHT_MODES) - 1)
    check_within("uptime_s", s.uptime_s, 0.0, MAX_UPTIME_S)
    check_int("layer", s.layer, 0, 0xFF)
    check_int("hold_why", s.hold_why, 0, MAX_HOLD_WHY)
    check_within("state_age_s", s.state_age_s, 0.0, MAX_UPTIME_S)
    if s.obl_action != UNKNOWN_U8:
        check_int("obl_action", s.obl_action, 0, MAX_OBL_ACTION)
    check_int("refused_code", s.refused_code, 0, 0xFF)
    check_int("refused_tag", s.refused_tag, 0, MAX_SEQ)
    check_int("failsafe", s.failsafe, 0, 0xFF)
    for name, v, hi in (("obl_loss_s", s.obl_loss_s, 600.0),
                        ("land_speed_m_s", s.land_speed_m_s, 20.0),
                        ("eph_m", s.eph_m, MAX_ACCURACY_M), ("epv_m", s.epv_m, MAX_ACCURACY_M)):
        if v != UNKNOWN_F:
            check_within(name, v, 0.0, hi)


def _check_command(c: OperatorCommand) -> None:
    if c.command not in COMMAND_CODES:
        raise WireError(f"command must be one of {', '.join(COMMANDS)}, got {c.command!r}")
    if c.target_id is not None:
        check_int("target_id", c.target_id, 0, MAX_AGENT_ID)
    check_int("counter", c.counter, 0, MAX_COUNTER)
    check_int("operator_id", c.operator_id, 0, MAX_U16)
    check_within("time_s", c.time_s, 0.0, MAX_TIME_S)


def encode_state(s: AgentState) -> bytes:
    """Encode ``s`` in 96 bytes; raise :class:`WireError` if a field is out of range."""
    _check_state(s)
    return _STATE.pack(
        _STATE_MAGIC,
        STATE_VERSION,
        s.agent_id,
        s.seq,
        float(s.time_s),
        float(s.phase_rad),
        float(s.phase_rate_rad_s),
        s.flight_state,
        s.n_live,
        float(s.pos_error_m),
        *(float(v) for v in s.pos_ned_m),
        s.cmd_accepted,
        s.cmd_rejected,
        s.instance,
        float(s.uptime_s),
        s.autopilot_flags,
        s.battery_pct,
        s.gps_fix,
        s.flight_mode,
        s.layer,
        s.hold_why,
        float(s.state_age_s),
        s.obl_action,
        float(s.obl_loss_s),
        float(s.land_speed_m_s),
        s.refused_code,
        s.refused_tag,
        float(s.eph_m),
        float(s.epv_m),
        s.failsafe,
    )


def decode_state(data: bytes | bytearray | memoryview) -> AgentState:
    """Decode an :class:`AgentState`; raise :class:`WireError` for anything malformed."""
    raw = as_bytes(data)
    check_header(raw, _STATE_MAGIC, _STATE.size, "state", STATE_VERSION)
    (_, _, agent_id, seq, time_s, phase, rate, flight_state, n_live, err, n, e, d, acc, rej,
     instance, uptime, flags, battery, gps, mode, layer, hold_why, age, obl, loss,
     land_speed, refused, tag, eph, epv, failsafe) = _STATE.unpack(raw)
    s = AgentState(agent_id=agent_id, seq=seq, time_s=time_s, phase_rad=phase,
                   phase_rate_rad_s=rate, flight_state=flight_state, n_live=n_live,
                   pos_error_m=err, pos_ned_m=(n, e, d), cmd_accepted=acc, cmd_rejected=rej,
                   instance=instance, uptime_s=uptime, autopilot_flags=flags,
                   battery_pct=battery, gps_fix=gps, flight_mode=mode, layer=layer,
                   hold_why=hold_why, state_age_s=age, obl_action=obl, obl_loss_s=loss,
                   land_speed_m_s=land_speed, refused_code=refused, refused_tag=tag,
                   eph_m=eph, epv_m=epv, failsafe=failsafe)
    _check_state(s)
    return s


def encode_roster(s: AgentState, hears: frozenset[int] | set[int]) -> bytes:
    """A roster entry: ``s`` and the ids its sender hears (the lowest :data:`MAX_HEARD`)."""
    ids = sorted(i for i in hears if 0 <= i <= MAX_AGENT_ID)[:MAX_HEARD]
    return encode_state(s) + struct.pack(f"<{len(ids)}H", *ids)


def decode_roster(data: bytes | bytearray | memoryview
                  ) -> tuple[AgentState, frozenset[int] | None]:
    """A roster entry: the state and the ids its sender hears (``None``: a bare state, which
    says nothing of them); raise :class:`WireError` for anything malformed."""
    raw = as_bytes(data)
    head, tail = raw[:STATE_BYTES], raw[STATE_BYTES:]
    s = decode_state(head)
    if not tail:
        return s, None
    if len(tail) % 2 or len(tail) > 2 * MAX_HEARD:
        raise WireError(f"roster: {len(tail)} bytes of heard ids")
    ids = struct.unpack(f"<{len(tail) // 2}H", tail)
    if any(ids[k] <= ids[k - 1] for k in range(1, len(ids))) or ids[-1] > MAX_AGENT_ID:
        raise WireError("roster: heard ids not strictly increasing agent ids")
    return s, frozenset(ids)


def encode_command(c: OperatorCommand) -> bytes:
    """Encode ``c`` in 23 bytes; raise :class:`WireError` for an unknown command or range."""
    _check_command(c)
    target = _ALL_TARGET if c.target_id is None else c.target_id
    return _COMMAND.pack(_COMMAND_MAGIC, VERSION, COMMAND_CODES[c.command], target,
                         c.operator_id, c.counter, float(c.time_s))


def decode_command(data: bytes | bytearray | memoryview) -> OperatorCommand:
    """Decode an :class:`OperatorCommand`; raise :class:`WireError` for anything malformed."""
    raw = as_bytes(data)
    check_header(raw, _COMMAND_MAGIC, _COMMAND.size, "command", VERSION)
    _, _, code, target, operator, counter, time_s = _COMMAND.unpack(raw)
    if code not in _COMMAND_NAME:
        raise WireError(f"command: unknown command code {code}")
    target_id = None if target == _ALL_TARGET else target
    c = OperatorCommand(_COMMAND_NAME[code], target_id, counter, time_s, operator)
    _check_command(c)
    return c
