"""Failsafe predicates: pure functions of config and observations (the preflight checklist
builds on them: :mod:`companion.checklist.verdicts`)."""

from __future__ import annotations

import math

from companion.config.schema import SwarmConfig
from companion.link.autopilot.protocol import PositionSample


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
