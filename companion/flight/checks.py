"""Preflight checks and failsafe predicates: pure functions of config and observations."""

from __future__ import annotations

import math

from companion.config import SwarmConfig
from companion.core.safety import horizontal_extent_m, lowest_altitude_m
from companion.link.autopilot import NO_GLOBAL_ORIGIN, AutopilotStatus, PositionSample


def preflight_problems(
    cfg: SwarmConfig, sample: PositionSample | None, status: AutopilotStatus, now_s: float
) -> list[str]:
    """Reasons not to arm; empty when the drone may fly."""
    problems = []
    if not status.connected:
        problems.append("autopilot not connected")
    if not status.armable:
        problems.append("autopilot reports not armable (health checks)")
    if not status.local_position_ok:
        problems.append("autopilot reports no valid local position")
    if cfg.frame.mode == "geodetic" and not status.global_origin_ok:
        problems.append(NO_GLOBAL_ORIGIN)
    if sample is None:
        problems.append("no position received")
    else:
        if not all(math.isfinite(v) for v in (*sample.pos_ned_m, *sample.vel_ned_m_s)):
            problems.append("position is not finite")
        if now_s - sample.arrival_s > cfg.flight.position_timeout_s:
            problems.append(f"position is stale ({now_s - sample.arrival_s:.1f} s old)")
        elif outside_geofence(cfg, sample.pos_ned_m):
            problems.append("drone is outside the geofence")
    curve, frame = cfg.make_curve(), cfg.curve_frame()
    reach = horizontal_extent_m(curve, frame)
    if reach > cfg.limits.geofence_radius_m:
        problems.append(f"curve reaches {reach:.1f} m from the origin, beyond "
                        f"limits.geofence_radius_m = {cfg.limits.geofence_radius_m:g}")
    if lowest_altitude_m(curve, frame) < cfg.limits.min_altitude_m:
        problems.append("curve goes below limits.min_altitude_m")
    return problems


def outside_geofence(cfg: SwarmConfig, pos_ned_m: tuple[float, float, float]) -> bool:
    """Beyond ``geofence_radius_m`` horizontally from the swarm frame's origin, or above the
    ceiling."""
    lim = cfg.limits
    return (math.hypot(pos_ned_m[0], pos_ned_m[1]) > lim.geofence_radius_m
            or -pos_ned_m[2] > lim.geofence_max_altitude_m)


def position_valid(sample: PositionSample | None) -> bool:
    """A sample whose position and velocity are all finite (an EKF reset can send NaN)."""
    return sample is not None and all(
        math.isfinite(v) for v in (*sample.pos_ned_m, *sample.vel_ned_m_s))


def position_stale(sample: PositionSample | None, now_s: float, timeout_s: float) -> bool:
    """No usable position for ``timeout_s``: none yet, too old, or not finite."""
    return (not position_valid(sample) or sample is None
            or now_s - sample.arrival_s > timeout_s)
