"""The SITL's geofence with fake MAVLink packets: the mission protocol as MAVSDK drives it, the
items PX4 takes, and the breach → GF_ACTION (no sockets, no clock)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl import fence
from swarm_sitl.geodesy import ned_to_lla
from swarm_sitl.modes import State
from swarm_sitl.vehicle import Vehicle
from tests.unit.test_sitl_vehicle import VEL_MASK, Gcs, airborne, run

FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def item(v: Vehicle, seq: int, command: int, param1: float, n_m: float, e_m: float,
         frame: int = mavlink.MAV_FRAME_GLOBAL) -> mavlink.MAVLink_message:
    """A fence item at (n_m, e_m) of the shared frame, as MAVSDK encodes it."""
    lat, lon, _ = ned_to_lla((n_m, e_m, 0.0), v.home_lla)
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, int(seq == 0), 0, param1, 0.0, 0.0, 0.0, round(lat * 1e7),
        round(lon * 1e7), 0.0, FENCE)


def set_param(v: Vehicle, name: str, value: float) -> None:
    v.params.params[v.params._index[name]].value = value


def of_type(msgs: list, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind]


def upload(g: Gcs, items: list) -> int:
    """The whole transfer, answering each request; the MISSION_ACK's result."""
    r = g.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), FENCE))
    for _ in items:
        req = of_type(r, "MISSION_REQUEST_INT")
        if not req:
            break
        assert req[0].mission_type == FENCE
        r = g.send(items[req[0].seq])
    acks = of_type(r, "MISSION_ACK")
    assert len(acks) == 1 and acks[0].mission_type == FENCE
    return int(acks[0].type)


def circle(v: Vehicle, radius_m: float, n_m: float = 0.0, e_m: float = 0.0, seq: int = 0):
    return item(v, seq, fence.CIRCLE_IN, radius_m, n_m, e_m)


def test_circle_and_polygon_upload_as_mavsdk_sends_them_and_download() -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    g = Gcs(v)
    square = [item(v, k, fence.VERTEX_IN, 4.0, n, e)
              for k, (n, e) in enumerate([(-10, -10), (10, -10), (10, 10), (-10, 10)])]
    items = [*square, circle(v, 50.0, 1.0, 2.0, seq=4)]
    assert upload(g, items) == mavlink.MAV_MISSION_ACCEPTED
    poly, circ = v.fence.shapes
    assert poly.inclusion and len(poly.vertices_ne) == 4
    assert poly.vertices_ne[0] == pytest.approx((-10.0, -10.0), abs=0.02)
    assert circ.radius_m == 50.0 and circ.vertices_ne[0] == pytest.approx((1.0, 2.0), abs=0.02)
    r = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, FENCE))
    assert [m.count for m in of_type(r, "MISSION_COUNT")] == [5]
    got = of_type(g.send(mavlink.MAVLink_mission_request_int_message(1, 1, 4, FENCE)),
                  "MISSION_ITEM_INT")
    assert [(m.command, m.param1, m.x, m.y) for m in got] == [
        (items[4].command, 50.0, items[4].x, items[4].y)]


def test_lost_messages_are_recovered_as_px4_does() -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    g = Gcs(v)
    a, b = circle(v, 30.0), item(v, 1, fence.CIRCLE_OUT, 2.0, 5.0, 5.0)
    g.send(mavlink.MAVLink_mission_count_message(1, 1, 2, FENCE))
    r = g.send(b)  # out of order: item 0 is asked for again
    assert [m.seq for m in of_type(r, "MISSION_REQUEST_INT")] == [0]
    r = g.send(a)
    assert [m.seq for m in of_type(r, "MISSION_REQUEST_INT")] == [1]
    r = g.send(a)  # a repeat (our request was lost): item 1 again
    assert [m.seq for m in of_type(r, "MISSION_REQUEST_INT")] == [1]
    assert of_type(g.send(b), "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    again = of_type(g.send(b), "MISSION_ACK")  # our ACK was lost: the last item again
    assert [m.type for m in again] == [mavlink.MAV_MISSION_ACCEPTED]
    assert len(v.fence.shapes) == 2 and not v.fence.shapes[1].inclusion


@pytest.mark.parametrize(("bad", "result"), [
    ("command", mavlink.MAV_MISSION_UNSUPPORTED),
    ("frame", mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    ("radius", mavlink.MAV_MISSION_INVALID_PARAM1),
    ("two vertices", mavlink.MAV_MISSION_INVALID_PARAM1),
])
def test_a_bad_fence_is_refused_whole_and_the_old_one_stays(bad: str, result: int) -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    g = Gcs(v)
    assert upload(g, [circle(v, 20.0)]) == mavlink.MAV_MISSION_ACCEPTED
    items = {
        "command": [item(v, 0, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0)],
        "frame": [item(v, 0, fence.CIRCLE_IN, 5.0, 0.0, 0.0, frame=mavlink.MAV_FRAME_LOCAL_NED)],
        "radius": [circle(v, -1.0)],
        "two vertices": [item(v, 0, fence.VERTEX_IN, 2.0, 0, 0), item(v, 1, fence.VERTEX_IN,
                                                                      2.0, 5, 5)],
    }[bad]
    assert upload(g, items) == result
    assert [s.radius_m for s in v.fence.shapes] == [20.0]


def test_too_many_items_clear_and_other_mission_types() -> None:
    v = Vehicle(sysid=1, spawn_ne=(0.0, 0.0), links=("offboard",))
    g = Gcs(v)
    r = g.send(mavlink.MAVLink_mission_count_message(1, 1, fence.MAX_FENCE_ITEMS + 1, FENCE))
    assert of_type(r, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_NO_SPACE
    assert upload(g, [circle(v, 20.0)]) == mavlink.MAV_MISSION_ACCEPTED
    r = g.send(mavlink.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert of_type(r, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert v.fence.shapes == []
    assert upload(g, [circle(v, 20.0)]) == mavlink.MAV_MISSION_ACCEPTED
    assert upload(g, []) == mavlink.MAV_MISSION_ACCEPTED and v.fence.shapes == []  # count 0
    mission = mavlink.MAV_MISSION_TYPE_MISSION
    r = g.send(mavlink.MAVLink_mission_count_message(1, 1, 3, mission))
    assert [(m.type, m.mission_type) for m in of_type(r, "MISSION_ACK")] == [
        (mavlink.MAV_MISSION_UNSUPPORTED, mission)]
    r = g.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission))
    assert [m.count for m in of_type(r, "MISSION_COUNT")] == [0]
    r = g.send(mavlink.MAVLink_mission_count_message(2, 1, 1, FENCE))  # another vehicle's
    assert r == [] and v.counters.foreign_target == 1


def fly_out(v: Vehicle, g: Gcs, seconds: float = 6.0) -> None:
    """Offboard at 1 m/s north from the hover point."""
    run(v, 0.3, g, mask=VEL_MASK, vx=1.0)
    assert g.cmd(176, 1, 6, 0) == 0 and v.state is State.OFFBOARD
    run(v, seconds, g, mask=VEL_MASK, vx=1.0)


@pytest.mark.parametrize(("action", "state"), [
    (fence.GF_HOLD, State.HOLD), (fence.GF_RETURN, State.RTL), (fence.GF_LAND, State.LAND),
    (fence.GF_TERMINATE, State.DISARMED), (fence.GF_WARN, State.OFFBOARD),
    (fence.GF_NONE, State.OFFBOARD),
])
def test_flying_out_of_the_circle_runs_gf_action(action: int, state: State) -> None:
    v, g = airborne()
    set_param(v, "GF_ACTION", action)
    assert upload(g, [circle(v, 3.0)]) == mavlink.MAV_MISSION_ACCEPTED
    fly_out(v, g)
    assert v.state is state
    texts = [m.text for m in of_type(g.seen, "STATUSTEXT") if "Geofence" in m.text]
    if action == fence.GF_NONE:
        assert texts == []
    else:
        assert texts[0] == f"Geofence breached, {fence.ACTIONS[action][1]}"
        assert len(texts) == 1  # once per excursion, not every tick outside
    if action == fence.GF_HOLD:
        assert 3.0 < v.body.pos[0] < 4.5  # stopped just outside


def test_px4_distance_limits_from_home() -> None:
    v, g = airborne()
    set_param(v, "GF_MAX_VER_DIST", 4.0)
    run(v, 0.3, g, mask=VEL_MASK, vz=-1.0)
    assert g.cmd(176, 1, 6, 0) == 0
    run(v, 3.0, g, mask=VEL_MASK, vz=-1.0)  # climbs from 2.5 m through 4 m
    assert v.state is State.HOLD and -v.body.pos[2] < 4.6
    assert "too high above home" in v.events[-2][1]
    v2, g2 = airborne()
    set_param(v2, "GF_MAX_HOR_DIST", 2.0)
    fly_out(v2, g2, 4.0)
    assert v2.state is State.HOLD


def test_inside_polygon_even_odd() -> None:
    square = ((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0))
    assert fence.inside_polygon((2.0, 2.0), square)
    assert not fence.inside_polygon((5.0, 2.0), square)
    assert not fence.inside_polygon((2.0, -0.1), square)
    notch = ((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (2.0, 1.0), (0.0, 4.0))
    assert not fence.inside_polygon((2.0, 3.0), notch) and fence.inside_polygon((1.0, 1.0), notch)
    shapes = [fence.Shape(True, square), fence.Shape(False, ((1.0, 1.0),), 0.5)]
    assert fence.outside(shapes, (2.0, 2.0)) is None
    assert fence.outside(shapes, (1.2, 1.0)) == "inside an exclusion zone"
    assert fence.outside(shapes, (9.0, 9.0)) == "outside the fence"
