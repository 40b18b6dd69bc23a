"""The separation guard: a last line of defence, not collision avoidance.

Any airborne drone closer than ``safety.separation_guard_m`` adds a velocity away from it
(:func:`companion.core.control.separation_push`), growing to ``safety.avoid_speed_m_s`` at
contact; the push is added after the speed limit so the limit cannot squash it. Joining drones
cross the swarm on paths nobody planned, so they keep :data:`JOIN_GUARD_FACTOR` times the
distance. Odd ids part upwards from a drone at the very same spot, even ids downwards.

The total push is capped at ``safety.avoid_speed_m_s`` however many drones are near (one real
neighbour at contact already gets the full push), so the commanded speed never exceeds
``limits.speed_max_m_s + safety.avoid_speed_m_s``: a flood of fake neighbours cannot throw the
drone away (it was 12.4 m/s from 20 forged entries before the cap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.core.control import separation_push
from companion.link.autopilot import Vec3

#: Guard distance while joining, as a multiple of ``safety.separation_guard_m``.
JOIN_GUARD_FACTOR = 1.5
NO_PUSH: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class SeparationGuard:
    """The guard of drone ``drone_id``; remembers whether it was active (to note onsets)."""

    drone_id: int
    guard_m: float
    avoid_speed_m_s: float
    nearest_m: float = math.inf
    active: bool = False

    def push(self, pos_ned_m: Vec3, others_ned_m: list[Vec3], joining: bool
             ) -> tuple[Vec3, str | None]:
        """The push for this tick, and a note when the guard has just become active."""
        guard = self.guard_m * (JOIN_GUARD_FACTOR if joining else 1.0)
        push, self.nearest_m = separation_push(pos_ned_m, others_ned_m, guard,
                                               self.avoid_speed_m_s,
                                               tie_up=self.drone_id % 2 == 1)
        push = cap_norm(push, self.avoid_speed_m_s)
        was, self.active = self.active, push != NO_PUSH
        note = (f"separation guard: another drone {self.nearest_m:.2f} m away"
                if self.active and not was else None)
        return push, note


def cap_norm(v: Vec3, limit: float) -> Vec3:
    """``v`` scaled down to length ``limit`` if it is longer."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n <= limit:
        return v
    k = limit / n
    return (v[0] * k, v[1] * k, v[2] * k)
