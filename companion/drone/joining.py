"""Joining from the ground, deconflicted: nobody's path crosses anybody else's.

With ``swarm.drones`` known, every drone knows every drone's **slot** (the k-th of the sorted
ids takes phase ``2πk/N`` on the curve, its *entry point*) and **layer** (its own altitude
above the curve's top, :data:`~companion.drone.leaving.LAYER_GAP_M` apart, the lowest entry
point getting the lowest layer). A drone that takes off with the others flies three legs:

1. **climb** straight up from its take-off spot to its layer (the take-off spots are apart);
2. once every other joining drone is at its layer too, **cross** at its layer to above its
   entry point (the layers are apart: no two crossings meet);
3. once every other one is above its entry point too, **descend** straight onto it. Two entry
   points above one another have their layers in the same order, so the lower drone always
   stays below the upper one; and where two entry points share a column (closer sideways than
   the core's column clearance, :data:`COLUMN_NEAR_M` by default), the upper drone waits
   until the lower one is down on its entry point, so it never comes down past the lower one
   still waiting at its layer (one that heard the others late, under loss). Nor past a drone
   out of the ring in the air (held in PX4 Hold, overloaded or by the operator; leaving;
   landing) in its column, between its layer and its entry point, nor before the lower one of
   its column held anywhere: it waits for that one, however long — the others are not waited
   for once out of the join, and a drone came down 0.74 m beside one held on its way down,
   0.69 m past one leaving from there up to its transit layer, and onto the slot the lower
   one's descent was still to pass, 0.67 m (the fakes). Then the formation law takes over (the
   slots are evenly spaced: there is nothing left to converge).

While anyone is still on these legs (taking off, or joining above the curve), drones already
on the curve hold (φ̇ = 0), so the slots stay where the others are heading. Each wait ends
after :data:`BARRIER_TIMEOUT_S` (a drone that never took off): then the drone flies on, with
the separation guard. A drone that joins a formation already flying, or a swarm without
``swarm.drones``, joins by the formation law alone (as the paper's drones do).

The others' progress is read from their positions (the roster carries no leg): a drone is at
its layer when within :data:`AT_M` of its layer's height (or below it, over its entry point)
and over its entry point when within :data:`AT_M` of it horizontally. Once seen so (at any
leg of this drone's join), it counts as having done that leg (a drone at its layer stays at
that height until it descends; one over its entry point stays there until it comes down onto
it): in gusts a held drone wanders more than :data:`AT_M` about its point, and ten of them
were never all within it at one instant (each wait ran out its 30 s, the join took more than
150 s; SITL truth, the airframe in 5 m/s); so does one seen down on its entry point (within
:data:`AT_M`), for the drone above it in its column. For the same reason a drone counts as still
coming onto its slot while it is within :data:`DESCENT_NEAR_M` of its entry point sideways and
not below it — down at the curve's height too, until it is in formation: the formation held
for a drone only while it was over its entry point within :data:`AT_M` and above it, and flew
on while a gust held it 0.5-0.7 m off, still on its last leg or settling on its slot: a
neighbour came within 0.45-0.58 m of it (two flights).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from companion.drone.guard import COLUMN_CLEAR_FACTOR, sideways_m
from companion.drone.leaving import ARRIVED_SPEED_M_S, CEILING_MARGIN_M
from companion.flight.machine import AIRBORNE, IN_RING, State
from companion.law.control import Controller, Gains, Limits, goto_step
from companion.law.curves import Curve
from companion.law.frame import CurveFrame
from companion.law.ops import SCALAR
from companion.link.autopilot.protocol import Vec3

#: Layers this far apart: past the joining guard's reach (1.5 × ``safety.separation_guard_m``
#: = 1.2 m by default), so crossings one above the other never wake it.
JOIN_LAYER_GAP_M = 1.5
#: Near enough to a layer's height or above an entry point, for the others' progress.
AT_M = 0.4
#: Entry points closer than this sideways share a column, the lower drone descending first:
#: the core's column clearance (:data:`~companion.drone.guard.COLUMN_CLEAR_FACTOR` ×
#: ``safety.min_separation_m``), this with the default 1 m.
COLUMN_NEAR_M = COLUMN_CLEAR_FACTOR * 1.0
#: A joining drone this close sideways to its entry point, and not below it, is still coming
#: onto its slot (the formation holds): a drone held in 5 m/s of gusts wanders 0.5-0.7 m.
DESCENT_NEAR_M = 0.8
#: A wait for the others ends after this long (one never took off): fly on with the guard.
BARRIER_TIMEOUT_S = 30.0
#: The legs, as the notes name them.
LEGS = ("climb to its layer", "cross to above its slot", "descend onto its slot")
#: A drone in PX4 Hold this close to the curve holds a formation that was flying; one farther off
#: stopped on its way there (overloaded, or held, during its own join legs).
ON_CURVE_M = 1.0
_WAITING = frozenset(int(s) for s in (State.READY, State.ARMING, State.TAKING_OFF))
_JOINING, _FORMATION, _HOLDING = int(State.JOINING), int(State.FORMATION), int(State.HOLDING)
_OUT_OF_RING = frozenset(int(s) for s in AIRBORNE - IN_RING)


@dataclass(frozen=True)
class Slot:
    entry_ned_m: Vec3
    layer_down_m: float  # NED down of its layer (negative: above the origin)


def layers_top_m(n: int, curve_top_m: float) -> float:
    """How high (m up) the highest of ``n`` join layers flies."""
    return curve_top_m + JOIN_LAYER_GAP_M * n


def layers_fit(n: int, curve_top_m: float, ceiling_m: float) -> bool:
    """Whether ``n`` drones' join layers fit under ``ceiling_m`` (less its margin)."""
    return n >= 2 and layers_top_m(n, curve_top_m) <= ceiling_m - CEILING_MARGIN_M


def join_slots(drones: tuple[int, ...], curve: Curve, frame: CurveFrame, curve_top_m: float,
               ceiling_m: float) -> dict[int, Slot] | None:
    """Every drone's slot and layer (module docstring); None when the layers do not fit under
    ``ceiling_m`` or there are fewer than two drones."""
    ids = sorted(drones)
    n = len(ids)
    if not layers_fit(n, curve_top_m, ceiling_m):
        return None
    entries = {i: frame.to_ned(*curve.point(2.0 * math.pi * k / n))
               for k, i in enumerate(ids)}
    by_height = sorted(ids, key=lambda i: (-entries[i][2], i))  # lowest entry first
    return {i: Slot(entries[i], -(curve_top_m + JOIN_LAYER_GAP_M * (1 + rank)))
            for rank, i in enumerate(by_height)}


def formation_flying(ctl: Controller, others: Mapping[int, tuple[int, Vec3]]) -> int | None:
    """A drone of a formation already flying (in formation, or held in PX4 Hold on the curve),
    which a drone joining now joins by the formation law instead of the legs; ``others``:
    id → (flight state, position). A drone held off the curve does not count: with 30 drones
    on two cores, overloaded drones held during the join, and the drones that took off after
    them joined by the formation law, two of them onto one point (0.14 m, SITL truth)."""
    for i, (state, pos) in sorted(others.items()):
        if in_formation(ctl, state, pos):
            return i
    return None


def in_formation(ctl: Controller, state: int, pos: Vec3) -> bool:
    """A drone of a formation: in formation, or held in PX4 Hold on the curve."""
    return state == _FORMATION or (state == _HOLDING and on_curve(ctl, pos))


def at_slots(ctl: Controller, slots: Mapping[int, Slot],
             others: Mapping[int, tuple[int, Vec3]]) -> bool:
    """Every drone of a formation (:func:`in_formation`) within :data:`DESCENT_NEAR_M` of its
    own slot's entry point: the formation has not moved on from the slots."""
    return not any(in_formation(ctl, state, pos)
                   and (i not in slots or math.dist(pos, slots[i].entry_ned_m) > DESCENT_NEAR_M)
                   for i, (state, pos) in others.items())


def on_curve(ctl: Controller, pos: Vec3) -> bool:
    """Within :data:`ON_CURVE_M` of the curve's point at the position's own phase."""
    jx, jy, jz, _ = ctl.curve.jets(ctl.phase(*pos, xp=SCALAR), SCALAR)
    return math.dist(pos, ctl.frame.to_ned(jx[0], jy[0], jz[0])) <= ON_CURVE_M


def at_layer(slot: Slot, pos: Vec3) -> bool:
    """At its layer, or past it (below it, over its entry point: descending)."""
    return abs(pos[2] - slot.layer_down_m) <= AT_M or (over_entry(slot, pos)
                                                       and pos[2] > slot.layer_down_m)


def over_entry(slot: Slot, pos: Vec3) -> bool:
    return sideways_m(pos, slot.entry_ned_m) <= AT_M


def in_layers(slots: Mapping[int, Slot], curve_top_m: float,
              others: Mapping[int, tuple[int, Vec3]]) -> int | None:
    """A drone that is still on its join legs (taking off, joining above the curve's top, or
    still coming onto its slot through the altitudes the formation flies at — measured, a
    formation flying on came 0.69 m from a drone still descending, 0.45 m from one a gust
    held beside its slot), which drones on the curve hold for; ``others``: id → (flight
    state, position)."""
    for i, (state, pos) in sorted(others.items()):
        if i in slots and (state == int(State.TAKING_OFF) or (
                state == _JOINING and held_for(slots[i], curve_top_m, pos))):
            return i
    return None


def held_for(slot: Slot, curve_top_m: float, pos: Vec3) -> bool:
    """Whether the formation holds for a drone joining at ``pos`` towards ``slot``: above the
    curve's top (on its layer legs) or coming onto its slot (:func:`descending_onto`)."""
    return -pos[2] > curve_top_m + AT_M or descending_onto(slot, pos)


def descending_onto(slot: Slot, pos: Vec3) -> bool:
    """Within :data:`DESCENT_NEAR_M` of its entry point sideways and not more than
    :data:`AT_M` below it (coming down onto it, or there and not yet in formation)."""
    e = slot.entry_ned_m
    return sideways_m(pos, e) <= DESCENT_NEAR_M and pos[2] < e[2] + AT_M


@dataclass
class JoinPlan:
    """One drone's legs (module docstring); ``step`` until ``entered``."""

    drone_id: int
    slots: dict[int, Slot]
    started_s: float
    leg: int = 0  # an index of LEGS; 3: on the curve
    waited_from_s: float | None = None
    climb_to: Vec3 | None = None  # straight above where the climb began
    #: entry points closer than this sideways share a column (:data:`COLUMN_NEAR_M`)
    column_m: float = COLUMN_NEAR_M
    #: the others seen at their layers, over their entry points and down on them (module
    #: docstring)
    layered: set[int] = field(default_factory=set)
    crossed: set[int] = field(default_factory=set)
    down: set[int] = field(default_factory=set)
    in_way: int | None = None  # the drone in the way of its descent, waited for
    notes: list[str] = field(default_factory=list)

    @property
    def entered(self) -> bool:
        return self.leg >= 3

    def begin(self, resumed: bool = False) -> None:
        if resumed:  # its waits count from now: the hold was not theirs
            self.waited_from_s = None
            self.notes.append(f"join: resumed: {LEGS[self.leg]}")
        else:
            self.notes.append(f"join: {LEGS[0]} (deconflicted, swarm.drones known)")

    def step(self, now_s: float, pos: Vec3, vel: Vec3, others: Mapping[int, tuple[int, Vec3]],
             gains: Gains, limits: Limits, push: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        """``(target, vel_cmd, acc_cmd)`` for this tick; ``others``: id → (state, position)."""
        slot = self.slots[self.drone_id]
        e = slot.entry_ned_m
        if self.climb_to is None:
            self.climb_to = (pos[0], pos[1], slot.layer_down_m)
        target = (self.climb_to, (e[0], e[1], slot.layer_down_m), e)[self.leg]
        vcmd, acmd, _ = goto_step(pos, vel, target, gains, limits, SCALAR, push)
        self._seen(others)
        arrived = (math.dist(pos, target) < AT_M and math.hypot(*vel) < ARRIVED_SPEED_M_S)
        if arrived and self._others_ready(now_s, others):
            self.leg += 1
            self.waited_from_s = None
            self.notes.append(f"join: {LEGS[self.leg]}" if self.leg < len(LEGS)
                              else "join: at its slot; the formation law takes over")
        return target, vcmd, acmd

    def _others_ready(self, now_s: float, others: Mapping[int, tuple[int, Vec3]]) -> bool:
        if self.leg == 2:
            return True  # descended: nothing to wait for
        in_way = self._in_the_way(others) if self.leg == 1 else None
        if in_way != self.in_way and in_way is not None:
            self.notes.append(f"join: drone {in_way} ({State(others[in_way][0]).label}) is in "
                              "the way of its descent: waiting for it")
        self.in_way = in_way
        if in_way is not None:
            return False
        late = [i for i, (state, pos) in sorted(others.items())
                if i in self.slots and i != self.drone_id and not self._ready(i, state, pos)]
        if not late:
            return True
        if self.waited_from_s is None:
            self.waited_from_s = now_s
            self.notes.append(f"join: waiting for drone {late[0]} before the next leg")
        if now_s - self.waited_from_s > BARRIER_TIMEOUT_S:
            self.notes.append(f"join: drone {late[0]} not ready after {BARRIER_TIMEOUT_S:g} s: "
                              "flying on (the separation guard watches)")
            return True
        return False

    def _ready(self, i: int, state: int, pos: Vec3) -> bool:
        """Drone ``i`` has done the leg this drone has just done (or is not joining)."""
        if state == _FORMATION:
            return True
        if state in _WAITING:
            return False
        if state != _JOINING:
            return True  # not joining (on the ground, leaving, …): not waited for
        slot = self.slots[i]
        if self.leg == 0:
            return i in self.layered or at_layer(slot, pos)
        if self._under(i):  # below in this drone's column: down on its entry point first
            return i in self.down
        return i in self.crossed or over_entry(slot, pos)

    def _in_the_way(self, others: Mapping[int, tuple[int, Vec3]]) -> int | None:
        """A drone out of the ring in the air (held, leaving, landing, …) in the way of this
        drone's descent: within ``column_m`` of its entry point sideways, below its layer and
        above a column's clearance under its entry point; or the drone below in its column
        (:meth:`_under`) held and not yet down, whose own descent is still to come through this
        one's entry point."""
        slot = self.slots[self.drone_id]
        e = slot.entry_ned_m
        for i, (state, pos) in sorted(others.items()):
            if state in _OUT_OF_RING and (
                    (sideways_m(pos, e) < self.column_m
                     and slot.layer_down_m < pos[2] < e[2] + self.column_m)
                    or (state == _HOLDING and i in self.slots and self._under(i)
                        and i not in self.down)):
                return i
        return None

    def _under(self, i: int) -> bool:
        """Drone ``i``'s layer is below this drone's and its entry point within
        ``column_m`` of this one's sideways."""
        mine, theirs = self.slots[self.drone_id], self.slots[i]
        return (theirs.layer_down_m > mine.layer_down_m
                and sideways_m(theirs.entry_ned_m, mine.entry_ned_m) < self.column_m)

    def _seen(self, others: Mapping[int, tuple[int, Vec3]]) -> None:
        """Note the joining others at their layers, over their entry points and down on them."""
        for i, (state, pos) in others.items():
            if i in self.slots and state == _JOINING:
                if at_layer(self.slots[i], pos):
                    self.layered.add(i)
                if over_entry(self.slots[i], pos):
                    self.crossed.add(i)
                if math.dist(pos, self.slots[i].entry_ned_m) <= AT_M:
                    self.down.add(i)


class JoinLegs:
    """Whether drone ``drone_id``'s join flies the deconflicted legs (``plan``): decided on its
    first tick — with slots, and no formation flying already — and kept until the join ends.

    A join that a hold stopped on its legs (overloaded, the operator's hold) and a ``start``
    resumed flies on from the leg it was on, not from the first: the others do not wait for a
    held drone, so a drone above it in its column has come down meanwhile, and climbing back to
    its layer took it up into that one (0.67 m, SITL truth; 0.69 m on the fakes). It resumes
    them though others are in formation by then, as long as the formation is still at its
    slots (:func:`at_slots`): joined by the formation law instead, from a column where the
    curve's two branches cross, it took the upper branch's point, the slot of the drone coming
    down onto it (0.53 m, the fakes). Only where the formation holds for it (:func:`held_for`):
    one held on its climb, below the curve's top, joins afresh — with the formation flying, by
    the formation law, as any late drone does: the formation would fly on while it climbed
    back, and its slot became another's place (0.57 m, the fakes)."""

    def __init__(self, drone_id: int, slots: dict[int, Slot] | None, curve_top_m: float,
                 column_m: float = COLUMN_NEAR_M) -> None:
        self.id, self.slots, self.column_m = drone_id, slots, column_m
        self.curve_top_m = curve_top_m
        self.plan: JoinPlan | None = None
        self.decided = False  # whether this join is deconflicted was decided

    def reset(self) -> None:
        """A new join: decided again on its first tick (legs not finished are resumed then)."""
        self.decided = False

    def flying(self, ctl: Controller, now_s: float, others: Mapping[int, tuple[int, Vec3]],
               pos: Vec3) -> bool:
        """Whether this join, of a drone at ``pos``, flies the legs now (decided on the first
        call), until entered; ``others``: id → (state, position)."""
        if not self.decided:
            self.decided = True
            plan = self.plan  # stopped on its legs by a hold: resumed where the others wait
            if (plan is not None and not plan.entered and at_slots(ctl, plan.slots, others)
                    and held_for(plan.slots[self.id], self.curve_top_m, pos)):
                plan.begin(resumed=True)
            elif self.slots is not None and formation_flying(ctl, others) is None:
                self.plan = JoinPlan(self.id, self.slots, now_s, column_m=self.column_m)
                self.plan.begin()
            else:
                self.plan = None
        return self.plan is not None and not self.plan.entered
