"""Leaving: keep drones apart when the whole swarm lands at once.

Each drone first climbs straight up to its own transit layer, crosses at that height to above
its take-off spot, and only then lands. Layers are :data:`LAYER_GAP_M` apart, starting
:data:`LAYER_GAP_M` above the curve's top and ending :data:`CEILING_MARGIN_M` below the
geofence ceiling, and are handed out by the drones' heights when they leave (the highest drone
gets the highest layer, ties broken by id), so climbs never pass each other; drones share a
layer only when the ceiling leaves fewer layers than drones. The separation guard covers what
layering cannot.

Drones do not always leave together: a lossy link brings the land command seconds apart, and
a drone may leave by itself (an orphan timed out). Ranks taken at different times can give two
drones one layer (two crossed at 0.48 m, measured under 20 % loss; 0.39 m between two that could
not hear each other). So with ``swarm.drones`` known every drone has a **layer of its own**,
the k-th of the sorted ids the k-th layer, whoever hears whom (the ceiling leaves room: the
join's layers, 1.5 m apart, fit). And a leaving drone says which layer it flies to
(``AgentState.layer``): a drone that starts to leave takes the nearest layer that no other
leaving drone has claimed, and of two that claimed one layer at the same time, the higher id
moves to another while it is still climbing. A climb never passes another
airborne drone: while one is above it, less than :data:`CLIMB_CLEAR_SHARE` of the step-aside
clearance (1.2 m) away sideways and below its layer, the climb stops :data:`CLIMB_KEEP_M`
under it, backing off to that distance if it overshot (never below where the climb began) (a
drone that left earlier crossing at its layer moves on; a formation drone above steps aside,
guard.py), so a late leaver never climbs through an earlier one's crossing; level with such a
drone it keeps that distance too, unless that one leaves to a higher layer
(:func:`climb_target`'s ``level_first``). A crossing never passes under a descending drone
(one landing over its take-off spot from a higher layer, or failing safe): while its way to
above home runs through such a column (guard.py's clearance), it waits where it is — or, in
the column's clearance already, moves out of it on the side away. It waits so beside a
drone still climbing to its layer (:func:`climb_column`), too.

A leaving drone cut off from the drones in the air (its Wi-Fi cut: obstacles.py's blind, they
went quiet together) **holds where it is** (:meth:`LeavePlan.blind`): the others cannot see it
climb or cross either, and picture it where they heard it last, an obstacle with its column up
to its layer (obstacles.py). It leaves on once it hears anyone again; blind past
``safety.orphan_timeout_s`` it does what the others then take a lost drone to do — what its
own PX4 does with an orphan (orphan_plan.py): land where it is (once nothing is below it:
air_hold.py), or hold (PX4 Hold, until it hears the swarm again).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from companion.drone.guard import ASIDE_KEEP, clear_of_columns, column_yield_m, sideways_m
from companion.law.control import Gains, Limits, goto_step
from companion.law.ops import SCALAR
from companion.link.autopilot.protocol import Vec3

LAYER_GAP_M = 1.25  # a quarter above the 1 m separation: a climb settles into its layer
#: Heights closer than this count as the same when layers are handed out (ties go by id).
SAME_HEIGHT_M = 0.3
CEILING_MARGIN_M = 1.0
#: A leg is done within this distance of its end, slower than :data:`ARRIVED_SPEED_M_S`.
LEAVE_TOLERANCE_M = 0.4
ARRIVED_SPEED_M_S = 0.3
#: Leaving gives up (and lands where it is) after this long.
LEAVE_TIMEOUT_S = 60.0
#: A climb waits under another drone closer than this share of the step-aside clearance
#: sideways (guard.py: a formation drone above a climb steps aside to that clearance, and so
#: must then be out of the climb's way; with the clearance itself, drones that had stepped to
#: 1.49 m kept a climb waiting under them until the leave timed out, measured) ...
CLIMB_CLEAR_SHARE = 0.8
#: ... this far below it.
CLIMB_KEEP_M = 1.25
#: A drone less than this above is level, not above: climbing, the gap to it can shrink only
#: from √(d² + h²) to d, less than 5 mm at d = 1 m (two drones at one height, each the other's
#: "above" by a millimetre of estimate, waited for each other to the leave timeout).
LEVEL_M = 0.1
#: A drone unheard that may still be flying (silent, or lost in a partition: its companion
#: lives) may have flown on this far before it heard of the hold, or stepped aside: a climb
#: keeps that much more room from it (a drone leaving by itself after a partition may climb
#: past one pictured 0.7 m from where it is).
UNHEARD_DRIFT_M = 1.0
#: A crossing's way is checked for descending columns at points this far apart.
PATH_STEP_M = 0.25


def layer_count(curve_top_m: float, ceiling_m: float) -> int:
    """How many transit layers fit between the curve's top and the ceiling (at least one)."""
    return max(1, int((ceiling_m - CEILING_MARGIN_M - curve_top_m - LAYER_GAP_M)
                      // LAYER_GAP_M) + 1)


def layer_altitude_m(layer: int, curve_top_m: float) -> float:
    """The altitude of transit layer ``layer`` (1 is the lowest)."""
    return curve_top_m + LAYER_GAP_M * layer


def transit_layer(pos_ned_m: Vec3, drone_id: int, others: list[tuple[int, Vec3]],
                  claimed: dict[int, int], layers: int, own: int | None = None) -> int:
    """My layer (1..``layers``): ``own`` (with ``swarm.drones``, every drone has a layer of
    its own), else by my height's rank among the airborne drones (ties by id); or the nearest
    one to it that no other leaving drone has ``claimed`` (layer: ids)."""
    if own is None:
        own = sum(1 for i, p in others if math.isfinite(p[2]) and _below(p[2], i, pos_ned_m[2],
                                                                        drone_id)) + 1
    return free_layer((own - 1) % layers + 1, set(claimed), layers)


def free_layer(want: int, taken: set[int], layers: int) -> int:
    """``want``, or the nearest layer to it not in ``taken`` (above first); ``want`` if every
    layer is taken."""
    for k in range(layers):
        for layer in (want + k, want - k):
            if 1 <= layer <= layers and layer not in taken:
                return layer
    return want


def claims(layers_by_id: dict[int, int]) -> dict[int, int]:
    """``{layer: lowest id}`` of the other leaving drones' layers (``{id: layer}``, 0 none)."""
    out: dict[int, int] = {}
    for i, layer in sorted(layers_by_id.items()):
        if layer > 0:
            out.setdefault(layer, i)
    return out


def _below(other_down_m: float, other_id: int, my_down_m: float, my_id: int) -> bool:
    """The other drone ranks below me: lower by more than :data:`SAME_HEIGHT_M`, or as high
    within it and of a lower id (two drones that start leaving a tick apart, one already
    climbing, still rank each other the same way)."""
    lower_by_m = other_down_m - my_down_m  # down is positive: > 0 means the other is lower
    return lower_by_m > SAME_HEIGHT_M or (abs(lower_by_m) <= SAME_HEIGHT_M
                                          and other_id < my_id)


@dataclass
class LeavePlan:
    """The legs of one departure: up to my layer, across to above home. Made on first use."""

    legs: list[Vec3] = field(default_factory=list)
    layer: int = 0  # 0 until handed out
    waiting_at: Vec3 | None = None  # where a crossing waits for a column to clear
    climb_from_m: float = math.nan  # the height (NED down) its climb began at
    #: where it holds while it hears nobody (:meth:`blind`), and since when (monotonic s)
    held_at: Vec3 | None = None
    blind_since_s: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def climbing(self) -> bool:
        return len(self.legs) == 2

    def set_layer(self, layer: int, altitude_m: float, pos: Vec3, home: Vec3 | None) -> None:
        """Fly to ``layer`` (at ``altitude_m``): the legs are made the first time, and only
        their height changes while climbing."""
        if not self.legs:
            home = home or pos
            self.legs = [(pos[0], pos[1], 0.0), (home[0], home[1], 0.0)]
            self.climb_from_m = pos[2]
        self.layer = layer
        self.legs = [(n, e, -altitude_m) for n, e, _ in self.legs]

    def blind(self, blind: bool, hears: bool, pos: Vec3, now_s: float) -> float:
        """From when it is ``blind`` (cut off from the drones in the air: they cannot hear it
        either, nor see it climb or cross, and picture it where it was last heard) until it
        ``hears`` anyone again, hold where it is. The seconds it has been blind (0: not)."""
        if self.held_at is None or self.blind_since_s is None:
            if not blind:
                return 0.0
            self.held_at, self.blind_since_s = pos, now_s
            self.notes.append("leaving: hears none of the drones in the air; holding here "
                              "until it does (safety.orphan_timeout_s at most)")
        elif hears:
            self.notes.append("leaving: hears the swarm again; leaving on")
            self.held_at = self.blind_since_s = None
            return 0.0
        return now_s - self.blind_since_s

    def step(self, pos: Vec3, vel: Vec3, gains: Gains, limits: Limits, push: Vec3,
             others: list[Vec3], columns: list[Vec3], clear_m: float,
             unheard: Sequence[Vec3] = (), level_first: Sequence[Vec3] = ()
             ) -> tuple[Vec3, Vec3, Vec3, bool]:
        """``(target, vel_cmd, acc_cmd, done)`` for this tick; ``done`` once above home;
        ``others``: the other airborne drones' positions (a climb waits under them);
        ``columns``: descending drones (a crossing waits for them, ``clear_m`` away);
        ``unheard``: those of ``others`` that may be :data:`UNHEARD_DRIFT_M` off (obstacles.py):
        a climb keeps that much more room from them; ``level_first``: those a climb level with
        them waits for (:func:`climb_target`)."""
        leg_end = self.legs[0]
        if self.held_at is not None:
            target = self.held_at
        elif self.climbing:
            share = CLIMB_CLEAR_SHARE * clear_m
            target = climb_target(pos, climb_target(pos, leg_end, others, share, level_first,
                                                    self.climb_from_m),
                                  unheard, share + UNHEARD_DRIFT_M, floor_m=self.climb_from_m)
        else:
            target = self._cross_target(pos, leg_end, columns, clear_m, others)
        vcmd, acmd, _ = goto_step(pos, vel, target, gains, limits, SCALAR, push)
        arrived = (math.dist(pos, leg_end) < LEAVE_TOLERANCE_M  # not where a climb waits
                   and math.hypot(*vel) < ARRIVED_SPEED_M_S)
        if arrived and len(self.legs) > 1:
            self.legs.pop(0)
            arrived = False
        return target, vcmd, acmd, arrived

    def _cross_target(self, pos: Vec3, end: Vec3, columns: list[Vec3], clear_m: float,
                      others: list[Vec3]) -> Vec3:
        """``end``, or where it waits while its way there runs through a descending column:
        where it is, or — in a column's clearance already (the drone above it began to land
        as it came by) — the spot out of it on the side away from it, the one with the most
        room from ``others`` (flying on, it crossed under that landing at 0.45 m, measured).
        The spot is kept while it stays clear of every column (guard.py's ASIDE_KEEP)."""
        blocked = bool(columns) and not path_clear(pos, end, columns, clear_m)
        if blocked:
            spot = self.waiting_at
            if spot is None or not clear_of_columns(spot, columns, ASIDE_KEEP * clear_m):
                if self.waiting_at is None:
                    self.notes.append("leaving: waiting at its layer for a descending drone")
                shift = column_yield_m(pos, columns, clear_m, others, tie_north=True)
                spot = (pos[0] + shift[0], pos[1] + shift[1], pos[2])
                self.waiting_at = spot
            return spot
        if self.waiting_at is not None:
            self.waiting_at = None
            self.notes.append("leaving: crossing on")
        return end


def climb_column(pos_ned_m: Vec3, layer: int, curve_top_m: float) -> Vec3 | None:
    """Another leaving drone still climbing to its ``layer`` (more than
    :data:`LEAVE_TOLERANCE_M` below it): the column from its layer's height down, where it is,
    which a crossing waits beside (a crossing came by as a climb came up through its height:
    0.73 m, measured; the climb waits only under a drone within its clearance, and the
    crossing reached it from the side). ``None`` at its layer, or with no layer yet."""
    if layer <= 0:
        return None
    column = layer_column(pos_ned_m, layer, curve_top_m)
    if not pos_ned_m[2] - column[2] > LEAVE_TOLERANCE_M:  # (NED: down is positive)
        return None
    return column


def layer_column(pos_ned_m: Vec3, layer: int, curve_top_m: float) -> Vec3:
    """The top of the column from transit ``layer``'s height (or ``pos_ned_m``'s, if higher)
    down to the ground, above ``pos_ned_m``: where a leaving drone there may climb to."""
    top = -layer_altitude_m(layer, curve_top_m)
    return (pos_ned_m[0], pos_ned_m[1], min(pos_ned_m[2], top))


def path_clear(start: Vec3, end: Vec3, columns: list[Vec3], clear_m: float) -> bool:
    """Whether the straight way from ``start`` to ``end`` stays ``clear_m`` out of every
    descending column (checked every :data:`PATH_STEP_M`)."""
    n = max(1, math.ceil(math.dist(start, end) / PATH_STEP_M))
    for k in range(n + 1):
        f = k / n
        p = tuple(a + (b - a) * f for a, b in zip(start, end, strict=True))
        if not clear_of_columns((p[0], p[1], p[2]), columns, clear_m):
            return False
    return True


def climb_target(pos: Vec3, target: Vec3, others: Sequence[Vec3], clear_m: float,
                 level_first: Sequence[Vec3] = (), floor_m: float = math.nan) -> Vec3:
    """``target`` (straight above ``pos``), or lower: :data:`CLIMB_KEEP_M` under the lowest
    other drone above ``pos`` closer than ``clear_m`` sideways (module docstring), and under
    one of ``level_first`` level with it (a climb that stopped under a drone overshoots to
    its height; passing it there brings the two as close as they are sideways, which a drone
    drifting in the wind had made 0.69 m; which of the two goes first: :meth:`Transit.fly`).
    Never below ``floor_m``, the height its climb began at (NED down; none: never below
    ``pos``): a climb that overshot under a drone backs off to its distance, but a climb is
    never walked down past its start (under drones packed closer than that, each keeping its
    distance under the one above walked the lowest to the ground)."""
    down = target[2]
    for o in others:
        if (sideways_m(o, pos) < clear_m
                and target[2] - CLIMB_KEEP_M < o[2] < pos[2] - LEVEL_M):  # above, under my layer
            down = max(down, o[2] + CLIMB_KEEP_M)
    for o in level_first:
        if sideways_m(o, pos) < clear_m and abs(o[2] - pos[2]) <= LEVEL_M:
            down = max(down, o[2] + CLIMB_KEEP_M)
    lowest = max(pos[2], floor_m) if math.isfinite(floor_m) else pos[2]
    return (target[0], target[1], min(down, lowest))  # (NED: down is positive)
