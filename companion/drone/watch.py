"""Watching the flight: the inputs a drone gives itself from what it observes.

:class:`FlightWatch` turns observations into flight-machine inputs — the autopilot link gone
for longer than :data:`LINK_GRACE_S`, position lost, offboard taken away (after
:data:`OFFBOARD_GRACE_S` for the switch to show), outside the geofence, take-off done (at
:data:`TAKEOFF_FRACTION` of the altitude) or failed (after :data:`TAKEOFF_TIMEOUT_S`),
formation time up, landed. :class:`JoinSettle` says when a joining drone is on the curve
(within :data:`JOIN_TOLERANCE_M` of its reference for :data:`JOIN_SETTLE_S`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config.schema import SwarmConfig
from companion.flight.checks import outside_geofence, position_stale, position_valid
from companion.flight.machine import AIRBORNE, STREAMING, Input, State
from companion.link.autopilot.protocol import AutopilotStatus, PositionSample, Vec3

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
    #: when the control loop resumed after a stall: a sample's age counts from here at most
    resumed_s: float = -math.inf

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
            if position_stale(sample, now_s, self.cfg.flight.position_timeout_s, self.resumed_s):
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


#: An estimate this far from where its last position and velocity predicted has jumped
#: (an EKF reset, a GPS glitch): it is noted ...
JUMP_NOTE_M = 0.5
#: ... and beyond this it is not trusted: a position loss (failsafe land).
JUMP_FAILSAFE_M = 3.0
#: Samples further apart than this are not compared: after a gap in the telemetry (a link
#: dropout) the prediction means nothing, and the position timeout has judged the gap.
JUMP_MAX_GAP_S = 0.25


@dataclass
class JumpWatch:
    """Jumps of the position estimate, from consecutive samples (no reset counter needed)."""

    last: PositionSample | None = None
    jumps: int = 0

    def check(self, sample: PositionSample | None) -> tuple[float, str | None]:
        """The jump of this sample (m; 0 for none or an old sample) and a note if it is one."""
        last, self.last = self.last, sample
        if sample is None or last is None or sample.arrival_s <= last.arrival_s:
            if sample is not None and last is not None and sample.arrival_s <= last.arrival_s:
                self.last = last  # the same sample again
            return 0.0, None
        if not (position_valid(sample) and position_valid(last)):
            return 0.0, None
        dt = sample.arrival_s - last.arrival_s
        if dt > JUMP_MAX_GAP_S:
            return 0.0, None
        predicted = [p + v * dt for p, v in zip(last.pos_ned_m, last.vel_ned_m_s, strict=True)]
        jump = math.dist(predicted, sample.pos_ned_m)
        if jump < JUMP_NOTE_M:
            return jump, None
        self.jumps += 1
        verdict = ("not trusted: failsafe" if jump > JUMP_FAILSAFE_M
                   else "flown on (the drone moves back at its limits)")
        return jump, f"position estimate jumped {jump:.2f} m: {verdict}"
