"""Holding in the air with a landing to come: every land the drone took ends on the ground.

A drone that took a land (the operator's, a signal's, a stop, the formation's own) and is held
in PX4 Hold — offboard refused on the way out of a hold, or its leave cut off from the swarm
for ``safety.orphan_timeout_s`` (leaving.py's blind leave) — keeps wanting to land:

- hearing the swarm, it **resumes leaving** by the transit layers (offboard again), at most
  :data:`MAX_RESUMES` times, :data:`RESUME_EVERY_S` apart;
- when it cannot fly its way down (offboard refused that often), or it starts to leave — the
  operator's land, the swarm's own — while it hears none of the drones in the air (they cannot
  see it climb or cross, and it cannot see theirs; they picture it where they heard it last,
  its column down included), it **lands where it is once nothing is below it**
  (:func:`nothing_below`): no other drone's known or possible position — flying, landed or
  pictured — within the column clearance underneath; with one below, it steps aside first
  (:func:`aside_spot`, offboard), and holds only where no spot is clear. It says why.

A drone whose position accuracy degrades past the positioning rule (accuracy.py) holds with a
land to come (:meth:`AirHold.hold_then_leave`): it leaves by the layers once it has held
:data:`RESUME_EVERY_S`. An operator's ``hold`` ends the wish: the drone holds until told
otherwise. Why a drone holds in the air (:class:`HoldWhy`) goes out in its state
(``AgentState.hold_why``); ``status`` shows it with how long.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum

from companion.drone.guard import sideways_m
from companion.flight.machine import Input, State
from companion.link.autopilot.protocol import Vec3
from companion.link.swarm.store import LinkSnapshot, Received

#: A refused offboard resume is tried again after this long, ...
RESUME_EVERY_S = 3.0
#: ... this many times; then the drone cannot fly its way down (it lands where it is once
#: nothing is below it).
MAX_RESUMES = 3


class HoldWhy(IntEnum):
    """Why a drone holds in the air (PX4 Hold), as its state carries it (0: it does not)."""

    NONE = 0
    OPERATOR = 1  # the operator's hold (start resumes, land leaves)
    OVERLOAD = 2  # its own loop overran (overload.py)
    BLIND = 3  # leaving, it heard none of the drones in the air for orphan_timeout_s
    CANNOT_FLY = 4  # offboard refused on its way down
    BELOW = 5  # landing where it is, it waits for the column below to clear
    ACCURACY = 6  # its position accuracy degraded past the positioning rule (accuracy.py)

    @property
    def text(self) -> str:
        return _TEXT[self]


_TEXT = {
    HoldWhy.NONE: "", HoldWhy.OPERATOR: "operator's hold", HoldWhy.OVERLOAD: "loop overloaded",
    HoldWhy.BLIND: "hears none of the drones in the air",
    HoldWhy.CANNOT_FLY: "offboard refused: cannot fly its way down",
    HoldWhy.BELOW: "a drone may be below: waiting to land",
    HoldWhy.ACCURACY: "position accuracy degraded: leaving to land",
}


#: A drone that must land where it is but has one below it steps this share of the clearance
#: beyond it first (the landed one below it was still there when the swarm came back: it
#: would have held in the air for good).
ASIDE_SHARE = 1.2
ASIDE_DIRECTIONS = 16


def aside_spot(pos_ned_m: Vec3, others: list[Vec3], clear_m: float) -> Vec3 | None:
    """Where to step to land with nothing below: at this height, :data:`ASIDE_SHARE` ×
    ``clear_m`` from the nearest position under it, of :data:`ASIDE_DIRECTIONS` the spot with
    nothing below it and the most room from ``others`` (``None``: none, or an unknown
    position)."""
    if not all(math.isfinite(x) for o in others for x in o):
        return None
    under = [o for o in others if o[2] > pos_ned_m[2]
             and sideways_m(o, pos_ned_m) < clear_m]
    if not under:
        return None
    b = min(under, key=lambda o: sideways_m(o, pos_ned_m))
    best, best_room = None, -math.inf
    for k in range(ASIDE_DIRECTIONS):
        a = 2.0 * math.pi * k / ASIDE_DIRECTIONS
        spot = (b[0] + ASIDE_SHARE * clear_m * math.cos(a),
                b[1] + ASIDE_SHARE * clear_m * math.sin(a), pos_ned_m[2])
        if not nothing_below(spot, others, clear_m):
            continue
        room = min(math.dist(spot, o) for o in others)
        if room > best_room + 1e-6:
            best, best_room = spot, room
    return best


def nothing_below(pos_ned_m: Vec3, others: Iterable[Vec3], clear_m: float) -> bool:
    """No position in ``others`` (NED) lies under ``pos_ned_m`` within ``clear_m`` sideways
    (unknown positions count as below: a drone that does not know where another is treats
    that as danger)."""
    for o in others:
        if not all(math.isfinite(x) for x in o):
            return False
        if sideways_m(o, pos_ned_m) < clear_m and o[2] > pos_ned_m[2]:
            return False
    return True


@dataclass
class AirHold:
    """Whether the drone wants to land, why it holds, and its resumes so far."""

    land_wanted: bool = False
    #: land where it is (once nothing is below), not by the layers: it cannot fly its way down
    land_here: bool = False
    why: HoldWhy = HoldWhy.NONE
    resumes: int = 0
    last_try_s: float = -math.inf
    notes: list[str] = field(default_factory=list)

    def entered(self, state: State, inp: Input, blind: bool) -> None:
        """The machine moved to ``state`` on ``inp`` (``blind``: the drone hears none of the
        drones in the air). Why a hold came is its caller's to say (:meth:`hold`)."""
        if state is State.LEAVING:
            self.land_wanted = True
            self.why = HoldWhy.NONE
            if blind:  # they cannot see it climb or cross, nor it theirs: straight down
                self.land_here = True
        elif state is State.HOLDING:
            if inp is Input.OFFBOARD_FAILED:
                self.why = HoldWhy.CANNOT_FLY
        else:
            self.why = HoldWhy.NONE
            if state is State.JOINING:  # the operator's start: the formation again
                self.land_wanted = self.land_here = False
                self.resumes = 0

    def hold(self, why: HoldWhy) -> None:
        """Held for ``why``; the operator's hold ends any wish to land until the operator says
        so."""
        self.why = why
        if why is HoldWhy.OPERATOR:
            self.land_wanted = self.land_here = False
            self.resumes = 0

    def hold_then_leave(self, why: HoldWhy, now_s: float) -> None:
        """Held for ``why`` with a land to come: it holds :data:`RESUME_EVERY_S`, then leaves
        by the transit layers (:meth:`decide`), as a land taken in a hold does."""
        self.why, self.land_wanted, self.last_try_s = why, True, now_s

    def take_notes(self) -> list[str]:
        notes, self.notes = self.notes, []
        return notes

    def leaving(self, inp: Input | None, held: bool, blind: bool, clear_below: bool
                ) -> Input | None:
        """The leave's own input this tick (transit.py), or ``left`` to land where it is: a leave
        begun while it heard none of the drones in the air (and still ``blind``), once nothing
        is below. A blind leave that ends where it is (``held``) waits for that too."""
        if self.land_here and not blind:  # it hears the swarm again: the layers
            self.land_here = False
        landing_here = self.land_here or (inp is Input.LEFT and held)
        if not landing_here:
            return inp
        if clear_below:
            if self.why is HoldWhy.BELOW or self.land_here:
                self.notes.append("leaving: nothing below: landing where it is")
            return Input.LEFT
        if self.why is not HoldWhy.BELOW:
            self.notes.append("leaving: a drone may be below; landing where it is once the "
                              "column below is clear")
            self.why = HoldWhy.BELOW
        return inp if inp is Input.HOLD else None

    def decide(self, state: State, now_s: float, hears: bool, clear_below: bool
               ) -> Input | None:
        """Holding with a land wanted: :data:`Input.LAND` to resume leaving,
        :data:`Input.LAND_HERE` to land where it is, or ``None`` (hold on)."""
        if state is not State.HOLDING or not self.land_wanted:
            return None
        if self.land_here and hears:  # it hears the swarm again: the layers, seen
            self.land_here = False
        if self.resumes >= MAX_RESUMES or self.land_here:
            if clear_below:
                self.notes.append(f"holding: {self.why.text or 'cannot fly its way down'}; "
                                  "nothing below: landing where it is")
                return Input.LAND_HERE
            if self.why is not HoldWhy.BELOW:
                self.notes.append("holding: a drone may be below; landing where it is once "
                                  "the column below is clear")
                self.why = HoldWhy.BELOW
            if (self.land_here and self.resumes < MAX_RESUMES
                    and now_s - self.last_try_s >= RESUME_EVERY_S):  # offboard, to step aside
                self.resumes += 1
                self.last_try_s = now_s
                return Input.LAND
            return None
        if hears and now_s - self.last_try_s >= RESUME_EVERY_S:
            self.resumes += 1
            self.last_try_s = now_s
            self.notes.append(f"holding ({self.why.text or 'PX4 Hold'}): resuming offboard to "
                              f"leave by the transit layers (try {self.resumes} of "
                              f"{MAX_RESUMES})")
            return Input.LAND
        return None


def known_positions(link: LinkSnapshot, others: dict[int, Received], pictured: Iterable[Vec3],
                    own_id: int) -> list[Vec3]:
    """Every other drone's known or possible position: the newest news of each live one
    (flying or landed), the last of each lost one, and the obstacles ``pictured``
    (obstacles.py)."""
    out = [rx.state.pos_ned_m for rx in others.values()]
    out += [rx.state.pos_ned_m for i, rx in link.lost.items() if i != own_id and i not in others]
    return out + list(pictured)
