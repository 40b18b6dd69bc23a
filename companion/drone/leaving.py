"""Leaving: keep drones apart when the whole swarm lands at once.

Each drone first climbs straight up to its own transit layer, crosses at that height to above
its take-off spot, and only then lands. Layers are :data:`LAYER_GAP_M` apart, starting
:data:`LAYER_GAP_M` above the curve's top and ending :data:`CEILING_MARGIN_M` below the
geofence ceiling, and are handed out by the drones' heights when they leave (the highest drone
gets the highest layer, ties broken by id), so climbs never pass each other; drones share a
layer only when the ceiling leaves fewer layers than drones. The separation guard covers what
layering cannot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.core.control import Gains, Limits, goto_step
from companion.core.ops import SCALAR
from companion.link.autopilot import Vec3

LAYER_GAP_M = 1.25  # a quarter above the 1 m separation: a climb settles into its layer
#: Heights closer than this count as the same when layers are handed out (ties go by id).
SAME_HEIGHT_M = 0.3
CEILING_MARGIN_M = 1.0
#: A leg is done within this distance of its end, slower than :data:`ARRIVED_SPEED_M_S`.
LEAVE_TOLERANCE_M = 0.4
ARRIVED_SPEED_M_S = 0.3
#: Leaving gives up (and lands where it is) after this long.
LEAVE_TIMEOUT_S = 60.0


def transit_altitude_m(pos_ned_m: Vec3, drone_id: int, others: list[tuple[int, Vec3]],
                       curve_top_m: float, ceiling_m: float) -> float:
    """My layer's altitude: by my height's rank among the airborne drones (ties by id)."""
    base = curve_top_m + LAYER_GAP_M
    layers = max(1, int((ceiling_m - CEILING_MARGIN_M - base) // LAYER_GAP_M) + 1)
    rank = sum(1 for i, p in others if math.isfinite(p[2]) and _below(p[2], i, pos_ned_m[2],
                                                                    drone_id))
    return base + LAYER_GAP_M * (rank % layers)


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

    def step(self, pos: Vec3, vel: Vec3, home: Vec3 | None, layer_alt_m: float, gains: Gains,
             limits: Limits, push: Vec3) -> tuple[Vec3, Vec3, Vec3, bool]:
        """``(target, vel_cmd, acc_cmd, done)`` for this tick; ``done`` once above home."""
        if not self.legs:
            home = home or pos
            down = -layer_alt_m
            self.legs = [(pos[0], pos[1], down), (home[0], home[1], down)]
        target = self.legs[0]
        vcmd, acmd, _ = goto_step(pos, vel, target, gains, limits, SCALAR, push)
        arrived = (math.dist(pos, target) < LEAVE_TOLERANCE_M
                   and math.hypot(*vel) < ARRIVED_SPEED_M_S)
        if arrived and len(self.legs) > 1:
            self.legs.pop(0)
            arrived = False
        return target, vcmd, acmd, arrived
