"""Failsafe predicates: pure functions of config and observations (the preflight checklist
builds on them: :mod:`companion.checklist.verdicts`)."""

from __future__ import annotations

import math

from companion.config.schema import SwarmConfig
from companion.flight.machine import Input
from companion.link.autopilot.protocol import PositionSample

#: A drone's last failsafe, as its state carries it (``AgentState.failsafe``; 0: none yet):
#: a code, once sent, never changes. The flight machine's inputs that fail it safe (into
#: ``failsafe``: PX4 lands it), and its positioning failsafe (drone/accuracy.py: it holds, then
#: leaves).
FAILSAFE_REASONS: dict[int, str] = {
    1: "position lost", 2: "offboard lost", 3: "autopilot link lost", 4: "geofence",
    5: "take-off failed", 6: "offboard refused", 7: "position accuracy degraded"}
FAILSAFE_CODES: dict[Input, int] = {
    Input.POSITION_LOST: 1, Input.OFFBOARD_LOST: 2, Input.LINK_LOST: 3, Input.GEOFENCE: 4,
    Input.TAKEOFF_FAILED: 5, Input.OFFBOARD_FAILED: 6}
ACCURACY_FAILSAFE = 7


def failsafe_text(code: int) -> str | None:
    """A failsafe code's words (``None``: none)."""
    return FAILSAFE_REASONS.get(code, f"reason {code}") if code else None


def outside_geofence(cfg: SwarmConfig, pos_ned_m: tuple[float, float, float]) -> bool:
    """Beyond ``geofence_radius_m`` horizontally from the swarm frame's origin, or above the
    ceiling."""
    lim = cfg.limits
    return (math.hypot(pos_ned_m[0], pos_ned_m[1]) > lim.geofence_radius_m
            or -pos_ned_m[2] > lim.geofence_max_altitude_m)


def position_valid(sample: PositionSample | None) -> bool:
    """A sample whose position and velocity are all finite (an EKF reset can send NaN)."""
    return (sample is not None and all(map(math.isfinite, sample.pos_ned_m))
            and all(map(math.isfinite, sample.vel_ned_m_s)))


def position_stale(sample: PositionSample | None, now_s: float, timeout_s: float,
                   since_s: float = -math.inf) -> bool:
    """No usable position for ``timeout_s``: none yet, too old, or not finite. Age counts
    from ``since_s`` at the earliest: after a stall of the companion itself its receive side
    had no chance to take the samples that came meanwhile (see drone/overload.py)."""
    return (not position_valid(sample) or sample is None
            or now_s - max(sample.arrival_s, since_s) > timeout_s)
