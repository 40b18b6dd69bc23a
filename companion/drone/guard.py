"""The separation guard: a last line of defence, not collision avoidance.

Any airborne drone closer than ``safety.separation_guard_m`` adds a velocity away from it
(:func:`companion.law.control.separation_push`), growing to ``safety.avoid_speed_m_s`` at
contact; the push is added after the speed limit so the limit cannot squash it. Joining drones
cross the swarm on paths nobody planned, so they keep :data:`JOIN_GUARD_FACTOR` times the
distance, and a drone whose announced position accuracy is past the positioning rule its
uncertainty more (accuracy.py). Beside the push, the guard caps the formation law's approach
(:func:`approach_caps`, applied in :func:`companion.law.control.velocity_loop`): never towards
a drone inside the guard, and while joining by the law at no more than ``k_x/k_v`` times the
distance left to the guard's edge, so the law's pull cannot outweigh the push. A drone whose
position is not sure (last heard more than :data:`UNSURE_AFTER_S` ago, or an obstacle: lost in
the air where it was heard last) is approached so in every state, and only to the joining
guard's edge: it may have stopped where the law still pictures it flying on, or flown on. A
joining drone is approached in every state as the joining approach each other: it is crossing
to its slot off the curve, where the formation flying on along it would meet it. Odd ids part
upwards from a drone at the very same spot, even ids downwards.

A drone that may be descending — in failsafe (PX4 lands it where it is), landing, or lost in
the air (its offboard-loss action may land it) — threatens the whole column below it, not just
its point: :func:`column_yield_m` moves a drone whose reference lies under such a column (or
less than the clearance above its top) sideways until it is clear by ``clear_m``, as a shift of
its reference (the velocity loop's ``k_x/k_v`` times the shift, added like the push), so the
formation holding below a failing drone steps aside before it comes down (a failsafe landing
above a drone holding at the dumbbell's crossing). A
leaving drone climbs straight up to its transit layer: its **climb** threatens the column above
it (and less than the clearance below its bottom), never what lies below it (a drone crossing
at its layer is above the whole formation, including a drone that has not yet heard the land
under loss).

The total push is capped at ``safety.avoid_speed_m_s`` however many drones are near (one real
neighbour at contact already gets the full push), so the commanded speed never exceeds
``limits.speed_max_m_s + safety.avoid_speed_m_s``: a flood of fake neighbours cannot throw the
drone away (it was 12.4 m/s from 20 forged entries before the cap).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from companion.law.control import separation_push
from companion.link.autopilot.protocol import Vec3

#: Guard distance while joining, as a multiple of ``safety.separation_guard_m``.
JOIN_GUARD_FACTOR = 1.5
#: Approach caps reach out to where they would allow this much (m/s): past it, the law's own
#: speed limits bind first.
APPROACH_REACH_M_S = 3.0
#: While joining, the law's approach is capped from no farther than this share of the
#: formation's own closest spacing.
SPACING_SHARE = 0.9
#: A drone last heard longer ago than this (s; two roster periods, ten of the state's default
#: ones) is not where it was heard for sure: the law is capped near it as near an obstacle.
UNSURE_AFTER_S = 1.0
NO_PUSH: Vec3 = (0.0, 0.0, 0.0)
#: Sideways clearance from a descending drone's column, as a multiple of
#: ``safety.min_separation_m`` (PX4's land holds its horizontal position only roughly).
COLUMN_CLEAR_FACTOR = 1.5
#: The sides a drone may step aside to, in eighths of a half turn from straight away from the
#: column (straight first: it wins ties).
ASIDE_TURNS = (0, 1, -1, 2, -2, 3, -3, 4, -4)
#: The spot stepped aside to is kept while it is this much of the clearance from every
#: column (a column drifting as it comes down does not swap the side).
ASIDE_KEEP = 0.8


@dataclass
class SeparationGuard:
    """The guard of drone ``drone_id``; remembers whether it was active (to note onsets)."""

    drone_id: int
    guard_m: float
    avoid_speed_m_s: float
    nearest_m: float = math.inf
    active: bool = False
    activations: int = 0  # onsets, reported at exit (a deconflicted join needs none)
    #: While joining by the law, the law closes on a drone outside the guard at no more than
    #: this (1/s) times the distance left to the guard (its position loop's gain, ``k_x/k_v``:
    #: it comes to the guard's edge without overshooting into it); 0: no cap outside it.
    approach_1_s: float = 0.0
    #: This tick's caps on the law's approach: ``(unit vector towards a drone, the fastest
    #: the law may close on it, m/s)`` (:func:`companion.law.control.velocity_loop`).
    approach: list[tuple[Vec3, float]] = field(default_factory=list)

    def push(self, pos_ned_m: Vec3, others_ned_m: list[Vec3], joining: bool,
             extra_m: Mapping[Vec3, float] | None = None, spacing_m: float = math.inf,
             unsure: Sequence[Vec3] = (), joiners: Sequence[Vec3] = ()
             ) -> tuple[Vec3, str | None]:
        """The push for this tick, and a note when the guard has just become active.
        ``extra_m``: the guard's extra distance from the others at those positions (a drone
        whose position is uncertain: accuracy.py). ``spacing_m``: how close the formation
        itself brings two drones; joining, the law's approach is capped from
        :data:`SPACING_SHARE` of it if that is inside the guard (a formation packed tighter
        than the guard is the config's design, which preflight names; capped at the guard, its
        drones could never reach their points). ``unsure``: those of ``others_ned_m`` not
        where they are for sure; ``joiners``: those joining (the module docstring)."""
        guard = self.guard_m * (JOIN_GUARD_FACTOR if joining else 1.0)
        extra = extra_m or {}
        plain = [o for o in others_ned_m if o not in extra]
        groups = [(plain, guard)] + [([o], guard + extra[o]) for o in others_ned_m if o in extra]
        total, self.nearest_m = NO_PUSH, math.inf
        self.approach = self._caps(pos_ned_m, groups, guard, joining, spacing_m, unsure, joiners)
        for group, distance_m in groups:
            p, nearest = separation_push(pos_ned_m, group, distance_m, self.avoid_speed_m_s,
                                         tie_up=self.drone_id % 2 == 1)
            total = (total[0] + p[0], total[1] + p[1], total[2] + p[2])
            self.nearest_m = min(self.nearest_m, nearest)
        push = cap_norm(total, self.avoid_speed_m_s)
        was, self.active = self.active, push != NO_PUSH
        self.activations += self.active and not was
        note = (f"separation guard: another drone {self.nearest_m:.2f} m away"
                if self.active and not was else None)
        return push, note

    def _caps(self, pos_ned_m: Vec3, groups: list[tuple[list[Vec3], float]], guard_m: float,
              joining: bool, spacing_m: float, unsure: Sequence[Vec3],
              joiners: Sequence[Vec3]) -> list[tuple[Vec3, float]]:
        """The approach caps of :meth:`push`: from the joining edge towards every drone while
        joining and towards a joining one always, from the joining guard's towards an unsure
        one, from the guard's (inside it only) otherwise; each group's extra distance on top."""
        wide = self.guard_m * JOIN_GUARD_FACTOR
        crossing = min(wide, SPACING_SHARE * spacing_m)
        caps = []
        for group, distance_m in groups:
            for o in group:
                edge, k = ((wide, self.approach_1_s) if o in unsure else
                           (crossing, self.approach_1_s) if joining or o in joiners else
                           (guard_m, 0.0))
                caps += approach_caps(pos_ned_m, [o], distance_m - guard_m + edge, k)
        return caps


def approach_caps(pos_ned_m: Vec3, others_ned_m: list[Vec3], guard_m: float,
                  approach_1_s: float, reach_m_s: float = APPROACH_REACH_M_S
                  ) -> list[tuple[Vec3, float]]:
    """``(unit vector towards it, fastest approach, m/s)`` for each of ``others_ned_m`` that
    is inside ``guard_m`` (0: no approach at all) or, with ``approach_1_s``, close enough to
    the guard that ``approach_1_s`` times the distance left to it is under ``reach_m_s``
    (none for one at the very same spot, or unknown)."""
    out = []
    reach_m = guard_m + (reach_m_s / approach_1_s if approach_1_s > 0.0 else 0.0)
    for o in others_ned_m:
        d = math.dist(pos_ned_m, o)
        if 1e-3 < d < reach_m:
            u = ((o[0] - pos_ned_m[0]) / d, (o[1] - pos_ned_m[1]) / d, (o[2] - pos_ned_m[2]) / d)
            out.append((u, max(0.0, approach_1_s * (d - guard_m))))
    return out


def column_yield_m(ref_ned_m: Vec3, columns_ned_m: Sequence[Vec3], clear_m: float,
                   others_ned_m: list[Vec3], tie_north: bool,
                   climbs_ned_m: Sequence[Vec3] = ()) -> Vec3:
    """The horizontal shift of a reference at ``ref_ned_m`` that takes it ``clear_m`` away from
    the path to the ground of every drone in ``columns_ned_m`` that is above it or less than
    ``clear_m`` below it (NED: larger down is lower), and from the path up of every drone in
    ``climbs_ned_m`` that is below it or less than ``clear_m`` above it. Of the spots
    ``clear_m`` from the column on the side away from it, the one farthest from
    ``others_ned_m`` (the formation, holding) is taken, the straight one first on a tie;
    directly under it the side is north (``tie_north``) or south."""
    sn = se = 0.0
    for c, dn, de, h in _in_the_way(ref_ned_m, columns_ned_m, clear_m, climbs_ned_m):
        away = math.atan2(de, dn) if h >= 1e-2 else (0.0 if tie_north else math.pi)
        best_n, best_e, best_room = 0.0, 0.0, -math.inf
        for k in ASIDE_TURNS:
            a = away + k * math.pi / 8.0
            n, e = c[0] + clear_m * math.cos(a), c[1] + clear_m * math.sin(a)
            room = min((math.dist((n, e, ref_ned_m[2]), o) for o in others_ned_m
                        if math.isfinite(o[0] + o[1] + o[2])), default=math.inf)
            if room > best_room + 1e-6:
                best_n, best_e, best_room = n, e, room
        sn, se = sn + best_n - ref_ned_m[0], se + best_e - ref_ned_m[1]
    return cap_norm((sn, se, 0.0), 2.0 * clear_m)  # several columns: bounded all the same


def clear_of_columns(point_ned_m: Vec3, columns_ned_m: Sequence[Vec3], clear_m: float,
                     climbs_ned_m: Sequence[Vec3] = ()) -> bool:
    """Whether ``point_ned_m`` is out of the way of every column and climb (within
    ``clear_m``)."""
    return not any(_in_the_way(point_ned_m, columns_ned_m, clear_m, climbs_ned_m))


def _in_the_way(point_ned_m: Vec3, columns_ned_m: Sequence[Vec3], clear_m: float,
                climbs_ned_m: Sequence[Vec3] = ()) -> list[tuple[Vec3, float, float, float]]:
    """The columns ``point_ned_m`` is in the way of: ``(column, Δn, Δe, horizontal distance)``
    for each descending one above it or less than ``clear_m`` below it, each climbing one below
    it or less than ``clear_m`` above it, closer than ``clear_m`` sideways (NED: larger down is
    lower; a NaN position is in nobody's way)."""
    out = []
    z = point_ned_m[2]
    spans = [(c, c[2] - clear_m, math.inf) for c in columns_ned_m]  # from its top down
    spans += [(c, -math.inf, c[2] + clear_m) for c in climbs_ned_m]  # from its bottom up
    for c, top, bottom in spans:
        if not top < z < bottom:  # out of its vertical span (or unknown)
            continue
        dn, de = point_ned_m[0] - c[0], point_ned_m[1] - c[1]
        h = math.hypot(dn, de)
        if h < clear_m:
            out.append((c, dn, de, h))
    return out


def sideways_m(a: Vec3, b: Vec3) -> float:
    """How far apart ``a`` and ``b`` are horizontally (North, East), m."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


def cap_norm(v: Vec3, limit: float) -> Vec3:
    """``v`` scaled down to length ``limit`` if it is longer."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n <= limit:
        return v
    k = limit / n
    return (v[0] * k, v[1] * k, v[2] * k)
