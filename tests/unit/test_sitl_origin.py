"""The SITL's GPS global origin, MAVLink in and out (no sockets, no clock), and its geodesy."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl.fleet import Fleet
from swarm_sitl.fleet_config import DEFAULT_HOME, FleetConfig
from swarm_sitl.geodesy import GeoRef, lla_to_ned
from swarm_sitl.vehicle import Vehicle

SPAWN = (-5.0, 2.5)


class Peer:
    """Sends packets to a vehicle's first link and decodes what it queued there."""

    def __init__(self, v: Vehicle) -> None:
        self.v = v
        self.enc = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.dec = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        self.v.receive(msg.pack(self.enc), 0)
        return self.out()

    def out(self) -> list[mavlink.MAVLink_message]:
        got = [m for p in self.v.links[0].outbox.packets for m in self.dec.parse_buffer(p) or []]
        self.v.links[0].outbox.packets.clear()
        return got

    def request(self, msgid: int) -> list[mavlink.MAVLink_message]:
        nan = [math.nan] * 6
        return self.send(mavlink.MAVLink_command_long_message(1, 1, 512, 0, msgid, *nan))

    def telemetry(self, seconds: float) -> list[mavlink.MAVLink_message]:
        for _ in range(round(seconds / 0.02)):
            self.v.tick(self.v.now + 0.02, 0.02)
            self.v.telemetry(self.v.now)
        return self.out()


def vehicle(origin: str) -> tuple[Vehicle, Peer]:
    o = (SPAWN[0], SPAWN[1], 0.0) if origin == "spawn" else (0.0, 0.0, 0.0)
    v = Vehicle(sysid=1, spawn_ne=SPAWN, origin_ned=o, home_lla=DEFAULT_HOME, links=("offboard",))
    return v, Peer(v)


def origins(msgs: list[mavlink.MAVLink_message]) -> list[tuple[float, float, float]]:
    return [(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3) for m in msgs
            if m.get_type() == "GPS_GLOBAL_ORIGIN"]


def of_type(msgs: list[mavlink.MAVLink_message], kind: str) -> mavlink.MAVLink_message:
    return next(m for m in reversed(msgs) if m.get_type() == kind)


def test_request_message_49_is_acked_and_answered_with_the_shared_origin() -> None:
    _, p = vehicle("shared")
    replies = p.request(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    ack = of_type(replies, "COMMAND_ACK")
    assert ack.command == 512 and ack.result == mavlink.MAV_RESULT_ACCEPTED
    (got,) = origins(replies)
    assert math.dist(lla_to_ned(got, DEFAULT_HOME), (0.0, 0.0, 0.0)) < 0.01


def test_with_spawn_origins_each_origin_is_its_spawn_point_on_the_ellipsoid() -> None:
    _, p = vehicle("spawn")
    (got,) = origins(p.request(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
    exact = pymap3d.ned2geodetic(SPAWN[0], SPAWN[1], 0.0, *DEFAULT_HOME)
    assert abs(got[0] - exact[0]) <= 1e-7 and abs(got[1] - exact[1]) <= 1e-7
    # what a companion computes back from the message: the spawn point, to its rounding (1 cm)
    assert math.dist(lla_to_ned(got, DEFAULT_HOME), (SPAWN[0], SPAWN[1], 0.0)) < 0.01


def test_the_origin_is_sent_by_itself_once_when_set_and_again_when_it_moves() -> None:
    v, p = vehicle("spawn")
    assert len(origins(p.telemetry(0.1))) == 1  # at boot, once
    assert origins(p.telemetry(2.0)) == []
    before_local, before_body = v.est_pos, list(v.body.pos)
    new = pymap3d.ned2geodetic(SPAWN[0] + 1.0, SPAWN[1], 0.0, *DEFAULT_HOME)
    p.send(mavlink.MAVLink_set_gps_global_origin_message(
        1, round(new[0] * 1e7), round(new[1] * 1e7), round(new[2] * 1e3)))
    (got,) = origins(p.telemetry(0.1))
    assert math.dist(lla_to_ned(got, DEFAULT_HOME), (SPAWN[0] + 1.0, SPAWN[1], 0.0)) < 0.01
    # an EKF origin reset: the reported position jumps back 1 m, the vehicle does not move
    assert abs(v.est_pos[0] - (before_local[0] - 1.0)) < 0.01
    assert v.body.pos == before_body


def test_global_position_does_not_depend_on_the_local_origin() -> None:
    ps, pp = vehicle("shared")[1], vehicle("spawn")[1]
    shared, spawn = ps.telemetry(0.5), pp.telemetry(0.5)
    for kind in ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_RAW_INT"):
        a, b = of_type(shared, kind), of_type(spawn, kind)
        lat = "lat" if kind != "HOME_POSITION" else "latitude"
        lon = "lon" if kind != "HOME_POSITION" else "longitude"
        assert abs(getattr(a, lat) - getattr(b, lat)) <= 1, kind  # 1e-7°: 1 cm
        assert abs(getattr(a, lon) - getattr(b, lon)) <= 1, kind
    home = of_type(spawn, "HOME_POSITION")  # spawn origin: home is the origin, local (0, 0, 0)
    (origin,) = origins(pp.request(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    assert abs(home.latitude / 1e7 - origin[0]) <= 1e-7
    exact = pymap3d.ned2geodetic(SPAWN[0], SPAWN[1], 0.0, *DEFAULT_HOME)
    glob = of_type(shared, "GLOBAL_POSITION_INT")
    assert abs(glob.lat / 1e7 - exact[0]) <= 1e-7 and abs(glob.lon / 1e7 - exact[1]) <= 1e-7


def test_fleet_spawn_origins_and_the_first_order_georef() -> None:
    fleet = Fleet(FleetConfig(count=3, gcs_port=0, local_origin="spawn"))
    for v in fleet.vehicles:
        assert math.dist(lla_to_ned(v.origin_lla, DEFAULT_HOME), v.spawn) < 1e-6
    ref = GeoRef(DEFAULT_HOME)
    worst_m = max(math.dist(lla_to_ned(ref.lla((n, e, -10.0)), DEFAULT_HOME), (n, e, -10.0))
                  for n in range(-70, 71, 10) for e in range(-70, 71, 10))
    assert worst_m < 2e-3  # within 100 m of the origin: 2 mm (sitl.geodesy's docstring)
