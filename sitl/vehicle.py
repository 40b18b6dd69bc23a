"""One simulated vehicle, sans-I/O: MAVLink messages in, encoded MAVLink bytes out.

A :class:`Vehicle` owns a :class:`~sitl.physics.Body`, a mode-machine state and one
:class:`Link` per peer (the offboard/companion link and the ground-station link). The fleet
(``sitl.fleet``) feeds it received datagrams with :meth:`Vehicle.receive`, advances it with
:meth:`Vehicle.tick`, and drains ``link.outbox``. Nothing here touches a socket or a clock.
"""

from __future__ import annotations

import math
import os
import random
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import modes, physics
from .faults import ActiveFaults
from .modes import Input, State

# MAVLink constants used here (values from common.xml)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
FORCE_MAGIC = 21196

CMD_RTL, CMD_LAND, CMD_TAKEOFF = 20, 21, 22
CMD_DO_SET_MODE, CMD_ARM_DISARM = 176, 400
CMD_GET_MESSAGE_INTERVAL, CMD_SET_MESSAGE_INTERVAL = 510, 511
CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES = 512, 520

# stream message ids
HEARTBEAT, SYS_STATUS, GPS_RAW_INT, ATTITUDE = 0, 1, 24, 30
LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 32, 33
BATTERY_STATUS, AUTOPILOT_VERSION, HOME_POSITION = 147, 148, 242
EXTENDED_SYS_STATE, ODOMETRY = 245, 331

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (1 = ignore)
M_POS, M_VEL, M_ACC = 0x007, 0x038, 0x1C0
M_FORCE, M_YAW, M_YAW_RATE = 0x200, 0x400, 0x800

SENSORS = 1 | 2 | 4 | 8 | 32 | 0x200000 | 0x10000000  # gyro accel mag baro gps ahrs prearm
EARTH_RADIUS_M = 6_378_137.0
BATTERY_FULL_MV, BATTERY_EMPTY_MV = 16_800, 14_000
BATTERY_DRAIN_PCT_S = 100.0 / 1200.0  # 20 minutes of flight when armed


def onboard_rates(attitude_hz: float) -> dict[int, float]:
    """PX4 'onboard' link default rates (Hz); ATTITUDE configurable."""
    return {
        HEARTBEAT: 1.0, LOCAL_POSITION_NED: 30.0, ODOMETRY: 30.0, ATTITUDE: attitude_hz,
        GLOBAL_POSITION_INT: 50.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0,
        HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, GPS_RAW_INT: 1.0,
    }


def gcs_rates() -> dict[int, float]:
    """Lower rates on the ground-station link (like PX4's 'normal' mode)."""
    return {
        HEARTBEAT: 1.0, LOCAL_POSITION_NED: 2.0, ATTITUDE: 10.0, GLOBAL_POSITION_INT: 5.0,
        SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5,
        GPS_RAW_INT: 1.0,
    }


@dataclass
class Param:
    name: str
    value: float
    is_int: bool = False
    read_only: bool = False
    minimum: float = -math.inf
    maximum: float = math.inf


def default_params(sysid: int, offboard_loss: str) -> list[Param]:
    """The small PX4 parameter set the vehicle understands (order = PARAM index)."""
    return [
        Param("MIS_TAKEOFF_ALT", 2.5, minimum=0.5, maximum=100.0),
        Param("COM_OF_LOSS_T", 1.0, minimum=0.1, maximum=60.0),
        # PX4: 4 = Land, 5 = Hold (others behave as Hold here)
        Param("COM_OBL_RC_ACT", 4.0 if offboard_loss == "land" else 5.0, True, False, 0, 7),
        Param("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0),
        Param("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=60.0),
        Param("MPC_XY_VEL_MAX", 12.0, minimum=0.5, maximum=30.0),
        Param("MPC_XY_CRUISE", 5.0, minimum=0.5, maximum=30.0),
        Param("MPC_ACC_HOR_MAX", 5.0, minimum=0.5, maximum=20.0),
        Param("MPC_ACC_UP_MAX", 4.0, minimum=0.5, maximum=15.0),
        Param("MPC_ACC_DOWN_MAX", 3.0, minimum=0.5, maximum=15.0),
        Param("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.5, maximum=8.0),
        Param("MPC_Z_VEL_MAX_DN", 1.5, minimum=0.5, maximum=4.0),
        Param("MPC_TKO_SPEED", 1.5, minimum=0.5, maximum=5.0),
        Param("MPC_LAND_SPEED", 0.7, minimum=0.2, maximum=3.0),
        Param("RTL_RETURN_ALT", 5.0, minimum=0.0, maximum=150.0),
        Param("MAV_SYS_ID", float(sysid), True, True, 1, 254),
    ]


def _int_as_float(v: int) -> float:
    """PX4 sends INT32 parameters byte-wise inside the float field."""
    return float(struct.unpack("<f", struct.pack("<i", int(v)))[0])


def _float_as_int(f: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", f))[0])


class _Outbox:
    """File-like sink for pymavlink: every encoded packet becomes one datagram."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.packets.append(bytes(b))


@dataclass
class Link:
    """One MAVLink peer of a vehicle: encoder (own sequence numbers), parser, stream timers."""

    name: str
    default_rates: dict[int, float]
    sysid: int
    mav: Any = None
    outbox: _Outbox = field(default_factory=_Outbox)
    intervals: dict[int, float] = field(default_factory=dict)  # msgid -> s (0 = off)
    next_due: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(self.outbox, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        for mid, hz in self.default_rates.items():
            self.intervals[mid] = 1.0 / hz if hz > 0 else 0.0

    def set_interval(self, msgid: int, interval_s: float, now: float) -> None:
        if self.intervals.get(msgid) == interval_s:
            return  # a repeated request (MAVSDK re-sends it) keeps the phase
        self.intervals[msgid] = interval_s
        self.next_due[msgid] = now

    def reset_interval(self, msgid: int, now: float) -> None:
        hz = self.default_rates.get(msgid, 0.0)
        self.set_interval(msgid, 1.0 / hz if hz > 0 else 0.0, now)


@dataclass
class Counters:
    """Bad or unexpected input, counted (printed at exit, exposed by the fleet)."""

    rx_packets: int = 0
    malformed: int = 0
    foreign_target: int = 0
    unknown_command: int = 0
    rejected_command: int = 0
    bad_setpoint: int = 0
    unsupported_setpoint: int = 0
    bad_param: int = 0
    ignored_message: int = 0
    failsafes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class Setpoint:
    """Last offboard setpoint, in the vehicle's reported local frame."""

    pos: physics.Vec3 | None = None
    vel: physics.Vec3 | None = None
    acc: physics.Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


class Vehicle:
    """A PX4-like vehicle. Times ``now`` are seconds on the fleet's clock (boot = 0)."""

    def __init__(
        self,
        sysid: int,
        spawn_ne: tuple[float, float],
        origin_ned: physics.Vec3 = (0.0, 0.0, 0.0),
        home_lla: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        seed: int = 0,
        offboard_loss: str = "hold",
        params: dict[str, float] | None = None,
        attitude_hz: float = 50.0,
        lag_s: float = 0.0,
        pos_noise_m: float = 0.0,
        vel_noise_m_s: float = 0.0,
        wind_m_s2: float = 0.0,
        links: tuple[str, ...] = ("offboard", "gcs"),
    ) -> None:
        self.sysid = sysid
        self.spawn = (spawn_ne[0], spawn_ne[1], 0.0)
        self.origin = origin_ned  # reported local frame origin, in the shared frame
        self.home_lla = home_lla  # lat/lon/alt of the shared frame origin
        self.rng = random.Random(seed * 7919 + sysid)
        self.body = physics.Body(pos=[spawn_ne[0], spawn_ne[1], 0.0])
        self.state = State.DISARMED
        self.healthy = True
        self.lag_s = lag_s
        self.pos_noise_m = pos_noise_m
        self.vel_noise_m_s = vel_noise_m_s
        self.gust = physics.Gust(sigma_m_s2=wind_m_s2)
        self.faults = ActiveFaults()
        self.counters = Counters()
        self.params = default_params(sysid, offboard_loss)
        self._param_index = {p.name: i for i, p in enumerate(self.params)}
        for name, v in (params or {}).items():
            if name not in self._param_index:
                raise ValueError(f"unknown parameter {name}")
            self.params[self._param_index[name]].value = float(v)
        self._apply_params()
        self.links = [
            Link(n, onboard_rates(attitude_hz) if n == "offboard" else gcs_rates(), sysid)
            for n in links
        ]
        self.setpoint = Setpoint()
        self.last_setpoint_t = -math.inf
        self._recent_setpoints: list[float] = []
        self.target: physics.Vec3 = self.spawn  # hold / takeoff / land target (shared frame)
        self.rtl_phase = 0
        self.landed_since: float | None = 0.0
        self.has_flown = False
        self.armed_at = 0.0
        self.battery_pct = 100.0
        self.est_pos: physics.Vec3 = self.local(self.body.pos)
        self.est_vel: physics.Vec3 = (0.0, 0.0, 0.0)
        self.now = 0.0
        self.events: list[tuple[float, str]] = []  # (t, text) of mode changes and failsafes
        self.on_statustext: Callable[[int, str], None] | None = None
        self._last_warn: dict[str, float] = {}
        self.target_takeoff: physics.Vec3 = self.spawn
        self._build = self._builders()

    # ---------------------------------------------------------------- frames and params
    def local(self, p: list[float] | physics.Vec3) -> physics.Vec3:
        """Shared-frame point → this vehicle's reported local frame."""
        o = self.origin
        return (p[0] - o[0], p[1] - o[1], p[2] - o[2])

    def shared(self, p: physics.Vec3) -> physics.Vec3:
        o = self.origin
        return (p[0] + o[0], p[1] + o[1], p[2] + o[2])

    def param(self, name: str) -> float:
        return self.params[self._param_index[name]].value

    def _apply_params(self) -> None:
        g = self.param
        self.limits = physics.Limits(
            acc_hor_max_m_s2=g("MPC_ACC_HOR_MAX"), acc_up_max_m_s2=g("MPC_ACC_UP_MAX"),
            acc_down_max_m_s2=g("MPC_ACC_DOWN_MAX"), vel_hor_max_m_s=g("MPC_XY_VEL_MAX"),
            vel_up_max_m_s=g("MPC_Z_VEL_MAX_UP"), vel_down_max_m_s=g("MPC_Z_VEL_MAX_DN"),
        )
        cruise = min(g("MPC_XY_CRUISE"), g("MPC_XY_VEL_MAX"))
        self.auto_limits = physics.Limits(
            acc_hor_max_m_s2=min(3.0, g("MPC_ACC_HOR_MAX")), acc_up_max_m_s2=g("MPC_ACC_UP_MAX"),
            acc_down_max_m_s2=g("MPC_ACC_DOWN_MAX"), vel_hor_max_m_s=cruise,
            vel_up_max_m_s=g("MPC_TKO_SPEED"), vel_down_max_m_s=g("MPC_LAND_SPEED"),
        )

    # ---------------------------------------------------------------- output helpers
    def _each_link(self, fn: Callable[[Any], None], link: Link | None = None) -> None:
        for lk in [link] if link is not None else self.links:
            fn(lk.mav)

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """Queue a STATUSTEXT (≤ 50 chars) on one or all links."""
        raw = text.encode("ascii", "replace")[:50]
        self._each_link(lambda m: m.statustext_send(severity, raw), link)
        if self.on_statustext is not None:
            self.on_statustext(severity, text)

    def _warn_limited(self, key: str, text: str, link: Link | None) -> None:
        """STATUSTEXT at most once a second per kind, so a bad stream cannot flood the link."""
        if self.now - self._last_warn.get(key, -math.inf) >= 1.0:
            self._last_warn[key] = self.now
            self.statustext(SEV_WARNING, text, link)

    def _ack(self, link: Link, command: int, result: int, src: Any) -> None:
        link.mav.command_ack_send(command, result, 0, 0, src.get_srcSystem(),
                                  src.get_srcComponent())

    # ---------------------------------------------------------------- mode machine
    def context(self) -> modes.Context:
        return modes.Context(
            landed=self.body.landed, healthy=self.healthy,
            setpoints_streaming=self.setpoints_streaming(),
        )

    def setpoints_streaming(self) -> bool:
        """PX4's rule: the last setpoint is younger than 0.5 s (stream > 2 Hz)."""
        return self.now - self.last_setpoint_t < 0.5

    def apply(self, inp: Input) -> modes.Outcome:
        """Run one mode-machine input and perform the entry actions of the new state."""
        prev = self.state
        out = modes.step(prev, inp, self.context())
        if not out.accepted:
            return out
        self.state = out.state
        if out.state is not prev or inp in (Input.TAKEOFF, Input.HOLD):
            self._enter(out.state, prev, inp)
        return out

    def _enter(self, st: State, prev: State, inp: Input) -> None:
        p = self.body.pos
        if st is State.DISARMED:
            self.statustext(SEV_INFO, "Disarmed" + (" by landing" if inp is Input.TOUCHDOWN
                                                    or inp is Input.AUTO_DISARM else ""))
        elif prev is State.DISARMED:
            self.armed_at = self.now
            self.has_flown = False
            self.statustext(SEV_INFO, "Armed")
        if st is State.HOLD:
            self.target = (p[0], p[1], p[2] if not self.body.on_ground else 0.0)
            if prev is State.TAKEOFF:
                self.target = self.target_takeoff
        elif st is State.TAKEOFF:
            alt = self.takeoff_alt_m
            self.target_takeoff = (p[0], p[1], -alt if self.body.on_ground else min(p[2], -alt))
            self.target = self.target_takeoff
        elif st is State.LAND:
            self.target = (p[0], p[1], 0.0)
        elif st is State.RTL:
            self.rtl_phase = 0
        if st is not prev:
            self.events.append((self.now, f"{prev.value}->{st.value} ({inp.value})"))
            if (st is not State.DISARMED and prev is not State.DISARMED) or st is State.HOLD:
                self.statustext(SEV_INFO, f"{modes.mode_name(st)} mode")
            self.send_heartbeat()  # report the new mode at once (MAVSDK waits for it)

    takeoff_alt_override: float | None = None

    @property
    def takeoff_alt_m(self) -> float:
        if self.takeoff_alt_override is not None:
            return self.takeoff_alt_override
        return self.param("MIS_TAKEOFF_ALT")

    # ---------------------------------------------------------------- receive
    def receive(self, data: bytes, link_index: int) -> None:
        """Parse one datagram from a peer and handle every message in it. Never raises."""
        link = self.links[link_index]
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even in robust mode
            self.counters.malformed += 1
            return
        for msg in msgs:
            self.counters.rx_packets += 1
            if msg.get_type() == "BAD_DATA":
                self.counters.malformed += 1
                continue
            try:
                self.handle(msg, link)
            except Exception as e:  # a bug must not kill the fleet; count it as malformed
                self.counters.malformed += 1
                self._warn_limited("exc", f"input error: {type(e).__name__}", link)

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, 1):
            self.counters.foreign_target += 1
            return False
        return True

    def handle(self, msg: Any, link: Link) -> None:
        """Handle one decoded MAVLink message arriving on ``link``."""
        t = msg.get_type()
        if t == "HEARTBEAT":
            return
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_me(msg):
                self._setpoint(msg, link)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            if (msg.target_system != self.sysid and msg.target_system != 0) or \
                    msg.target_component not in (0, 1):
                self.counters.foreign_target += 1
                return
            if t == "COMMAND_LONG":
                ps = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            else:
                ps = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                      float(msg.y), msg.z)
            self.command(msg.command, ps, link, msg)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for i in range(len(self.params)):
                    self._send_param(i, link)
        elif t == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                self._param_read(msg, link)
        elif t == "PARAM_SET":
            if self._for_me(msg):
                self._param_set(msg, link)
        elif t == "PING":
            if msg.target_system == 0:
                link.mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                   msg.get_srcComponent())
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                link.mav.timesync_send(int(self.now * 1e9), msg.ts1)
        else:
            self.counters.ignored_message += 1

    # ---------------------------------------------------------------- setpoints
    def _setpoint(self, msg: Any, link: Link) -> None:
        if msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
            self.counters.unsupported_setpoint += 1
            self._warn_limited("frame", f"setpoint frame {msg.coordinate_frame} unsupported",
                               link)
            return
        m = msg.type_mask
        groups: list[bool | None] = []
        for bits in (M_POS, M_VEL, M_ACC):
            if m & bits == bits:
                groups.append(False)
            elif m & bits == 0:
                groups.append(True)
            else:
                groups.append(None)
        if None in groups or m & M_FORCE or not any(groups):
            self.counters.unsupported_setpoint += 1
            self._warn_limited("mask", f"setpoint type_mask 0x{m:04X} unsupported", link)
            return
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
        if not m & M_YAW:
            sp.yaw = msg.yaw
            vals.append(msg.yaw)
        if not m & M_YAW_RATE:
            sp.yaw_rate = msg.yaw_rate
            vals.append(msg.yaw_rate)
        if not _finite(*vals):
            self.counters.bad_setpoint += 1
            self._warn_limited("nan", "setpoint rejected: NaN/inf in a used field", link)
            return
        self.setpoint = sp
        self.last_setpoint_t = self.now

    # ---------------------------------------------------------------- commands
    def command(self, cmd: int, ps: tuple[float, ...], link: Link, src: Any) -> None:
        """Handle COMMAND_LONG / COMMAND_INT; always answers with one COMMAND_ACK."""
        result = MAV_RESULT_ACCEPTED
        inp: Input | None = None
        if cmd == CMD_ARM_DISARM:
            if ps[0] == 1.0:
                inp = Input.ARM
            elif ps[0] == 0.0:
                inp = Input.FORCE_DISARM if ps[1] == FORCE_MAGIC else Input.DISARM
            else:
                result = MAV_RESULT_DENIED
        elif cmd == CMD_TAKEOFF:
            inp = Input.TAKEOFF
            self.takeoff_alt_override = (
                ps[6] - self.home_lla[2] if math.isfinite(ps[6]) and
                ps[6] - self.home_lla[2] > 0.5 else None
            )
        elif cmd == CMD_LAND:
            inp = Input.LAND
        elif cmd == CMD_RTL:
            inp = Input.RTL
        elif cmd == CMD_DO_SET_MODE:
            if not _finite(ps[1], ps[2]) and not (math.isfinite(ps[1]) and ps[1] == 6):
                result = MAV_RESULT_DENIED
            else:
                sub = int(ps[2]) if math.isfinite(ps[2]) else 0
                main = int(ps[1])
                inp = modes.SET_MODE_INPUTS.get((main, 0 if main == 6 else sub))
                if inp is None:
                    result = MAV_RESULT_UNSUPPORTED
                    self.statustext(SEV_WARNING, f"mode {main}/{sub} not supported", link)
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(ps, link)
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            mid = int(ps[0]) if math.isfinite(ps[0]) else -1
            if mid in link.intervals:
                iv = link.intervals[mid]
                link.mav.message_interval_send(mid, int(iv * 1e6) if iv > 0 else -1)
            else:
                result = MAV_RESULT_UNSUPPORTED
        elif cmd == CMD_REQUEST_MESSAGE:
            mid = int(ps[0]) if math.isfinite(ps[0]) else -1
            if mid in self._build:
                self._ack(link, cmd, MAV_RESULT_ACCEPTED, src)
                self._send_stream(mid, link)
                return
            result = MAV_RESULT_UNSUPPORTED
        elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, cmd, MAV_RESULT_ACCEPTED, src)
            self._send_stream(AUTOPILOT_VERSION, link)
            return
        else:
            self.counters.unknown_command += 1
            result = MAV_RESULT_UNSUPPORTED
        if inp is not None:
            out = self.apply(inp)
            if not out.accepted:
                self.counters.rejected_command += 1
                result = MAV_RESULT_TEMPORARILY_REJECTED
                self.statustext(SEV_CRITICAL, out.reason, link)
        elif result == MAV_RESULT_DENIED:
            self.counters.rejected_command += 1
        self._ack(link, cmd, result, src)

    def _set_interval(self, ps: tuple[float, ...], link: Link) -> int:
        if not _finite(ps[0], ps[1]):
            self.counters.rejected_command += 1
            return MAV_RESULT_DENIED
        mid, us = int(ps[0]), ps[1]
        if mid not in self._build or mid == AUTOPILOT_VERSION:
            return MAV_RESULT_UNSUPPORTED
        if us == 0:
            link.reset_interval(mid, self.now)
        elif us < 0:
            link.set_interval(mid, 0.0, self.now)
        else:
            link.set_interval(mid, max(us / 1e6, 0.002), self.now)
        return MAV_RESULT_ACCEPTED

    # ---------------------------------------------------------------- params
    def _send_param(self, i: int, link: Link) -> None:
        p = self.params[i]
        v = _int_as_float(int(p.value)) if p.is_int else p.value
        link.mav.param_value_send(p.name.encode(), v,
                                  MAV_PARAM_TYPE_INT32 if p.is_int else MAV_PARAM_TYPE_REAL32,
                                  len(self.params), i)

    def _param_read(self, msg: Any, link: Link) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        idx = self._param_index.get(name, -1) if msg.param_index < 0 else msg.param_index
        if not 0 <= idx < len(self.params):
            self.counters.bad_param += 1
            self._warn_limited("param", f"unknown parameter {name[:30]}", link)
            return
        self._send_param(idx, link)

    def _param_set(self, msg: Any, link: Link) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        idx = self._param_index.get(name)
        if idx is None:
            self.counters.bad_param += 1
            self._warn_limited("param", f"unknown parameter {name[:30]}", link)
            return
        p = self.params[idx]
        if p.is_int and msg.param_type in (MAV_PARAM_TYPE_INT32, 5, 4, 3, 2, 1):
            v = float(_float_as_int(msg.param_value))
        else:
            v = float(msg.param_value)
        if p.read_only or not math.isfinite(v) or not p.minimum <= v <= p.maximum:
            self.counters.bad_param += 1
            self._warn_limited("param", f"{name}: value refused", link)
        else:
            p.value = float(int(v)) if p.is_int else v
            self._apply_params()
        for lk in self.links:  # PX4 broadcasts the (new or unchanged) value
            self._send_param(idx, lk)

    # ---------------------------------------------------------------- simulation
    def tick(self, now: float, dt: float, external_acc: physics.Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Advance the vehicle by ``dt``: failsafes, mode logic, controller, physics."""
        self.now = now
        b = self.body
        self._mode_events()
        jn, je, jd = self.faults.jump
        pn, pe, pd = self.local(b.pos)
        vn, ve, vd = b.vel
        if self.pos_noise_m > 0.0:
            g = self.rng.gauss
            s = self.pos_noise_m
            pn, pe, pd = pn + g(0, s), pe + g(0, s), pd + g(0, s)
        if self.vel_noise_m_s > 0.0:
            g = self.rng.gauss
            s = self.vel_noise_m_s
            vn, ve, vd = vn + g(0, s), ve + g(0, s), vd + g(0, s)
        self.est_pos = (pn + jn, pe + je, pd + jd)
        self.est_vel = (vn, ve, vd)
        acc, lim = self._control()
        gust = self.gust.step(self.rng, dt)
        dist = (gust[0] + external_acc[0], gust[1] + external_acc[1],
                gust[2] + external_acc[2])
        armed = self.state is not State.DISARMED
        physics.step(b, acc, dt, lim, armed, self.lag_s, dist)
        sp = self.setpoint
        if self.state is State.OFFBOARD:
            b.yaw_rad = physics.step_yaw(b.yaw_rad, sp.yaw, sp.yaw_rate, dt)
        if armed:
            if not b.on_ground:
                self.has_flown = True
            self.battery_pct = max(0.0, self.battery_pct - BATTERY_DRAIN_PCT_S * dt)
        if b.landed:
            if self.landed_since is None:
                self.landed_since = now
        else:
            self.landed_since = None

    def _mode_events(self) -> None:
        st = self.state
        now = self.now
        landed_for = now - self.landed_since if self.landed_since is not None else -1.0
        if st is State.OFFBOARD and now - self.last_setpoint_t > self.param("COM_OF_LOSS_T"):
            land = int(self.param("COM_OBL_RC_ACT")) == 4
            self.counters.failsafes += 1
            self.statustext(SEV_CRITICAL, "Failsafe: offboard lost, " +
                            ("landing" if land else "holding"))
            self.apply(Input.OFFBOARD_LOSS_LAND if land else Input.OFFBOARD_LOSS_HOLD)
        elif st is State.TAKEOFF and abs(self.est_pos[2] - self.local(self.target)[2]) < 0.1:
            self.apply(Input.TAKEOFF_DONE)
        elif st in (State.LAND, State.RTL) and landed_for >= 0.3:
            if st is State.RTL and self.rtl_phase < 2:
                return
            self.statustext(SEV_INFO, "Landing detected")
            self.apply(Input.TOUCHDOWN)
        elif st in (State.HOLD, State.OFFBOARD) and landed_for >= 0.0:
            limit = self.param("COM_DISARM_LAND" if self.has_flown else "COM_DISARM_PRFLT")
            since = max(self.landed_since or 0.0, self.armed_at)
            if limit > 0 and now - since >= limit:
                self.apply(Input.AUTO_DISARM)

    def _control(self) -> tuple[physics.Vec3, physics.Limits]:
        """Acceleration command (NED, no gravity) for the current mode, and its limits."""
        st = self.state
        pe, ve = self.est_pos, self.est_vel
        if st is State.DISARMED:
            return (0.0, 0.0, 0.0), self.limits
        if st is State.OFFBOARD:
            sp = self.setpoint
            return physics.control(pe, ve, sp.pos, sp.vel, sp.acc, self.limits), self.limits
        if st is State.HOLD and self.body.on_ground and self.target[2] >= -0.05:
            return (0.0, 0.0, 0.0), self.limits  # idle on the ground
        tgt = self.local(self.target)
        if st is State.LAND:
            return physics.control(pe, ve, (tgt[0], tgt[1], pe[2]),
                                   (0.0, 0.0, self.param("MPC_LAND_SPEED")), None,
                                   self.auto_limits), self.auto_limits
        if st is State.RTL:
            return self._rtl(pe, ve), self.auto_limits
        return physics.control(pe, ve, tgt, None, None, self.auto_limits), self.auto_limits

    def _rtl(self, pe: physics.Vec3, ve: physics.Vec3) -> physics.Vec3:
        home = self.local(self.spawn)
        alt_d = min(-self.param("RTL_RETURN_ALT"), self.local(self.body.pos)[2])
        if self.rtl_phase == 0:  # climb to the return altitude
            self.target = self.shared((pe[0], pe[1], alt_d))
            self.rtl_phase = 1
        if self.rtl_phase == 1:
            tgt = self.local(self.target)
            if abs(pe[2] - tgt[2]) < 0.3:
                self.target = self.shared((home[0], home[1], tgt[2]))
                self.rtl_phase = 2
                self.statustext(SEV_INFO, "RTL: return at altitude")
        if self.rtl_phase == 2:
            tgt = self.local(self.target)
            if math.hypot(pe[0] - home[0], pe[1] - home[1]) < 0.3:
                self.rtl_phase = 3
                self.statustext(SEV_INFO, "RTL: landing")
        tgt = self.local(self.target)
        if self.rtl_phase == 3:
            return physics.control(pe, ve, (home[0], home[1], pe[2]),
                                   (0.0, 0.0, self.param("MPC_LAND_SPEED")), None,
                                   self.auto_limits)
        return physics.control(pe, ve, tgt, None, None, self.auto_limits)

    # ---------------------------------------------------------------- telemetry
    def landed_state(self) -> int:
        st = self.state
        if st is State.DISARMED or (self.body.landed and st is not State.TAKEOFF):
            return LANDED_ON_GROUND
        if st is State.TAKEOFF:
            return LANDED_TAKEOFF
        if st is State.LAND or (st is State.RTL and self.rtl_phase == 3):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def send_heartbeat(self) -> None:
        st = self.state
        status = MAV_STATE_ACTIVE if st is not State.DISARMED else MAV_STATE_STANDBY
        for lk in self.links:
            lk.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, modes.base_mode(st),
                                  modes.custom_mode(st), status)

    def telemetry(self, now: float) -> None:
        """Queue every stream message that is due at ``now`` on every link."""
        stopped = self.faults.telemetry_stopped
        for lk in self.links:
            nd = lk.next_due
            for mid, iv in lk.intervals.items():
                if iv <= 0.0:
                    continue
                due = nd.get(mid, 0.0)
                if now + 1e-6 < due:
                    continue
                nd[mid] = due + iv if due + iv > now else now + iv
                if stopped and mid != HEARTBEAT:
                    continue
                self._send_stream(mid, lk)

    def _builders(self) -> dict[int, Callable[[Any], None]]:
        return {
            HEARTBEAT: lambda m: m.heartbeat_send(
                MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, modes.base_mode(self.state),
                modes.custom_mode(self.state),
                MAV_STATE_ACTIVE if self.state is not State.DISARMED else MAV_STATE_STANDBY),
            LOCAL_POSITION_NED: self._local_position, ODOMETRY: self._odometry,
            ATTITUDE: self._attitude, GLOBAL_POSITION_INT: self._global_position,
            SYS_STATUS: self._sys_status,
            EXTENDED_SYS_STATE: lambda m: m.extended_sys_state_send(0, self.landed_state()),
            HOME_POSITION: self._home_position, BATTERY_STATUS: self._battery,
            GPS_RAW_INT: self._gps_raw, AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _send_stream(self, mid: int, link: Link) -> None:
        if mid == LOCAL_POSITION_NED:  # the hot path, skip the dict
            self._local_position(link.mav)
            return
        self._build[mid](link.mav)

    def _boot_ms(self) -> int:
        return int(self.now * 1000) & 0xFFFFFFFF

    def _local_position(self, m: Any) -> None:
        p, v = self.est_pos, self.est_vel
        m.local_position_ned_send(self._boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def _attitude_now(self) -> tuple[float, float, float]:
        return physics.attitude_from_acc(
            (self.body.acc[0], self.body.acc[1], self.body.acc[2]), self.body.yaw_rad) \
            if self.state is not State.DISARMED else (0.0, 0.0, self.body.yaw_rad)

    def _attitude(self, m: Any) -> None:
        r, p, y = self._attitude_now()
        m.attitude_send(self._boot_ms(), r, p, y, 0.0, 0.0, 0.0)

    def _odometry(self, m: Any) -> None:
        p, v = self.est_pos, self.est_vel
        r, pt, y = self._attitude_now()
        q = physics.euler_to_quat(r, pt, y)
        c, s = math.cos(y), math.sin(y)
        # velocity in the body frame (FRD), yaw only: small-tilt approximation
        vf, vr = v[0] * c + v[1] * s, -v[0] * s + v[1] * c
        nan21 = [math.nan] + [0.0] * 20
        m.odometry_send(int(self.now * 1e6), MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD,
                        p[0], p[1], p[2], q, vf, vr, v[2], 0.0, 0.0, 0.0, nan21, nan21,
                        0, 0, 100)

    def _lla(self, p: physics.Vec3) -> tuple[int, int, int]:
        """Shared-frame NED point → (lat 1e7 deg, lon 1e7 deg, alt mm AMSL)."""
        lat0, lon0, alt0 = self.home_lla
        lat = lat0 + math.degrees(p[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(p[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(lat * 1e7), int(lon * 1e7), int((alt0 - p[2]) * 1000)

    def _global_position(self, m: Any) -> None:
        ps = self.shared(self.est_pos)
        lat, lon, alt = self._lla(ps)
        v = self.est_vel
        hdg = int(math.degrees(self.body.yaw_rad) % 360 * 100)
        m.global_position_int_send(self._boot_ms(), lat, lon, alt, int(-ps[2] * 1000),
                                   int(v[0] * 100), int(v[1] * 100), int(v[2] * 100), hdg)

    def _gps_raw(self, m: Any) -> None:
        b = self.body.pos
        lat, lon, alt = self._lla((b[0], b[1], b[2]))
        v = self.body.vel
        m.gps_raw_int_send(int(self.now * 1e6), 3, lat, lon, alt, 80, 120,
                           int(math.hypot(v[0], v[1]) * 100), 0, 12)

    def _sys_status(self, m: Any) -> None:
        health = SENSORS if self.healthy else SENSORS & ~0x10000000
        mv = int(BATTERY_EMPTY_MV + (BATTERY_FULL_MV - BATTERY_EMPTY_MV) * self.battery_pct / 100)
        m.sys_status_send(SENSORS, SENSORS, health, 100, mv, -1, int(self.battery_pct),
                          0, 0, 0, 0, 0, 0)

    def _battery(self, m: Any) -> None:
        mv = int(BATTERY_EMPTY_MV + (BATTERY_FULL_MV - BATTERY_EMPTY_MV) * self.battery_pct / 100)
        armed = self.state is not State.DISARMED
        m.battery_status_send(0, 1, 1, 32767, [mv] + [65535] * 9, 1500 if armed else 50, -1,
                              -1, int(self.battery_pct))

    def _home_position(self, m: Any) -> None:
        lat, lon, alt = self._lla(self.spawn)
        h = self.local(self.spawn)
        m.home_position_send(lat, lon, alt, h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                             0.0, 0.0, 0.0, int(self.now * 1e6))

    def _autopilot_version(self, m: Any) -> None:
        caps = 2 | 4 | 8 | 128 | 256 | 8192 | 65536  # float params, mission int, command int,
        # set position target local/global, mavlink2, set attitude target? (PX4-like subset)
        ver = (1 << 24) | (15 << 16) | (0 << 8) | 255
        m.autopilot_version_send(caps, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                 self.sysid)
