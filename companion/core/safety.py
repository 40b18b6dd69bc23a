"""Load-time safety checks of a curve: injectivity and altitude (see math.md)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.core.curves import Curve
from companion.core.frame import CurveFrame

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
