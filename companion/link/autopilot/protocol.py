"""The autopilot seam: what the companion needs from PX4, as a small Protocol.

Two implementations: :class:`companion.link.autopilot.mavsdk_autopilot.MavsdkAutopilot` (the only
module
importing mavsdk) and :class:`companion.testing.fake_autopilot.FakeAutopilot` (in memory, for the
app's unit tests); :class:`companion.link.autopilot.framed.FramedAutopilot` wraps either to put its
positions into the swarm frame (``frame.mode = "geodetic"``). Telemetry is always the *latest*
sample with its arrival time, never a queue.
Commands that the autopilot can refuse raise :class:`AutopilotRefused`; a lost or unreachable
autopilot raises :class:`companion.errors.LinkError`.

For preflight (:mod:`companion.checklist.facts`) the seam also reads PX4 parameters
(:meth:`Autopilot.params`), PX4's own reasons not to arm (:meth:`Autopilot.health_reasons`),
who is at the other end of the link (:meth:`Autopilot.link_info`), and hands PX4 the fence it
enforces by itself (:meth:`Autopilot.upload_geofence`, a :class:`Geofence`), so a companion
that dies in the air still cannot let its vehicle fly away.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from companion.errors import LinkError

SetpointKind = Literal["acceleration", "velocity", "pva"]
Vec3 = tuple[float, float, float]
#: Why a drone in ``frame.mode = "geodetic"`` may not fly yet (preflight, arming).
NO_GLOBAL_ORIGIN = "no GPS global origin (frame.mode = geodetic): wait for a GPS fix"


class AutopilotRefused(LinkError):
    """The autopilot answered a command with a refusal (denied, temporarily rejected, …)."""


@dataclass(frozen=True, slots=True)
class PositionSample:
    """Local NED position (m) and velocity (m/s) and when the sample arrived (monotonic s)."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    arrival_s: float


@dataclass(frozen=True, slots=True)
class GlobalOrigin:
    """Where the autopilot's local NED frame has its origin: WGS-84 latitude and longitude (°)
    and altitude AMSL (m) — PX4's EKF origin, MAVLink ``GPS_GLOBAL_ORIGIN``."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def valid(self) -> bool:
        """Finite and on the earth; (0, 0) — what an unset origin reads as — is not valid."""
        lat, lon, alt = self.lat_deg, self.lon_deg, self.alt_m
        return (all(math.isfinite(x) for x in (lat, lon, alt)) and -90.0 <= lat <= 90.0
                and -180.0 <= lon <= 180.0 and abs(alt) < 100_000.0
                and not (lat == 0.0 and lon == 0.0))


@dataclass(frozen=True, slots=True)
class AutopilotStatus:
    connected: bool = False
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "UNKNOWN"  # MAVSDK's FlightMode names: OFFBOARD, HOLD, LAND, …
    armable: bool = False
    local_position_ok: bool = False
    #: The swarm frame is known (``frame.mode = "geodetic"``: a valid GPS global origin;
    #: set by :class:`companion.link.autopilot.framed.FramedAutopilot`).
    global_origin_ok: bool = False
    #: Battery charge, 0..100 % (NaN: not reported).
    battery_pct: float = math.nan
    #: GPS fix type as MAVLink's GPS_FIX_TYPE (0 none, 3 3D, 4 DGPS, 5/6 RTK; -1 unknown).
    gps_fix: int = -1
    #: The position's reported accuracy, horizontal and vertical (m, 1 σ: GPS_RAW_INT's
    #: h_acc / v_acc, MAVSDK's raw_gps uncertainties; NaN: not reported). The separation
    #: design counts on it (:mod:`companion.law.safety`'s positioning rule).
    eph_m: float = math.nan
    epv_m: float = math.nan


@dataclass(frozen=True, slots=True)
class LinkInfo:
    """The MAVLink link and the autopilot at its other end (``None``: not known yet)."""

    url: str
    system_id: int | None = None
    #: ``HOST:PORT`` the autopilot's datagrams come from (``udpin://``; ``None`` otherwise).
    address: str | None = None
    #: Datagrams from other senders, dropped by the pin (:mod:`companion.link.autopilot.pin`).
    foreign_datagrams: int = 0


@dataclass(frozen=True, slots=True)
class Geofence:
    """What PX4 is given to enforce: an inclusion circle of ``radius_m`` around ``centre``
    (WGS-84; its altitude unused, PX4's fences are 2D; ``None``: no circle, the fence on the
    vehicle is cleared), and the ceiling as PX4's ``GF_MAX_VER_DIST``, metres above home
    (``None``: not set)."""

    centre: GlobalOrigin | None
    radius_m: float
    max_above_home_m: float | None


class Autopilot(Protocol):
    #: Called (on any thread: MAVSDK's own) right after each new position sample is stored,
    #: so the control loop can tick on the sample instead of waiting for its deadline.
    on_sample: Callable[[], None] | None

    async def connect(self, timeout_s: float) -> None:
        """Find the autopilot and subscribe to telemetry; ``LinkError`` on timeout."""

    async def set_position_rate(self, rate_hz: float) -> None:
        """Ask for LOCAL_POSITION_NED at the control rate (PX4 sends 30 Hz by default)."""

    def latest(self) -> PositionSample | None: ...

    def status(self) -> AutopilotStatus: ...

    async def global_origin(self) -> GlobalOrigin | None:
        """The GPS global origin of the local frame (asked for, not streamed); ``None`` if the
        autopilot has none (no GPS fix yet); ``LinkError`` if it did not answer."""

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None: ...

    async def land(self) -> None: ...

    async def hold(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    async def start_offboard(self) -> None:
        """Switch to OFFBOARD; a setpoint must have been sent first."""

    def send_setpoint(self, kind: SetpointKind, pos_ned_m: Vec3, vel_ned_m_s: Vec3,
                      acc_ned_m_s2: Vec3) -> None:
        """Send one offboard setpoint now (non-blocking, well under a millisecond)."""

    def link_info(self) -> LinkInfo:
        """The link's URL, and the autopilot's system id and address once it is pinned."""

    async def params(self, names: Sequence[str]) -> dict[str, float]:
        """PX4 parameters by name (integers as floats); a name PX4 does not answer for is
        left out."""

    async def health_reasons(self) -> list[str]:
        """PX4's own words for what stops it arming (its arming-check report, else its recent
        warnings); empty when it reports none."""

    async def upload_geofence(self, fence: Geofence) -> None:
        """Upload ``fence`` and set its ceiling; ``AutopilotRefused`` if PX4 refuses either."""

    async def close(self) -> None: ...
