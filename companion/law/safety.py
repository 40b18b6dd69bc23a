"""Load-time safety checks of a curve (injectivity, altitude, the formation's spacing; see
math.md) and the positioning rule: the accuracy that spacing needs of every drone.

On floats (the curve's scalar jets), as one drone's tick: a companion's start needs no numpy.
"""

from __future__ import annotations

import functools
import math

from companion.law.curves import Curve, lap
from companion.law.frame import CurveFrame
from companion.law.ops import SCALAR

MIN_PHASE_GAP_RAD = math.pi / 2
"""Points at least this far apart in phase must keep the safety distance apart in space."""

Vec3 = tuple[float, float, float]


def min_self_separation_m(curve: Curve, samples: int = 720) -> float:
    """Smallest distance (m) between two points of the curve more than π/2 apart in phase.

    A curve that passes through itself (like the Gerono twist with θ = φ) gives ~0: two
    drones a quarter turn apart would meet there.
    """
    pts = [curve.point(phi) for phi in lap(samples)]
    # samples i < j are ≥ π/2 apart in phase both ways round when gap ≤ j − i ≤ samples − gap
    gap = math.ceil(samples * (MIN_PHASE_GAP_RAD - 1e-12) / (2.0 * math.pi))
    return min(math.dist(pts[i], pts[j]) for i in range(samples)
               for j in range(i + gap, min(samples, i + samples - gap + 1)))


@functools.lru_cache(maxsize=32)
def _placed_ned_m(curve: Curve, frame: CurveFrame, samples: int) -> tuple[Vec3, ...]:
    """``samples`` points of the curve, evenly in phase, in local NED once placed by ``frame``
    (memoised: the config's checks, the preflight and the core ask for the same)."""
    return tuple(frame.to_ned(*curve.point(phi)) for phi in lap(samples))


def lowest_altitude_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Lowest height (m, = −down) of the curve above the local origin once placed by ``frame``."""
    return -max(p[2] for p in _placed_ned_m(curve, frame, samples))


def highest_altitude_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Highest height (m) of the curve above the local origin once placed by ``frame``."""
    return -min(p[2] for p in _placed_ned_m(curve, frame, samples))


def horizontal_extent_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Largest horizontal distance (m) of the curve from the local origin (for a geofence)."""
    return max(math.hypot(p[0], p[1]) for p in _placed_ned_m(curve, frame, samples))


def formation_min_separation_m(curve: Curve, n: int, offsets: int = 64) -> float:
    """Smallest distance (m) between two of ``n`` drones evenly spaced in phase on the curve,
    over a whole lap of the formation (``offsets`` positions of the ring within one gap).

    The steady formation of the paper: phases ``θ + 2πk/n``. ``inf`` for one drone.
    """
    if n < 2:
        return math.inf
    closest = math.inf
    for theta in lap(offsets, 2.0 * math.pi / n):
        pts = [curve.point(theta + 2.0 * math.pi * k / n) for k in range(n)]
        closest = min(closest, min(math.dist(pts[k], pts[m]) for k in range(n)
                                   for m in range(k + 1, n)))
    return closest


@functools.lru_cache(maxsize=64)
def formation_spacing_m(curve: Curve, n: int) -> float:
    """:func:`formation_min_separation_m`, remembered (a drone asks for it every tick)."""
    return formation_min_separation_m(curve, n)


def formation_speeds_m_s(curve: Curve, frame: CurveFrame, phase_rate_rad_s: float,
                         samples: int = 3600) -> tuple[float, float, float, float]:
    """What flying the curve at the nominal phase rate asks of the vehicle, in local NED:
    the largest horizontal speed, climb rate and sink rate (m/s) and horizontal acceleration
    (m/s²) of the reference ``v_d = C′(φ)·φ̇``, ``a_d = C″(φ)·φ̇²`` (for PX4's MPC_* limits)."""
    w = phase_rate_rad_s
    speed = climb = sink = accel = 0.0
    for phi in lap(samples):
        jx, jy, jz, _ = curve.jets(phi, SCALAR)
        vn, ve, vd = frame.rotate_to_ned(jx[1] * w, jy[1] * w, jz[1] * w)
        an, ae, _ = frame.rotate_to_ned(jx[2] * w * w, jy[2] * w * w, jz[2] * w * w)
        speed, accel = max(speed, math.hypot(vn, ve)), max(accel, math.hypot(an, ae))
        climb, sink = max(climb, -vd), max(sink, vd)
    return speed, climb, sink, accel


# --- the positioning rule: position uncertainty inside the separation design -----------------
ACCURACY_SIGMAS = 3.0
"""A drone's position is taken to be within this many reported σ of where it says it is."""

POSITIONING: tuple[tuple[str, float], ...] = (
    ("motion capture", 0.002), ("RTK fixed", 0.02), ("RTK float", 0.3), ("DGPS/SBAS", 0.7),
    ("GNSS", 1.5))
"""Positioning systems and the accuracy (m, 1 σ, the larger of eph and epv) each typically
reports, most precise first: a Vicon-class motion capture, an RTK receiver with a fixed and a
float solution, a receiver with differential or SBAS corrections, and one without."""


def uncertainty_m(eph_m: float, epv_m: float) -> float:
    """A drone's position uncertainty (m): :data:`ACCURACY_SIGMAS` × the larger of its
    reported horizontal and vertical accuracy — the radius of a sphere that holds its error
    ellipsoid at that many σ (NaN: neither reported)."""
    known = [a for a in (eph_m, epv_m) if math.isfinite(a)]
    return ACCURACY_SIGMAS * max(known) if known else math.nan


def accuracy_needed_m(spacing_m: float, min_separation_m: float) -> float:
    """The worst accuracy (m, 1 σ, eph and epv) at which two drones ``spacing_m`` apart by
    design still keep ``min_separation_m``, each possibly :func:`uncertainty_m` off:
    ``(spacing − min_separation) / (2 · ACCURACY_SIGMAS)`` (negative: not even exact positions
    would do; ``inf`` for an infinite spacing: one drone)."""
    return (spacing_m - min_separation_m) / (2.0 * ACCURACY_SIGMAS)


def positioning_for(accuracy_m: float) -> str | None:
    """The least precise positioning of :data:`POSITIONING` whose accuracy is within
    ``accuracy_m`` (``None``: not even the most precise)."""
    fits = [name for name, acc in POSITIONING if acc <= accuracy_m]
    return fits[-1] if fits else None
