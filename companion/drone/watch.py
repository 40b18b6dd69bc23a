"""Watching the flight: the inputs a drone gives itself from what it observes.

:class:`FlightWatch` turns observations into flight-machine inputs — the autopilot link gone
for longer than :data:`LINK_GRACE_S`, position lost, offboard taken away (after
:data:`OFFBOARD_GRACE_S` for the switch to show), outside the geofence, take-off done (at
:data:`TAKEOFF_FRACTION` of the altitude) or failed (after :data:`TAKEOFF_TIMEOUT_S`),
formation time up, landed. :class:`JoinSettle` says when a joining drone is on the curve
(within :data:`JOIN_TOLERANCE_M` of its reference for :data:`JOIN_SETTLE_S`).
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.config import SwarmConfig
from companion.flight.checks import outside_geofence, position_stale, position_valid
from companion.flight.machine import AIRBORNE, STREAMING, Input, State
from companion.link.autopilot import AutopilotStatus, PositionSample, Vec3

LINK_GRACE_S = 1.5
OFFBOARD_GRACE_S = 2.0
TAKEOFF_FRACTION = 0.9
TAKEOFF_TIMEOUT_S = 40.0
JOIN_TOLERANCE_M = 0.3
JOIN_SETTLE_S = 1.0


@dataclass
class FlightWatch:
    """Failsafe and progress predicates over time (remembers when the link went down)."""

    cfg: SwarmConfig
    link_down_since_s: float | None = None

    def check(self, st: State, entered_s: float, now_s: float, sample: PositionSample | None,
              status: AutopilotStatus, home: Vec3 | None, offboard_since_s: float | None
              ) -> tuple[Input | None, str | None]:
        """The input this observation gives, if any, and a note to say with it."""
        if st not in (State.CONNECTING, State.DONE) and not status.connected:
            if self.link_down_since_s is None:
                self.link_down_since_s = now_s
            elif now_s - self.link_down_since_s > LINK_GRACE_S:
                return Input.LINK_LOST, None
        else:
            self.link_down_since_s = None
        if st in STREAMING:
            if position_stale(sample, now_s, self.cfg.flight.position_timeout_s):
                return Input.POSITION_LOST, None
            if (offboard_since_s is not None and now_s - offboard_since_s > OFFBOARD_GRACE_S
                    and status.flight_mode != "OFFBOARD"):
                return (Input.OFFBOARD_LOST,
                        f"autopilot left offboard (mode {status.flight_mode})")
        if sample is None or not position_valid(sample):
            return None, None
        return self._progress(st, entered_s, now_s, sample, status, home), None

    def _progress(self, st: State, entered_s: float, now_s: float, sample: PositionSample,
                  status: AutopilotStatus, home: Vec3 | None) -> Input | None:
        if st in AIRBORNE and st is not State.FAILSAFE and outside_geofence(
                self.cfg, sample.pos_ned_m):
            return Input.GEOFENCE
        if st is State.TAKING_OFF:
            climbed = (home[2] if home else 0.0) - sample.pos_ned_m[2]
            if climbed >= TAKEOFF_FRACTION * self.cfg.mavlink.takeoff_altitude_m:
                return Input.TAKEOFF_DONE
            if now_s - entered_s > TAKEOFF_TIMEOUT_S:
                return Input.TAKEOFF_FAILED
        elif st is State.FORMATION:
            limit = self.cfg.flight.formation_duration_s
            if limit > 0 and now_s - entered_s >= limit:
                return Input.FORMATION_TIME_UP
        elif (st in (State.LANDING, State.RETURNING, State.FAILSAFE)
              and not status.armed and not status.in_air):
            return Input.LANDED
        return None


@dataclass
class JoinSettle:
    """On the curve once within tolerance of the reference for the settle time."""

    since_s: float | None = None

    def on_curve(self, pos_error_m: float, now_s: float) -> bool:
        if not pos_error_m <= JOIN_TOLERANCE_M:
            self.since_s = None
            return False
        if self.since_s is None:
            self.since_s = now_s
        return now_s - self.since_s >= JOIN_SETTLE_S

    def reset(self) -> None:
        self.since_s = None
