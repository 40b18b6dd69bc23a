"""The vehicle's geofence, as PX4 keeps it: uploaded over MAVLink's mission protocol, checked
against the vehicle's true position every physics tick, and a breach answered by ``GF_ACTION``.

**Upload** (``mission_type = MAV_MISSION_TYPE_FENCE``; the vehicle drives the transfer, as in
PX4 and as MAVSDK's ``geofence.upload_geofence`` expects)::

    GCS  MISSION_COUNT(n)      →                      (n = 0: the fence is cleared, ACCEPTED)
         ← MISSION_REQUEST_INT(0)       MISSION_ITEM_INT(0) →
         ← MISSION_REQUEST_INT(1)       …  MISSION_ITEM_INT(n − 1) →
         ← MISSION_ACK(ACCEPTED | the reason it is refused)

An item arriving out of order is answered by requesting the expected one again (a lost request
makes MAVSDK re-send the previous item); a new MISSION_COUNT restarts the transfer; the last
item repeated after the ACK (the ACK was lost) gets the ACK again. MISSION_CLEAR_ALL clears the
fence; MISSION_REQUEST_LIST → MISSION_COUNT, MISSION_REQUEST(_INT) → MISSION_ITEM_INT downloads
it. Missions and rally points are not modelled: their lists read as empty and their uploads
are UNSUPPORTED.

**Items** (what MAVSDK sends: frame MAV_FRAME_GLOBAL, x/y = latitude/longitude·1e7):
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (param1 = radius, m) and
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 = the polygon's vertex count,
the vertices in order); MAV_CMD_NAV_FENCE_RETURN_POINT is accepted and ignored. A fence that
does not parse is refused whole (the previous one stays): an unknown command UNSUPPORTED, a
non-global frame UNSUPPORTED_FRAME, a bad radius or vertex count INVALID_PARAM1, a latitude
or longitude out of range INVALID_PARAM5_X / INVALID_PARAM6_Y; more than
:data:`MAX_FENCE_ITEMS` items NO_SPACE.

**Breach** (PX4's rules): while armed and off the ground the vehicle is *outside* when it is
outside every inclusion fence (if there is one), inside an exclusion fence, further than
``GF_MAX_HOR_DIST`` from home horizontally or higher than ``GF_MAX_VER_DIST`` above it (0 =
off; home = the spawn point). Shapes are converted once, at upload, from WGS-84 to the fleet's
shared NED frame (``pymap3d`` via ``sitl.geodesy``), where the true position is tested. On the
step from inside to outside the vehicle acts on ``GF_ACTION``: 0 nothing, 1 a warning, 2 Hold,
3 Return, 4 terminate (motors off: it falls), 5 Land, with a critical STATUSTEXT
(``Geofence breached, holding``); it acts again only after it has been inside once more, and
not while it is still in that action's mode (a vehicle holding at the fence that drifts out
again is left holding). :meth:`Geofence.check` decides and returns the :class:`Breach`; the
vehicle (``sitl.vehicle``) acts on it.

The fence works on the vehicle's :class:`~sitl.state.VehicleState`; mission-protocol messages
reach it through the vehicle by :data:`MISSION_HANDLERS`, and its replies go out on the link
the request came in on.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from .geodesy import lla_to_ned
from .modes import Input, State
from .peer_link import Link
from .state import VehicleState

FENCE: int = mavlink.MAV_MISSION_TYPE_FENCE
ALL_TYPES: int = mavlink.MAV_MISSION_TYPE_ALL
MAX_FENCE_ITEMS = 64
MIN_POLYGON_VERTICES = 3
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
})
CIRCLE_IN: int = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_OUT: int = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
VERTEX_IN: int = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
VERTEX_OUT: int = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
RETURN_POINT: int = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT
ACCEPTED: int = mavlink.MAV_MISSION_ACCEPTED

# GF_ACTION (PX4): what a breach does; the mode-machine input and the STATUSTEXT's last words
GF_NONE, GF_WARN, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = range(6)
ACTIONS: dict[int, tuple[Input | None, str]] = {
    GF_WARN: (None, "warning only"), GF_HOLD: (Input.HOLD, "holding"),
    GF_RETURN: (Input.RTL, "returning"), GF_TERMINATE: (Input.FORCE_DISARM, "terminating"),
    GF_LAND: (Input.LAND, "landing"),
}
#: The mode each action puts the vehicle in: a breach in that mode already changes nothing.
ACTION_STATES = {Input.HOLD: State.HOLD, Input.RTL: State.RTL, Input.LAND: State.LAND}

NE = tuple[float, float]


@dataclass(frozen=True)
class Item:
    """One fence item as uploaded (kept to be downloaded again as it came)."""

    seq: int
    frame: int
    command: int
    param1: float
    x: int
    y: int


@dataclass(frozen=True)
class Shape:
    """A circle (``radius_m`` > 0, one vertex: its centre) or a polygon, in shared NE metres."""

    inclusion: bool
    vertices_ne: tuple[NE, ...]
    radius_m: float = 0.0

    def contains(self, p: NE) -> bool:
        if self.radius_m > 0.0:
            c = self.vertices_ne[0]
            return math.hypot(p[0] - c[0], p[1] - c[1]) <= self.radius_m
        return inside_polygon(p, self.vertices_ne)


def inside_polygon(p: NE, vertices: tuple[NE, ...]) -> bool:
    """Even-odd rule: does the ray from ``p`` towards +east cross the edges an odd number of
    times?"""
    inside = False
    n = len(vertices)
    for i in range(n):
        (a0, a1), (b0, b1) = vertices[i], vertices[(i + 1) % n]
        if (a0 > p[0]) != (b0 > p[0]):
            cross_e = a1 + (p[0] - a0) * (b1 - a1) / (b0 - a0)
            if p[1] < cross_e:
                inside = not inside
    return inside


def parse_items(items: list[Item], home_lla: tuple[float, float, float]
                ) -> list[Shape] | int:
    """The shapes of an uploaded fence, or the MAV_MISSION_RESULT that refuses it."""
    shapes: list[Shape] = []
    i = 0
    while i < len(items):
        it = items[i]
        bad = _item_problem(it)
        if bad is not None:
            return bad
        if it.command == RETURN_POINT:
            i += 1
            continue
        if it.command in (CIRCLE_IN, CIRCLE_OUT):
            if not (math.isfinite(it.param1) and it.param1 > 0.0):
                return int(mavlink.MAV_MISSION_INVALID_PARAM1)
            shapes.append(Shape(it.command == CIRCLE_IN, (_ne(it, home_lla),), it.param1))
            i += 1
            continue
        group = _polygon(items, i)
        if group is None:
            return int(mavlink.MAV_MISSION_INVALID_PARAM1)
        shapes.append(Shape(it.command == VERTEX_IN, tuple(_ne(v, home_lla) for v in group)))
        i += len(group)
    return shapes


def _item_problem(it: Item) -> int | None:
    if it.command not in (CIRCLE_IN, CIRCLE_OUT, VERTEX_IN, VERTEX_OUT, RETURN_POINT):
        return int(mavlink.MAV_MISSION_UNSUPPORTED)
    if it.frame not in GLOBAL_FRAMES:
        return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
    if not -90e7 <= it.x <= 90e7:
        return int(mavlink.MAV_MISSION_INVALID_PARAM5_X)
    if not -180e7 <= it.y <= 180e7:
        return int(mavlink.MAV_MISSION_INVALID_PARAM6_Y)
    return None


def _polygon(items: list[Item], start: int) -> list[Item] | None:
    """The vertices of the polygon starting at ``start`` (param1 = how many), or ``None``."""
    first = items[start]
    n = int(first.param1) if math.isfinite(first.param1) else 0
    group = items[start:start + n]
    if (n < MIN_POLYGON_VERTICES or n != first.param1 or len(group) != n
            or any(v.command != first.command or v.param1 != first.param1 for v in group)):
        return None
    return group


def _ne(it: Item, home_lla: tuple[float, float, float]) -> NE:
    n, e, _ = lla_to_ned((it.x / 1e7, it.y / 1e7, home_lla[2]), home_lla)
    return n, e


def outside(shapes: list[Shape], p: NE) -> str | None:
    """Why ``p`` breaches the fence shapes (``None``: it does not)."""
    if any(not s.inclusion and s.contains(p) for s in shapes):
        return "inside an exclusion zone"
    inclusions = [s for s in shapes if s.inclusion]
    if inclusions and not any(s.contains(p) for s in inclusions):
        return "outside the fence"
    return None


@dataclass(frozen=True)
class Breach:
    """A step from inside to outside that GF_ACTION acts on: why, the STATUSTEXT's last words,
    and the mode-machine input to run (``None``: a warning only)."""

    why: str
    words: str
    inp: Input | None


@dataclass
class Upload:
    """A transfer in progress: how many items, those received so far, the link it came on."""

    count: int
    items: list[Item]
    link: Link
    peer: tuple[int, int]


class Geofence:
    """A vehicle's fence: the mission-protocol side and the breach check (see the module
    docstring)."""

    def __init__(self, vs: VehicleState) -> None:
        self.vs = vs
        self.items: list[Item] = []
        self.shapes: list[Shape] = []
        self.upload: Upload | None = None
        self.breached = False  # outside now, and already acted on
        self._last_ack: tuple[Link, tuple[int, int], int] | None = None  # (link, peer, count)

    # ---------------------------------------------------------------- the mission protocol
    @staticmethod
    def _peer(msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _ack(self, link: Link, peer: tuple[int, int], result: int, mission_type: int) -> None:
        link.mav.mission_ack_send(peer[0], peer[1], result, mission_type)

    def _request(self, up: Upload, seq: int) -> None:
        up.link.mav.mission_request_int_send(up.peer[0], up.peer[1], seq, FENCE)

    def on_count(self, msg: Any, link: Link) -> None:
        peer = self._peer(msg)
        if msg.mission_type != FENCE:
            self._ack(link, peer, int(mavlink.MAV_MISSION_UNSUPPORTED), msg.mission_type)
            return
        if msg.count > MAX_FENCE_ITEMS:
            self._ack(link, peer, int(mavlink.MAV_MISSION_NO_SPACE), FENCE)
            return
        if msg.count == 0:
            self.clear()
            self._ack(link, peer, ACCEPTED, FENCE)
            return
        self.upload = Upload(msg.count, [], link, peer)
        self._request(self.upload, 0)

    def on_item(self, msg: Any, link: Link) -> None:
        up = self.upload
        if msg.mission_type != FENCE:
            self.vs.counters.ignored_message += 1
            return
        if up is None:  # the last item again: our ACK was lost
            last = self._last_ack
            if last is not None and msg.seq == last[2] - 1:
                self._ack(last[0], last[1], ACCEPTED, FENCE)
            return
        expected = len(up.items)
        if msg.seq != expected:
            self._request(up, expected)
            return
        up.items.append(Item(seq=msg.seq, frame=msg.frame, command=msg.command, param1=msg.param1,
                             x=msg.x, y=msg.y))
        if len(up.items) < up.count:
            self._request(up, len(up.items))
            return
        self.upload = None
        self._commit(up)

    def _commit(self, up: Upload) -> None:
        parsed = parse_items(up.items, self.vs.home_lla)
        if isinstance(parsed, int):
            self._ack(up.link, up.peer, parsed, FENCE)
            return
        self.items, self.shapes, self.breached = up.items, parsed, False
        self._last_ack = (up.link, up.peer, up.count)
        self._ack(up.link, up.peer, ACCEPTED, FENCE)

    def on_clear(self, msg: Any, link: Link) -> None:
        if msg.mission_type in (FENCE, ALL_TYPES):
            self.clear()
            self._ack(link, self._peer(msg), ACCEPTED, msg.mission_type)
        else:
            self._ack(link, self._peer(msg), int(mavlink.MAV_MISSION_UNSUPPORTED),
                      msg.mission_type)

    def on_request_list(self, msg: Any, link: Link) -> None:
        n = len(self.items) if msg.mission_type == FENCE else 0  # no missions, no rally points
        peer = self._peer(msg)
        link.mav.mission_count_send(peer[0], peer[1], n, msg.mission_type)

    def on_request(self, msg: Any, link: Link) -> None:
        peer = self._peer(msg)
        if msg.mission_type != FENCE or not 0 <= msg.seq < len(self.items):
            self._ack(link, peer, int(mavlink.MAV_MISSION_INVALID_SEQUENCE), msg.mission_type)
            return
        it = self.items[msg.seq]
        link.mav.mission_item_int_send(peer[0], peer[1], it.seq, it.frame, it.command,
                                       int(it.seq == 0), 0, it.param1, 0.0, 0.0, 0.0, it.x,
                                       it.y, 0.0, FENCE)

    def clear(self) -> None:
        self.items, self.shapes, self.upload, self.breached = [], [], None, False

    # ---------------------------------------------------------------- the breach check
    def violation(self) -> str | None:
        """Why the vehicle's true position breaches the fence or the GF_MAX_* limits."""
        v = self.vs
        p, home = v.body.pos, v.spawn
        max_hor_m, max_ver_m = v.param("GF_MAX_HOR_DIST"), v.param("GF_MAX_VER_DIST")
        if max_hor_m > 0.0 and math.hypot(p[0] - home[0], p[1] - home[1]) > max_hor_m:
            return "too far from home"
        if max_ver_m > 0.0 and home[2] - p[2] > max_ver_m:
            return "too high above home"
        return outside(self.shapes, (p[0], p[1])) if self.shapes else None

    def check(self) -> Breach | None:
        """Each tick: the breach GF_ACTION acts on, on the step from inside to outside
        (airborne only); ``None`` when there is nothing to do."""
        v = self.vs
        if v.mode is State.DISARMED or v.body.landed:
            self.breached = False
            return None
        why = self.violation()
        if why is None or self.breached:
            self.breached = why is not None
            return None
        self.breached = True
        action = ACTIONS.get(int(v.param("GF_ACTION")))
        if action is None:  # GF_ACTION 0: none
            return None
        inp, words = action
        if inp is not None and ACTION_STATES.get(inp) is v.mode:
            return None  # holding at the fence and drifting out again: already done
        return Breach(why, words, inp)


# mission-protocol message type -> the geofence's handler (MISSION_ACK of a download: nothing)
MISSION_HANDLERS: dict[str, Callable[[Geofence, Any, Link], None]] = {
    "MISSION_COUNT": Geofence.on_count,
    "MISSION_ITEM_INT": Geofence.on_item,
    "MISSION_REQUEST_LIST": Geofence.on_request_list,
    "MISSION_REQUEST_INT": Geofence.on_request,
    "MISSION_REQUEST": Geofence.on_request,
    "MISSION_CLEAR_ALL": Geofence.on_clear,
    "MISSION_ACK": lambda fence, msg, link: None,
}
