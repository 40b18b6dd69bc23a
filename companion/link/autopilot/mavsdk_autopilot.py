"""The real autopilot link: MAVSDK 4.x, the native in-process binding (no mavsdk_server).

Actions (arm, takeoff, …) use the asyncio plugins, which run the blocking C++ call in an
executor. Telemetry uses the synchronous plugins' callbacks directly: they run on MAVSDK's own
thread and only store the newest sample with its arrival time (a plain attribute assignment), so
nothing queues up and the arrival time is the real one. Setpoints are sent with the synchronous
plugin too (about 0.2 ms), from the control loop itself, so their send time is known exactly.
With ``mavlink.forward_url`` MAVSDK also forwards the autopilot's MAVLink to a ground station
and back (QGroundControl, MAVProxy; :meth:`MavsdkAutopilot._open_forward`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, ForwardingOption, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.events import EventsAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError
from mavsdk.plugins.events import EventsError
from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point
from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.param import ParamError, ParamResult
from mavsdk.plugins.telemetry import StatusTextType, TelemetryError, TelemetryResult

from companion.errors import LinkError
from companion.link.autopilot.pin import PinnedUdp, bound_socket, udpin_address
from companion.link.autopilot.protocol import (
    AutopilotRefused,
    AutopilotStatus,
    Geofence,
    GlobalOrigin,
    LinkInfo,
    PositionSample,
    SetpointKind,
    Vec3,
)

#: PX4 warnings remembered for :meth:`MavsdkAutopilot.health_reasons`.
WARNINGS_KEPT = 8
#: Streams the companion never reads — ATTITUDE, ODOMETRY, GLOBAL_POSITION_INT, 30–100 Hz by
#: default on PX4's onboard link — are slowed to this on our link (``set_position_rate``): each
#: would cost a datagram through :mod:`.mavlink_pin` and MAVSDK's parser for nothing.
UNUSED_STREAM_HZ = 1.0
#: A command (arm, take-off, land, hold, return, offboard start) that MAVSDK has not answered
#: in this long is given up on as refused. MAVSDK times a command out itself (a few tries of
#: 0.5 s), so only a MAVSDK that is stuck gets here — seen once under libfaketime, where its
#: own timeout never fired; without this the action worker waited on it for ever, and every later
#: action (the failsafe's land among them) queued behind it. The core sends a land, hold or
#: return again until PX4 shows its mode.
COMMAND_TIMEOUT_S = 10.0


def _sync(plugin: Any) -> Any:
    # The asyncio wrappers keep the synchronous plugin as ``_plugin``; we need it for callbacks
    # and for setpoints without an executor hop. The integration tests fail if this changes.
    return plugin._plugin


def _accuracy(value: Any) -> float:
    """An accuracy as MAVSDK reports it (m), NaN where none was sent (0, or not finite)."""
    v = float(value)
    return v if math.isfinite(v) and v > 0.0 else math.nan


class MavsdkAutopilot:
    """:class:`companion.link.autopilot.protocol.Autopilot` over MAVSDK. ``url`` e.g. ``udpin://127.0.0.1:14540``."""

    def __init__(self, url: str, yaw_deg: float = 0.0, system_id: int | None = None,
                 say: Callable[[str], None] = print, forward_url: str | None = None) -> None:
        self.url = url
        self.forward_url = forward_url  # mavlink.forward_url: a ground station, both ways
        self.yaw_deg = yaw_deg
        self.system_id = system_id
        self.say = say
        self.pin: PinnedUdp | None = None
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._latest: PositionSample | None = None
        self.on_sample: Callable[[], None] | None = None
        self._armed = self._in_air = self._armable = self._local_ok = False
        self._mode = "UNKNOWN"
        self._battery_pct, self._gps_fix, self._sysid = math.nan, -1, None
        self._eph_m = self._epv_m = math.nan
        #: PX4's recent warnings (STATUSTEXT, warning or worse), newest last: health reasons
        #: where PX4 sends no arming-check report (events).
        self._warnings: collections.deque[str] = collections.deque(maxlen=WARNINGS_KEPT)

    async def connect(self, timeout_s: float) -> None:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._open(self._mavsdk)
        except (MavsdkError, OSError) as exc:
            raise LinkError(f"cannot open MAVLink connection {self.url}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise LinkError(f"no autopilot heartbeat on {self.url} within {timeout_s:g} s")
        await self._open_forward(self._mavsdk)
        self._system = system
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        tel = _sync(self._telemetry)
        tel.subscribe_position_velocity_ned(self._on_position)
        tel.subscribe_armed(self._on_armed)
        tel.subscribe_in_air(self._on_in_air)
        tel.subscribe_flight_mode(self._on_mode)
        tel.subscribe_health(self._on_health)
        tel.subscribe_battery(self._on_battery)
        tel.subscribe_gps_info(self._on_gps_info)
        tel.subscribe_raw_gps(self._on_raw_gps)
        tel.subscribe_status_text(self._on_status_text)
        self._param, self._events = ParamAsync(system), EventsAsync(system)
        self._geofence = GeofenceAsync(system)
        self._sysid = await system.get_system_id()
        self._offboard_sync = _sync(self._offboard)

    async def _open(self, m: Mavsdk) -> None:
        """``udpin://``: our own socket, pinned to the autopilot (:mod:`.mavlink_pin`)."""
        forward = ForwardingOption.ON if self.forward_url else ForwardingOption.OFF
        address = udpin_address(self.url)
        if address is None:
            await m.add_any_connection(self.url, forward)
            return
        raw = m._mavsdk  # the synchronous binding: raw bytes in and out
        await m.add_any_connection("raw://", forward)  # forwarding works on raw:// too
        sock = bound_socket(address)
        loop = asyncio.get_running_loop()
        _, self.pin = await loop.create_datagram_endpoint(
            lambda: PinnedUdp(sock, raw.pass_received_raw_bytes, self.system_id, self.say),
            sock=sock)
        raw.subscribe_raw_bytes_to_be_sent(self.pin.send)

    async def _open_forward(self, m: Mavsdk) -> None:
        """``mavlink.forward_url``: MAVSDK forwards between the two connections, both ways.
        Opened once the autopilot is found, so no system on the ground link can be taken for it."""
        if self.forward_url is None:
            return
        try:
            await m.add_any_connection(self.forward_url, ForwardingOption.ON)
        except MavsdkError as exc:
            raise LinkError(f"cannot open MAVLink forwarding {self.forward_url}: {exc}") from None
        self.say(f"mavlink: forwarding the autopilot to {self.forward_url} (both ways)")

    # --- callbacks on MAVSDK's thread: store, never block ---------------------------------
    def _on_position(self, pv: Any, _ud: Any = None) -> None:
        p, v = pv.position, pv.velocity
        self._latest = PositionSample((p.north_m, p.east_m, p.down_m),
                                      (v.north_m_s, v.east_m_s, v.down_m_s), time.monotonic())
        hook = self.on_sample
        if hook is not None:
            hook()

    def _on_armed(self, armed: bool, _ud: Any = None) -> None:
        self._armed = bool(armed)

    def _on_in_air(self, in_air: bool, _ud: Any = None) -> None:
        self._in_air = bool(in_air)

    def _on_mode(self, mode: Any, _ud: Any = None) -> None:
        self._mode = getattr(mode, "name", str(mode))

    def _on_health(self, health: Any, _ud: Any = None) -> None:
        self._armable = bool(health.is_armable)
        self._local_ok = bool(health.is_local_position_ok)

    def _on_battery(self, battery: Any, _ud: Any = None) -> None:
        self._battery_pct = float(battery.remaining_percent)

    def _on_gps_info(self, gps: Any, _ud: Any = None) -> None:
        self._gps_fix = int(gps.fix_type)

    def _on_raw_gps(self, raw: Any, _ud: Any = None) -> None:
        """GPS_RAW_INT's h_acc / v_acc (MAVSDK gives them in m; 0: the receiver sent none)."""
        self._eph_m = _accuracy(raw.horizontal_uncertainty_m)
        self._epv_m = _accuracy(raw.vertical_uncertainty_m)

    def _on_status_text(self, st: Any, _ud: Any = None) -> None:
        if st.type >= StatusTextType.WARNING:
            self._warnings.append(str(st.text))

    # --- the Protocol -----------------------------------------------------------------------
    def latest(self) -> PositionSample | None:
        return self._latest

    def status(self) -> AutopilotStatus:
        connected = bool(self._system is not None and self._system._system.is_connected())
        return AutopilotStatus(connected=connected, armed=self._armed, in_air=self._in_air,
                               flight_mode=self._mode, armable=self._armable,
                               local_position_ok=self._local_ok, battery_pct=self._battery_pct,
                               gps_fix=self._gps_fix, eph_m=self._eph_m, epv_m=self._epv_m)

    def link_info(self) -> LinkInfo:
        pin = self.pin
        if pin is None:
            return LinkInfo(self.url, self._sysid)
        addr = f"{pin.pinned[0]}:{pin.pinned[1]}" if pin.pinned is not None else None
        return LinkInfo(self.url, pin.pinned_sysid or self._sysid, addr, pin.foreign)

    def _need_system(self, what: str) -> None:
        """A call that needs the autopilot, before :meth:`connect` found one: ``LinkError``."""
        if self._system is None:
            raise LinkError(f"{what}: not connected to an autopilot on {self.url}")

    async def params(self, names: Sequence[str]) -> dict[str, float]:
        """Each name as a float, else as an integer (MAVSDK wants the type PX4 gives it); a
        name not answered within :data:`COMMAND_TIMEOUT_S` is left out."""
        self._need_system("reading parameters")
        out: dict[str, float] = {}
        for name in names:
            try:
                out[name] = float(await asyncio.wait_for(self._param.get_param_float(name),
                                                         COMMAND_TIMEOUT_S))
            except asyncio.TimeoutError:  # (3.10: not yet the builtin TimeoutError)
                continue
            except ParamError as exc:
                if exc.result not in (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH):
                    continue  # not there (a timeout), or not readable
                with contextlib.suppress(ParamError, asyncio.TimeoutError):
                    out[name] = float(await asyncio.wait_for(
                        self._param.get_param_int(name), COMMAND_TIMEOUT_S))
        return out

    async def health_reasons(self) -> list[str]:
        """PX4's arming-check report (MAVSDK ``events``: PX4 ≥ 1.14), else its recent
        warnings."""
        self._need_system("reading PX4's arming checks")
        try:
            report = await asyncio.wait_for(self._events.get_health_and_arming_checks_report(),
                                            COMMAND_TIMEOUT_S)
        except (EventsError, asyncio.TimeoutError):  # NOT_AVAILABLE: no events protocol
            return list(self._warnings)
        mode = report.current_mode_intention
        problems = mode.problems if not mode.can_arm_or_run else []
        return [p.message for p in problems or report.all_problems]

    async def upload_geofence(self, fence: Geofence) -> None:
        """MAVSDK's geofence upload (the mission protocol, ``mission_type`` FENCE), then the
        ceiling as a parameter."""
        self._need_system("the geofence upload")
        c = fence.centre
        if c is None:
            await self._call(self._geofence.clear_geofence(), "geofence clear")
        else:
            data = GeofenceData(circles=[Circle(Point(c.lat_deg, c.lon_deg), fence.radius_m,
                                                FenceType.INCLUSION)])
            await self._call(self._geofence.upload_geofence(data), "geofence upload")
        if fence.max_above_home_m is not None:
            await self._call(self._param.set_param_float("GF_MAX_VER_DIST",
                                                         fence.max_above_home_m),
                             "GF_MAX_VER_DIST")

    async def global_origin(self) -> GlobalOrigin | None:
        """MAVSDK's ``get_gps_global_origin``: REQUEST_MESSAGE (512) for GPS_GLOBAL_ORIGIN (49)
        and its answer. Refused (PX4 has no origin yet) → ``None``; no answer → ``LinkError``."""
        self._need_system("the GPS global origin")
        try:
            o = await self._telemetry.get_gps_global_origin()
        except TelemetryError as exc:
            if exc.result in (TelemetryResult.COMMAND_DENIED, TelemetryResult.UNSUPPORTED):
                return None
            raise LinkError(f"GPS global origin not answered: {exc.result.name}") from None
        except MavsdkError as exc:
            raise LinkError(f"GPS global origin not answered: {exc}") from None
        origin = GlobalOrigin(o.latitude_deg, o.longitude_deg, o.altitude_m)
        return origin if origin.valid() else None

    async def set_position_rate(self, rate_hz: float) -> None:
        """The position stream at the control rate; the streams we never read slowed down (an
        autopilot refusing that is no reason not to fly: the position rate is what matters)."""
        tel = self._telemetry
        await self._call(tel.set_rate_position_velocity_ned(rate_hz), "set rate")
        for unused in (tel.set_rate_attitude_euler, tel.set_rate_odometry, tel.set_rate_position):
            with contextlib.suppress(MavsdkError):
                await unused(UNUSED_STREAM_HZ)

    async def arm(self) -> None:
        await self._call(self._action.arm(), "arm")

    async def takeoff(self, altitude_m: float) -> None:
        await self._call(self._action.set_takeoff_altitude(altitude_m), "set takeoff altitude")
        await self._call(self._action.takeoff(), "takeoff")

    async def land(self) -> None:
        await self._call(self._action.land(), "land")

    async def hold(self) -> None:
        await self._call(self._action.hold(), "hold")

    async def return_to_launch(self) -> None:
        await self._call(self._action.return_to_launch(), "return to launch")

    async def start_offboard(self) -> None:
        await self._call(self._offboard.start(), "start offboard")

    def send_setpoint(self, kind: SetpointKind, pos_ned_m: Vec3, vel_ned_m_s: Vec3,
                      acc_ned_m_s2: Vec3) -> None:
        if not all(math.isfinite(x) for x in (*pos_ned_m, *vel_ned_m_s, *acc_ned_m_s2)):
            raise ValueError("refusing to send a non-finite setpoint")
        off = self._offboard_sync
        try:
            if kind == "acceleration":
                off.set_acceleration_ned(AccelerationNed(*acc_ned_m_s2))
            elif kind == "velocity":
                off.set_velocity_ned(VelocityNedYaw(*vel_ned_m_s, self.yaw_deg))
            else:
                off.set_position_velocity_acceleration_ned(
                    PositionNedYaw(*pos_ned_m, self.yaw_deg),
                    VelocityNedYaw(*vel_ned_m_s, self.yaw_deg), AccelerationNed(*acc_ned_m_s2))
        except MavsdkError as exc:
            raise AutopilotRefused(f"setpoint refused: {exc}") from None

    async def _call(self, coro: Any, what: str) -> None:
        try:
            await asyncio.wait_for(coro, COMMAND_TIMEOUT_S)
        except MavsdkError as exc:
            raise AutopilotRefused(f"{what} refused by the autopilot: {exc}") from None
        except asyncio.TimeoutError:  # (3.10: not yet the builtin TimeoutError)
            raise AutopilotRefused(f"{what}: no answer from MAVSDK in "
                                   f"{COMMAND_TIMEOUT_S:g} s") from None

    async def close(self) -> None:
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            m.destroy()
        if self.pin is not None:
            self.pin.close()
