"""Load-time safety checks of a curve (injectivity, altitude, the formation's spacing; see math.md)
and the positioning rule: the accuracy that spacing needs of every drone."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.law.curves import Curve
from companion.law.frame import CurveFrame

MIN_PHASE_GAP_RAD = math.pi / 2
"""Points at least this far apart in phase must keep the safety distance apart in space."""


def min_self_separation_m(curve: Curve, samples: int = 720) -> float:
    """Smallest distance (m) between two points of the curve more than π/2 apart in phase.

    A curve that passes through itself (like the Gerono twist with θ = φ) gives ~0: two
    drones a quarter turn apart would meet there.
    """
    phi = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    pts = curve.points(phi)
    dphi = np.abs(phi[:, None] - phi[None, :])
    dphi = np.minimum(dphi, 2.0 * math.pi - dphi)
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    return float(dist[dphi >= MIN_PHASE_GAP_RAD - 1e-12].min())


def _placed_ned_m(curve: Curve, frame: CurveFrame, samples: int) -> NDArray[np.float64]:
    """``samples`` points of the curve, evenly in phase, in local NED once placed by ``frame``."""
    phi = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    return frame.points_to_ned(curve.points(phi))


def lowest_altitude_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Lowest height (m, = −down) of the curve above the local origin once placed by ``frame``."""
    return float(-_placed_ned_m(curve, frame, samples)[:, 2].max())


def highest_altitude_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Highest height (m) of the curve above the local origin once placed by ``frame``."""
    return float(-_placed_ned_m(curve, frame, samples)[:, 2].min())


def horizontal_extent_m(curve: Curve, frame: CurveFrame, samples: int = 3600) -> float:
    """Largest horizontal distance (m) of the curve from the local origin (for a geofence)."""
    ned = _placed_ned_m(curve, frame, samples)
    return float(np.hypot(ned[:, 0], ned[:, 1]).max())


def formation_min_separation_m(curve: Curve, n: int, offsets: int = 64) -> float:
    """Smallest distance (m) between two of ``n`` drones evenly spaced in phase on the curve,
    over a whole lap of the formation (``offsets`` positions of the ring within one gap).

    The steady formation of the paper: phases ``θ + 2πk/n``. ``inf`` for one drone.
    """
    if n < 2:
        return math.inf
    theta = np.linspace(0.0, 2.0 * math.pi / n, offsets, endpoint=False)
    phi = theta[:, None] + 2.0 * math.pi * np.arange(n)[None, :] / n
    pts = curve.points(phi)  # (offsets, n, 3)
    dist = np.linalg.norm(pts[:, :, None, :] - pts[:, None, :, :], axis=-1)
    iu = np.triu_indices(n, k=1)
    return float(dist[:, iu[0], iu[1]].min())


def formation_speeds_m_s(curve: Curve, frame: CurveFrame, phase_rate_rad_s: float,
                         samples: int = 3600) -> tuple[float, float, float, float]:
    """What flying the curve at the nominal phase rate asks of the vehicle, in local NED:
    the largest horizontal speed, climb rate and sink rate (m/s) and horizontal acceleration
    (m/s²) of the reference ``v_d = C′(φ)·φ̇``, ``a_d = C″(φ)·φ̇²`` (for PX4's MPC_* limits)."""
    phi = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    _, d1, d2 = curve.derivatives(phi)
    w = phase_rate_rad_s
    vn, ve, vd = frame.rotate_to_ned(d1[:, 0] * w, d1[:, 1] * w, d1[:, 2] * w)
    an, ae, _ = frame.rotate_to_ned(d2[:, 0] * w * w, d2[:, 1] * w * w, d2[:, 2] * w * w)
    vd_arr = np.asarray(vd, dtype=np.float64)
    return (float(np.hypot(vn, ve).max()), float(max(0.0, -vd_arr.min())),
            float(max(0.0, vd_arr.max())), float(np.hypot(an, ae).max()))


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
