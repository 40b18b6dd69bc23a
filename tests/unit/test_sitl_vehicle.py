"""The vehicle's MAVLink handling with fake packets (no sockets, no clock)."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl.faults import ActiveFaults
from swarm_sitl.modes import State
from swarm_sitl.vehicle import Vehicle

DT = 0.005
VEL_MASK, ACC_MASK, POS_MASK, PV_MASK, PVA_MASK = 0x09C7, 0x0C3F, 0x09F8, 0x09C0, 0x0800


class Gcs:
    """A fake companion: encodes packets for the vehicle and decodes its replies."""

    def __init__(self, v: Vehicle) -> None:
        self.v = v
        self.enc = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.dec = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.dec.robust_parsing = True
        self.seen: list[mavlink.MAVLink_message] = []  # everything ever received

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        self.v.receive(msg.pack(self.enc), 0)
        return self.replies()

    def replies(self) -> list[mavlink.MAVLink_message]:
        out = []
        for pkt in self.v.links[0].outbox.packets:
            out += self.dec.parse_buffer(pkt) or []
        for lk in self.v.links:
            lk.outbox.packets.clear()
        self.seen += out
        return out

    def cmd(self, command: int, *params: float, target: int = 1) -> int:
        ps = [*params] + [math.nan] * (7 - len(params))
        replies = self.send(mavlink.MAVLink_command_long_message(target, 1, command, 0, *ps))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) <= 1
        return acks[0].result if acks else -1

    def setpoint(self, mask: int, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0,
                 az=0.0, yaw=0.0, target: int = 1, frame: int = 1) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, target, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, 0.0))


def run(v: Vehicle, seconds: float, stream: Gcs | None = None, **sp: float) -> None:
    """Advance the vehicle; with ``stream`` given, re-send a setpoint at 20 Hz like MAVSDK."""
    n = round(seconds / DT)
    for k in range(n):
        if stream is not None and k % 10 == 0:
            stream.setpoint(**sp)  # type: ignore[arg-type]
        v.tick(v.now + DT, DT)
        v.telemetry(v.now)


def airborne(offboard_loss: str = "hold") -> tuple[Vehicle, Gcs]:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), offboard_loss=offboard_loss, links=("offboard",))
    g = Gcs(v)
    assert g.cmd(400, 1) == 0
    assert g.cmd(22) == 0
    run(v, 4.0)
    assert v.state is State.HOLD and abs(v.body.pos[2] + 2.5) < 0.15
    g.replies()
    return v, g


def test_arm_takeoff_hold_land_auto_disarm() -> None:
    v, g = airborne()
    assert g.cmd(21) == 0 and v.state is State.LAND
    run(v, 5.0)
    assert v.state is State.DISARMED and v.body.landed


def test_every_mavsdk_mask_is_followed() -> None:
    v, g = airborne()
    start = list(v.body.pos)
    run(v, 0.2, g, mask=VEL_MASK, vx=1.0)
    assert g.cmd(176, 1, 6, 0) == 0 and v.state is State.OFFBOARD
    run(v, 2.0, g, mask=VEL_MASK, vx=1.0)
    assert abs(v.body.vel[0] - 1.0) < 0.05 and v.body.pos[0] > start[0] + 1.0
    run(v, 4.0, g, mask=POS_MASK, x=3.0, y=2.0, z=-3.0)
    assert math.dist(v.body.pos, (3.0, 2.0, -3.0)) < 0.1
    run(v, 3.0, g, mask=PV_MASK, x=4.0, y=2.0, z=-3.0)
    assert math.dist(v.body.pos, (4.0, 2.0, -3.0)) < 0.1
    run(v, 3.0, g, mask=PVA_MASK, x=4.0, y=3.0, z=-3.0)
    assert math.dist(v.body.pos, (4.0, 3.0, -3.0)) < 0.1
    run(v, 1.0, g, mask=ACC_MASK, ax=1.0)  # p̈ = a, no gravity term
    assert abs(v.body.acc[0] - 1.0) < 1e-6 and 0.8 < v.body.vel[0] < 1.2
    assert abs(v.body.vel[2]) < 1e-6
    assert v.counters.bad_setpoint == 0 and v.counters.unsupported_setpoint == 0


def test_offboard_refused_without_stream_and_loss_failsafe() -> None:
    v, g = airborne()
    assert g.cmd(176, 1, 6, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.state is State.HOLD
    run(v, 0.5, g, mask=VEL_MASK)
    assert g.cmd(176, 1, 6, 0) == 0
    run(v, 0.9)  # stream stopped, COM_OF_LOSS_T = 1 s not reached yet
    assert v.state is State.OFFBOARD
    run(v, 0.3)
    assert v.state is State.HOLD and v.counters.failsafes == 1


def test_offboard_loss_land_selectable() -> None:
    v, g = airborne("land")
    run(v, 0.3, g, mask=VEL_MASK)
    assert g.cmd(176, 1, 6, 0) == 0
    run(v, 1.5)
    assert v.state is State.LAND


def test_nan_setpoint_rejected_and_counted() -> None:
    v, g = airborne()
    g.setpoint(VEL_MASK, vx=math.nan)
    g.setpoint(POS_MASK, x=math.inf)
    assert v.counters.bad_setpoint == 2 and not v.setpoints_streaming()
    g.replies()
    assert any(m.get_type() == "STATUSTEXT" and b"NaN" in m.text.encode() for m in g.seen)
    g.setpoint(VEL_MASK, x=math.nan)  # NaN in an ignored field is fine
    assert v.setpoints_streaming()


def test_foreign_target_ignored() -> None:
    v, g = airborne()
    g.setpoint(VEL_MASK, vx=1.0, target=2)
    assert not v.setpoints_streaming() and v.counters.foreign_target == 1
    assert g.cmd(400, 0, 21196, target=2) == -1  # no ack: not for us
    assert v.state is State.HOLD and v.counters.foreign_target == 2


def test_unsupported_frame_mask_and_command() -> None:
    v, g = airborne()
    g.setpoint(VEL_MASK, frame=8)
    g.setpoint(0x0FFF)  # everything ignored
    g.setpoint(0x09C1)  # partial position
    assert v.counters.unsupported_setpoint == 3
    assert g.cmd(31000) == mavlink.MAV_RESULT_UNSUPPORTED and v.counters.unknown_command == 1
    assert g.cmd(400, math.nan) == mavlink.MAV_RESULT_DENIED


def test_arm_refused_in_air_disarm_refused_in_air() -> None:
    v, g = airborne()
    assert g.cmd(400, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and v.state is State.HOLD
    v2 = Vehicle(sysid=2, spawn_ne=(0.0, 0.0), links=("offboard",))
    v2.healthy = False
    g2 = Gcs(v2)
    assert g2.cmd(400, 1, target=2) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_malformed_bytes_never_crash() -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(
        mavlink.MAVLink(None, 255, 190))
    for junk in (b"", b"\xfd", b"\xfd\xff" + b"\x00" * 300, bytes(range(256)),
                 good[:-2] + b"\x00\x00", b"\xfe\x09" + good):
        v.receive(junk, 0)
    assert v.counters.malformed >= 1


def test_params_read_set_and_message_interval() -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    g = Gcs(v)
    r = g.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0, 9))
    assert [m.param_value for m in r if m.get_type() == "PARAM_VALUE"] == [4.0]
    assert v.takeoff_alt_m == 4.0
    r = g.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", math.nan, 9))
    assert v.takeoff_alt_m == 4.0 and v.counters.bad_param == 1
    r = g.send(mavlink.MAVLink_param_request_list_message(1, 1))
    assert len([m for m in r if m.get_type() == "PARAM_VALUE"]) == len(v.params)
    assert g.cmd(511, 32, 20000) == 0  # LOCAL_POSITION_NED at 50 Hz
    run(v, 1.0)
    n = sum(m.get_type() == "LOCAL_POSITION_NED" for m in g.replies())
    assert 48 <= n <= 52
    assert g.cmd(512, 148) == 0
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in g.seen)
    assert g.cmd(512, 9999) == mavlink.MAV_RESULT_UNSUPPORTED


def test_telemetry_stop_and_jump_faults() -> None:
    v, g = airborne()
    v.faults = ActiveFaults(telemetry_stopped=True)
    run(v, 1.1)
    kinds = {m.get_type() for m in g.replies()}
    assert "HEARTBEAT" in kinds and "LOCAL_POSITION_NED" not in kinds
    before = list(v.body.pos)
    v.faults = ActiveFaults(jump=(2.0, 0.0, 0.0))
    run(v, 6.0)
    assert abs(v.body.pos[0] - (before[0] - 2.0)) < 0.1  # holds on the shifted estimate
    assert abs(v.est_pos[0] - before[0]) < 0.1
