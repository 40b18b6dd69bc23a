"""The SITL's direct MAVLink packing and setpoint parsing against pymavlink's own (no sockets).

Every fast encoder in ``sitl.telemetry`` must put out exactly the bytes pymavlink's ``*_send``
with the same fields would, on the same link sequence; ``parse_setpoint`` must decode exactly what
pymavlink's parser decodes, and hand everything else back to it.
"""

from __future__ import annotations

import math
import os
import random
import struct
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl import mavlink_wire as wire
from swarm_sitl import modes, physics, telemetry
from swarm_sitl.airframe.sensing import PROFILES, Sensing
from swarm_sitl.modes import State
from swarm_sitl.peer_link import Outbox
from swarm_sitl.vehicle import Vehicle

PACKERS = {name: getattr(wire, name) for name in (
    "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "ODOMETRY", "GLOBAL_POSITION_INT",
    "SYS_STATUS", "EXTENDED_SYS_STATE")}
RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767),
          "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1)}


def _encoder(src: int = 7) -> mavlink.MAVLink:
    return mavlink.MAVLink(Outbox(), srcSystem=src, srcComponent=1)


def _random_fields(cls: Any, rng: random.Random) -> dict[str, Any]:
    """A value for every field of ``cls``, of its type; some zero (MAVLink 2 trims those)."""
    out: dict[str, Any] = {}
    codes = [c for c in struct.Struct(cls.unpacker.format).format if c.isalpha()]
    for name, n, code in zip(cls.ordered_fieldnames, cls.array_lengths, codes, strict=True):
        vals = []
        for _ in range(max(n, 1)):
            lo_hi = RANGES.get(code)
            if rng.random() < 0.3:
                vals.append(0 if lo_hi else 0.0)
            elif lo_hi:
                vals.append(rng.randint(*lo_hi))
            else:
                vals.append(rng.choice([rng.uniform(-1e4, 1e4), math.nan, -0.0, 1e-30]))
        out[name] = vals if n else vals[0]
    return out


@pytest.mark.parametrize("name", sorted(PACKERS))
def test_each_packer_is_byte_identical_to_pymavlink_on_one_sequence(name: str) -> None:
    packer = PACKERS[name]
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    rng = random.Random(name)
    ours, theirs = _encoder(), _encoder()
    for k in range(300):
        f = _random_fields(cls, rng) if k else {n: ([0] * a if a else 0) for n, a in zip(
            cls.ordered_fieldnames, cls.array_lengths, strict=True)}  # an all-zero payload too
        wire_order = [x for n in cls.ordered_fieldnames
                      for x in (f[n] if isinstance(f[n], list) else [f[n]])]
        packer.send(ours, *wire_order)
        theirs.send(cls(**{n: f[n] for n in cls.fieldnames}))
    assert ours.file.packets == theirs.file.packets
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == \
        (theirs.seq, theirs.total_packets_sent, theirs.total_bytes_sent)


def _pymavlink_telemetry(v: Vehicle, mid: int, m: mavlink.MAVLink) -> None:
    """The telemetry encoders as they were written on pymavlink's ``*_send`` (the oracle)."""
    vs = v.vs
    if mid == telemetry.HEARTBEAT:
        st = vs.mode
        status = mavlink.MAV_STATE_ACTIVE if st is not State.DISARMED else \
            mavlink.MAV_STATE_STANDBY
        m.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                         modes.base_mode(st), modes.custom_mode(st), status)
    elif mid == telemetry.LOCAL_POSITION_NED:
        p, vel = vs.est_pos, vs.est_vel
        m.local_position_ned_send(int(vs.now * 1000) & 0xFFFFFFFF, *p, *vel)
    elif mid == telemetry.ATTITUDE:
        r, p, y = telemetry._attitude_now(vs)
        m.attitude_send(int(vs.now * 1000) & 0xFFFFFFFF, r, p, y, *vs.body.rates)
    elif mid == telemetry.ODOMETRY:
        _odometry(vs, m)
    elif mid == telemetry.GLOBAL_POSITION_INT:
        ps = vs.shared(vs.est_pos)
        lat, lon, alt = telemetry._lla(vs, vs.est_pos)
        vel = vs.est_vel
        m.global_position_int_send(int(vs.now * 1000) & 0xFFFFFFFF, lat, lon, alt,
                                   int(-ps[2] * 1000), int(vel[0] * 100), int(vel[1] * 100),
                                   int(vel[2] * 100),
                                   int(math.degrees(vs.body.yaw_rad) % 360 * 100))
    elif mid == telemetry.SYS_STATUS:
        s = telemetry.SENSORS
        health = s if vs.healthy else s & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        m.sys_status_send(s, s, health, 100, telemetry._battery_mv(vs), telemetry.UNKNOWN,
                          int(vs.battery_pct), 0, 0, 0, 0, 0, 0)
    elif mid == telemetry.EXTENDED_SYS_STATE:
        m.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, telemetry.landed_state(vs))


def _odometry(vs: Any, m: mavlink.MAVLink) -> None:
    p, vel = vs.est_pos, vs.est_vel
    r, pt, y = telemetry._attitude_now(vs)
    q = physics.euler_to_quat(r, pt, y)
    c, s = math.cos(y), math.sin(y)
    vf, vr = vel[0] * c + vel[1] * s, -vel[0] * s + vel[1] * c
    no_cov = [math.nan] + [0.0] * 20
    pose_cov = no_cov
    if vs.sensing is not None:
        pose_cov = [0.0] * 21
        eh, ev = vs.sensing.p.eph_m / math.sqrt(2.0), vs.sensing.p.epv_m
        pose_cov[0], pose_cov[6], pose_cov[11] = eh * eh, eh * eh, ev * ev
    m.odometry_send(int(vs.now * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                    p[0], p[1], p[2], q, vf, vr, vel[2], 0.0, 0.0, 0.0, pose_cov, no_cov, 0,
                    mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, telemetry.ODOMETRY_QUALITY_PCT)


@pytest.mark.parametrize("sensing", [None, "gps"])
def test_telemetry_encoders_send_what_pymavlink_would(sensing: str | None) -> None:
    rng = random.Random(5)
    v = Vehicle(sysid=4, spawn_ne=(3.0, -2.0), links=("offboard",))
    if sensing is not None:
        v.vs.sensing = Sensing(PROFILES[sensing], 11)
    oracle = _encoder(4)
    link = v.links[0]
    link.outbox.packets.clear()
    oracle.seq = link.mav.seq
    for k in range(200):
        vs = v.vs
        vs.now = k * 0.0137 + rng.random()
        vs.mode = rng.choice(list(State))
        vs.healthy = rng.random() < 0.7
        vs.battery_pct = rng.uniform(0, 100)
        vs.est_pos = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-30, 0))
        vs.est_vel = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-2, 2))
        vs.body.acc = [rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)]
        vs.body.yaw_rad = rng.uniform(-math.pi, math.pi)
        vs.body.on_ground = rng.random() < 0.3
        for mid in PACKED_STREAMS:
            telemetry.send_stream(vs, mid, link)
            _pymavlink_telemetry(v, mid, oracle)
    assert link.outbox.packets == oracle.file.packets
    assert len(link.outbox.packets) == 200 * len(PACKED_STREAMS)


PACKED_STREAMS = (telemetry.HEARTBEAT, telemetry.LOCAL_POSITION_NED, telemetry.ATTITUDE,
                  telemetry.ODOMETRY, telemetry.GLOBAL_POSITION_INT, telemetry.SYS_STATUS,
                  telemetry.EXTENDED_SYS_STATE)


def _setpoint(rng: random.Random) -> mavlink.MAVLink_set_position_target_local_ned_message:
    f = [rng.choice([0.0, rng.uniform(-100, 100), math.inf]) for _ in range(11)]
    return mavlink.MAVLink_set_position_target_local_ned_message(
        rng.randint(0, 2**32 - 1), rng.randint(0, 255), rng.randint(0, 255),
        rng.choice([1, 8, 0]), rng.choice([0x0C3F, 0x09C7, 0x0DFF, 0, 0xFFFF]), *f)


def _parser() -> mavlink.MAVLink:
    p = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    p.robust_parsing = True
    return p


def test_parse_setpoint_decodes_what_pymavlink_decodes() -> None:
    rng = random.Random(2)
    peer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    for _ in range(500):
        data = _setpoint(rng).pack(peer)
        ours, (theirs,) = wire.parse_setpoint(data, _parser()), _parser().parse_buffer(data)
        assert ours is not None
        assert ours.get_type() == theirs.get_type()
        assert (ours.get_srcSystem(), ours.get_srcComponent()) == (245, 190)
        for name in theirs.fieldnames:
            a, b = getattr(ours, name), getattr(theirs, name)
            assert a == b or (math.isnan(a) and math.isnan(b)), name


def test_parse_setpoint_leaves_everything_else_to_pymavlink() -> None:
    rng = random.Random(3)
    peer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    good = _setpoint(rng).pack(peer)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0x55])
    two = good + _setpoint(rng).pack(peer)
    other = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(peer)
    signed = bytes([good[0], good[1], 1]) + good[3:]
    v1 = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0x0C3F, *[0.0] * 11).pack(peer, force_mavlink1=True)
    for data in (bad_crc, two, other, signed, v1, good[:-3], b"", b"\xfd"):
        assert wire.parse_setpoint(data, _parser()) is None
    busy = _parser()
    busy.parse_buffer(good[:7])  # half a frame of an earlier datagram waits in the parser
    assert wire.parse_setpoint(good, busy) is None


def _fly(rng: random.Random) -> Vehicle:
    """Arm, OFFBOARD and 3 s of random acceleration setpoints, some of them refused."""
    peer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    for k in range(600):
        v.vs.now = k * 0.005
        v.receive(mavlink.MAVLink_set_position_target_local_ned_message(
            0, rng.choice([1, 1, 1, 2]), 1, 1, rng.choice([0x0C3F] * 5 + [0x0C3E]), 0, 0, 0, 0,
            0, 0, rng.uniform(-1, 1), rng.uniform(-1, 1), rng.choice([-0.5] * 9 + [math.nan]),
            0, 0).pack(peer), 0)
        if k == 10:
            v.receive(mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer), 0)
            v.receive(mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0).pack(peer), 0)
        v.tick(k * 0.005, 0.005)
    return v


def test_a_vehicle_flies_the_same_on_either_parser(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same setpoint stream (with foreign, unsupported and NaN ones) flown through the fast
    path and through pymavlink's parser: same flight, same counters, same replies."""
    fast = _fly(random.Random(9))
    monkeypatch.setattr(wire, "parse_setpoint", lambda data, mav: None)
    slow = _fly(random.Random(9))
    assert fast.state is State.OFFBOARD and slow.state is State.OFFBOARD
    assert fast.body.pos == slow.body.pos and fast.body.pos[2] < -1.0
    assert fast.counters == slow.counters
    assert fast.counters.bad_setpoint > 0 and fast.counters.foreign_target > 0
    assert fast.counters.unsupported_setpoint > 0
    assert fast.links[0].outbox.packets == slow.links[0].outbox.packets
