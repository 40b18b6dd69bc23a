"""Local NED ↔ WGS-84 for the vehicle's telemetry, with ``pymap3d`` (no hand-written ellipsoid).

Each vehicle has a local origin: a point of the fleet's shared frame (its spawn point with
``--local-origin spawn``, else the shared origin), whose latitude, longitude and altitude are
``pymap3d.ned2geodetic`` of that point from ``home`` (the shared origin's WGS-84 position,
altitude AMSL taken as height on the ellipsoid, as MAVLink consumers do over a field). That
origin is exact: it is what GPS_GLOBAL_ORIGIN reports, and a companion's
``geodetic2ned(origin; home)`` gives the spawn point back to the message's rounding
(1e-7° ≈ 1 cm, 1 mm).

Positions streamed at up to 50 Hz per vehicle (GLOBAL_POSITION_INT, GPS_RAW_INT) use
:class:`GeoRef`: the first-order expansion of ``ned2geodetic`` about the origin, its degrees per
metre found by pymap3d once (central differences over ±50 m). Its error is second order,
about ``d²/R⊕``: under 2 mm within 100 m of the origin (``tests/unit/test_sitl_origin.py``),
below the messages' own 1e-7° rounding; pymap3d itself costs about 90 µs a call, which at
50 Hz × 50 vehicles would be a fifth of a core.
"""

from __future__ import annotations

import pymap3d

LatLonAlt = tuple[float, float, float]
STEP_M = 50.0  # half-width of the central differences


def ned_to_lla(p_ned_m: tuple[float, float, float], ref: LatLonAlt) -> LatLonAlt:
    """Exact: the WGS-84 position of NED point ``p_ned_m`` of the frame at ``ref``."""
    lat, lon, alt = pymap3d.ned2geodetic(*p_ned_m, *ref)
    return float(lat), float(lon), float(alt)


def lla_to_ned(p: LatLonAlt, ref: LatLonAlt) -> tuple[float, float, float]:
    """Exact: WGS-84 position ``p`` in the NED frame at ``ref``."""
    n, e, d = pymap3d.geodetic2ned(*p, *ref)
    return float(n), float(e), float(d)


class GeoRef:
    """A local NED frame at WGS-84 ``origin``: points to (lat °, lon °, alt m), to first order."""

    def __init__(self, origin: LatLonAlt) -> None:
        self.origin = origin
        north = (ned_to_lla((STEP_M, 0.0, 0.0), origin), ned_to_lla((-STEP_M, 0.0, 0.0), origin))
        east = (ned_to_lla((0.0, STEP_M, 0.0), origin), ned_to_lla((0.0, -STEP_M, 0.0), origin))
        self.lat_per_n = (north[0][0] - north[1][0]) / (2 * STEP_M)
        self.lon_per_e = (east[0][1] - east[1][1]) / (2 * STEP_M)

    def lla(self, p_ned_m: tuple[float, float, float]) -> LatLonAlt:
        lat0, lon0, alt0 = self.origin
        return lat0 + p_ned_m[0] * self.lat_per_n, lon0 + p_ned_m[1] * self.lon_per_e, \
            alt0 - p_ned_m[2]
