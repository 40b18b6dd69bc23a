"""Stepping aside: a held formation makes room for a drone coming down or going up.

While the formation holds, each drone holds **its point of the curve**: the phase it had when
the hold began (:meth:`StepAside.slot`), not the phase of wherever it is. Tracking the phase
of its own position, a drone pushed sideways (stepping aside, the separation guard) carried
its reference along the curve with it: two neighbours that stepped aside passed each other in
phase, and came back to points 0.6 m apart (0.71 m between them, measured under 20 % loss).

A drone whose point lies in the way of a descending or climbing drone's column steps aside to
a spot out of it (guard.py's :func:`~companion.drone.guard.column_yield_m`), kept while it
stays clear, and comes back to its point when the column is gone. From the moment it steps
aside until it is back within :data:`BACK_M` of its point, its own formation holds
(holding.py: everyone who hears it holds too), so that nobody flies on into the room it made
or into its way back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.drone.guard import ASIDE_KEEP, clear_of_columns, column_yield_m
from companion.link.autopilot.protocol import Vec3

#: Back at its point of the curve within this distance.
BACK_M = 0.3


@dataclass
class StepAside:
    """One drone's step aside and its held point, for one stay in the formation."""

    spot: Vec3 | None = None  # where it has stepped aside to
    away: bool = False  # stepped aside, and not back at its point yet
    held_phase_rad: float | None = None  # the point of the curve held while the formation holds
    notes: list[str] = field(default_factory=list)

    def slot(self, held: bool, phase_rad: float) -> float | None:
        """The phase to hold at (``None``: fly the formation law): the phase it had when the
        formation began to hold (``held``), until the hold ends."""
        if not held:
            self.held_phase_rad = None
        elif self.held_phase_rad is None:
            self.held_phase_rad = phase_rad
        return self.held_phase_rad

    def shift(self, pos_ned_m: Vec3, ref_ned_m: Vec3, columns: list[Vec3], climbs: list[Vec3],
              others: list[Vec3], clear_m: float, tie_north: bool) -> Vec3 | None:
        """Where to go instead of ``ref_ned_m`` (its point of the curve): a spot out of every
        descending drone's column and every climbing drone's (``None``: nowhere else); the
        spot is kept while it stays clear (it must not swap sides halfway)."""
        spot = self.spot
        if clear_of_columns(ref_ned_m, columns, clear_m, climbs):
            spot = None
        elif spot is None or not clear_of_columns(spot, columns, ASIDE_KEEP * clear_m, climbs):
            shift = column_yield_m(ref_ned_m, columns, clear_m, others, tie_north=tie_north,
                                   climbs_ned_m=climbs)
            spot = (ref_ned_m[0] + shift[0], ref_ned_m[1] + shift[1], ref_ned_m[2])
            self.away = True
            self.notes.append(f"stepping {math.hypot(shift[0], shift[1]):.2f} m aside from a "
                              "descending or climbing drone's path; the formation holds")
        if spot is None and self.spot is not None:
            self.notes.append("back from stepping aside")
        self.spot = spot
        if spot is None and self.away and math.dist(pos_ned_m, ref_ned_m) < BACK_M:
            self.away = False
            self.notes.append("back at its point of the curve")
        return spot

    def take_notes(self) -> list[str]:
        notes, self.notes = self.notes, []
        return notes

    def push(self, push: Vec3, pos_ned_m: Vec3, ref_ned_m: Vec3, columns: list[Vec3],
             climbs: list[Vec3], others: list[Vec3], clear_m: float, tie_north: bool,
             kp_1_s: float) -> Vec3:
        """``push`` (m/s) plus the velocity that moves this drone from its point of the curve
        (``ref_ned_m``, the last tick's reference: the formation holds while anything descends
        or climbs) to the spot of :meth:`shift`, at gain ``kp_1_s``."""
        spot = self.shift(pos_ned_m, ref_ned_m, columns, climbs, others, clear_m, tie_north)
        if spot is None:
            return push
        return (push[0] + kp_1_s * (spot[0] - ref_ned_m[0]),
                push[1] + kp_1_s * (spot[1] - ref_ned_m[1]), push[2])
