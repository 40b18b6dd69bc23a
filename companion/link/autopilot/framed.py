"""The swarm frame: each drone's own local NED moved onto one NED frame shared by the swarm.

**Why.** PX4 reports positions in its local NED frame, the tangent plane at its EKF origin. With
motion capture every vehicle shares the mocap origin (``frame.mode = "local"``: positions are
used as they come). With GPS, PX4 puts the origin where the vehicle first had a fix, so every
vehicle has its own: two drones at the same spot report different coordinates. With
``frame.mode = "geodetic"`` the swarm agrees on one origin ``O_s`` (``frame.origin``, WGS-84,
AMSL) and each drone moves its own positions into the NED frame at ``O_s``.

**How.** Drone *i* asks its autopilot for its origin ``O_i`` (MAVLink ``GPS_GLOBAL_ORIGIN``)
and computes, once per origin, where ``O_i`` lies in the swarm frame,
``t_i = geodetic2ned(O_i; O_s)`` (``pymap3d``, on the WGS-84 ellipsoid). Then

    p_swarm = p_local + t_i        p_local = p_swarm − t_i

for positions, and velocities and accelerations are used unchanged. That is a translation;
the exact map also rotates, by the angle between the two tangent planes (their normals and
their north axes differ by about ``d / (R⊕·cos φ)`` rad for origins ``d`` metres apart at
latitude φ, R⊕ ≈ 6.371e6 m). The position error is therefore at most
``|p_local| · d / (R⊕·cos φ)``: at φ = 47° it is 0.1 mm for a drone 50 m from an origin 10 m
away, 2.3 mm at 100 m from an origin 100 m away and 0.23 m at 1 km from an origin 1 km away
(``tests/unit/test_framed.py`` checks the 100 m figure against the exact conversion). The same
angle turns velocities and accelerations: 3 m/s is off by 0.05 mm/s over 100 m. Altitudes are
AMSL on both sides and are taken as heights on the ellipsoid: the geoid undulation cancels in
``t_i`` as far as it is constant over the field (it changes by centimetres per kilometre).
So over a field-sized area (origins and flights within a few hundred metres) both frames'
velocities and accelerations are the same, and positions differ by a constant ``t_i``.

**Where.** :class:`FramedAutopilot` wraps the real autopilot: :meth:`~FramedAutopilot.latest`
returns swarm-frame samples, :meth:`~FramedAutopilot.send_setpoint` moves positions back, so
the core, the roster, the separation guard, the geofence and the flight log see only the swarm
frame, and setpoints reach PX4 in its own frame.

**Safety.** No valid origin yet: no position (``latest()`` is ``None``), the status says
``global_origin_ok = False`` (preflight refuses: "no GPS global origin …") and arming is refused.
The origin is asked for again every :data:`ORIGIN_POLL_S` (MAVSDK has no subscription for it),
and at once when the local position steps more than :data:`RESET_JUMP_M` away from where the
previous sample's velocity put it (an EKF reset moves the local position and the origin
together; until the new origin is answered the last swarm-frame sample is held, so the drone
does not fly a jumped position with an old offset; a hold longer than
``flight.position_timeout_s`` is a position loss; a reset smaller than :data:`RESET_JUMP_M`
is flown with the old offset until the next poll). A new origin on the ground is taken (one
line). In the air (armed or in air), a move up to :data:`ORIGIN_SHIFT_MAX_M` re-derives ``t_i``
so swarm positions stay continuous (one line); a larger move, or an origin that becomes
invalid, is a **position loss**: the last sample is held (it goes stale, the core fails safe and
lands after ``flight.position_timeout_s``), ``local_position_ok`` and ``global_origin_ok`` go
false, and it stays so (one line). An unanswered request keeps the last origin (one line).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import Callable, Sequence

import pymap3d

from companion.errors import LinkError
from companion.link.autopilot import protocol as ap
from companion.link.autopilot.protocol import NO_GLOBAL_ORIGIN, GlobalOrigin, PositionSample, Vec3
from companion.shell.clock import Clock, SystemClock, wait_for

#: How often the origin is asked for again (s).
ORIGIN_POLL_S = 1.0
#: Origin moves below this are GPS_GLOBAL_ORIGIN's rounding (1e-7° ≈ 1.1 cm, 1 mm): ignored.
ORIGIN_SAME_M = 0.05
#: In the air, an origin that moves further than this is a position loss (m).
ORIGIN_SHIFT_MAX_M = 1.0
#: A local position further than this from where the previous sample's velocity put it (plus
#: :data:`RESET_ACCEL_M_S2`·dt²/2 for what the vehicle could have accelerated) is taken for an
#: EKF reset: the origin is asked for at once (m). Flight cannot move a sample that far (at
#: 50 Hz a bunched pair of samples at 3 m/s is 6 cm off); a false alarm costs one request.
RESET_JUMP_M = 0.25
RESET_ACCEL_M_S2 = 20.0


def origin_offset_ned_m(local: GlobalOrigin, swarm: GlobalOrigin) -> Vec3:
    """Where the local frame's origin lies in the swarm frame, NED metres (``t_i``)."""
    n, e, d = pymap3d.geodetic2ned(local.lat_deg, local.lon_deg, local.alt_m,
                                   swarm.lat_deg, swarm.lon_deg, swarm.alt_m)
    return float(n), float(e), float(d)


def origin_of(offset_ned_m: Vec3, swarm: GlobalOrigin) -> GlobalOrigin:
    """The origin whose offset in the swarm frame is ``offset_ned_m`` (the inverse)."""
    lat, lon, alt = pymap3d.ned2geodetic(*offset_ned_m, swarm.lat_deg, swarm.lon_deg,
                                         swarm.alt_m)
    return GlobalOrigin(float(lat), float(lon), float(alt))


def shifted(p: Vec3, by: Vec3, scale: float = 1.0) -> Vec3:
    """``p + scale·by`` (a point moved by an offset, or dead-reckoned by a velocity)."""
    return p[0] + scale * by[0], p[1] + scale * by[1], p[2] + scale * by[2]


class FramedAutopilot:
    """An :class:`~companion.link.autopilot.protocol.Autopilot` in the swarm frame around ``inner``.

    See the module docstring. ``say`` gets one line per frame event; ``clock`` paces the
    origin poll (simulated time in tests).
    """

    def __init__(self, inner: ap.Autopilot, swarm_origin: GlobalOrigin, *,
                 say: Callable[[str], None] | None = None, clock: Clock | None = None,
                 poll_s: float = ORIGIN_POLL_S) -> None:
        self.inner, self.swarm_origin = inner, swarm_origin
        self.say = say or (lambda _text: None)
        self.clock: Clock = clock or SystemClock()
        self.poll_s = poll_s
        self.origin: GlobalOrigin | None = None
        self.offset_ned_m: Vec3 | None = None
        self.lost: str | None = None  # why the frame was lost in the air (latched)
        self.unanswered = 0  # origin requests in a row without an answer
        self._raw: PositionSample | None = None  # the last inner sample seen
        self._held: PositionSample | None = None  # the last swarm-frame sample handed out
        self._suspect = False  # a reset-sized step: hold samples until the origin is answered
        self._steps = 0  # reset-sized steps seen; only a request sent after the last one clears
        self._kick = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    # --- the origin ------------------------------------------------------------------
    def _flying(self) -> bool:
        st = self.inner.status()
        return st.armed or st.in_air

    def take_origin(self, origin: GlobalOrigin | None) -> None:
        """Decide about an answered origin (``None``: the autopilot has none)."""
        if self.lost is not None:
            return
        if origin is None or not origin.valid():
            if self.offset_ned_m is not None and self._flying():
                self._lose("GPS global origin became invalid in flight")
            elif self.offset_ned_m is not None:
                self.say(f"frame: {NO_GLOBAL_ORIGIN}")
                self.origin = self.offset_ned_m = None
            return
        offset = origin_offset_ned_m(origin, self.swarm_origin)
        old = self.offset_ned_m
        moved_m = math.dist(offset, old) if old is not None else math.inf
        if old is not None and moved_m < ORIGIN_SAME_M:
            return
        if old is None:
            self.say(f"frame: GPS global origin {_fmt_origin(origin)}, at N {offset[0]:.2f} "
                     f"E {offset[1]:.2f} D {offset[2]:.2f} m in the swarm frame")
        elif self._flying() and moved_m > ORIGIN_SHIFT_MAX_M:
            self._lose(f"GPS global origin moved {moved_m:.2f} m in flight "
                       f"(> {ORIGIN_SHIFT_MAX_M:g} m)")
            return
        else:
            self.say(f"frame: GPS global origin moved {moved_m:.2f} m; swarm offset re-derived "
                     f"(N {offset[0]:.2f} E {offset[1]:.2f} D {offset[2]:.2f} m)")
        self.origin, self.offset_ned_m = origin, offset

    def _lose(self, why: str) -> None:
        self.lost = why
        self.say(f"frame: {why}: position treated as lost")

    async def refresh(self) -> None:
        """Ask for the origin once and decide about the answer."""
        steps = self._steps
        try:
            origin = await self.inner.global_origin()
        except LinkError as exc:
            self.unanswered += 1
            if self.unanswered == 1:
                self.say(f"frame: {exc} (keeping the last origin; asking again)")
            return
        self.unanswered = 0
        self.take_origin(origin)
        if steps == self._steps:  # asked after the last step: the answer covers it
            self._suspect = False

    async def _poll(self) -> None:
        while True:
            with contextlib.suppress(TimeoutError):
                await wait_for(self.clock, self._kick.wait(), self.poll_s)
            self._kick.clear()
            await self.refresh()

    # --- positions -------------------------------------------------------------------
    def _watch_step(self, raw: PositionSample) -> None:
        """A step too large to be flight: an EKF reset, probably; ask for the origin now."""
        prev, self._raw = self._raw, raw
        if prev is None or prev is raw:
            return
        dt_s = max(raw.arrival_s - prev.arrival_s, 0.0)
        expected = shifted(prev.pos_ned_m, prev.vel_ned_m_s, dt_s)
        if math.dist(raw.pos_ned_m, expected) > RESET_JUMP_M + 0.5 * RESET_ACCEL_M_S2 * dt_s**2:
            self._suspect = True
            self._steps += 1
            self._kick.set()

    @property
    def on_sample(self) -> Callable[[], None] | None:
        return self.inner.on_sample

    @on_sample.setter
    def on_sample(self, hook: Callable[[], None] | None) -> None:
        self.inner.on_sample = hook

    def latest(self) -> PositionSample | None:
        raw = self.inner.latest()
        if raw is not None and raw is not self._raw:
            self._watch_step(raw)
        if self.lost is not None or self._suspect:
            return self._held
        if raw is None or self.offset_ned_m is None:
            return None
        self._held = PositionSample(shifted(raw.pos_ned_m, self.offset_ned_m), raw.vel_ned_m_s,
                                    raw.arrival_s)
        return self._held

    def status(self) -> ap.AutopilotStatus:
        st = self.inner.status()
        ok = self.offset_ned_m is not None and self.lost is None
        return dataclasses.replace(st, global_origin_ok=ok,
                                   local_position_ok=st.local_position_ok and self.lost is None)

    def send_setpoint(self, kind: ap.SetpointKind, pos_ned_m: Vec3, vel_ned_m_s: Vec3,
                      acc_ned_m_s2: Vec3) -> None:
        if self.offset_ned_m is None:
            raise LinkError(NO_GLOBAL_ORIGIN)
        self.inner.send_setpoint(kind, shifted(pos_ned_m, self.offset_ned_m, -1.0),
                                 vel_ned_m_s, acc_ned_m_s2)

    # --- the rest of the Protocol ------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        await self.inner.connect(timeout_s)
        await self.refresh()
        if self.offset_ned_m is None and self.unanswered == 0:
            self.say(f"frame: {NO_GLOBAL_ORIGIN}")
        self._task = asyncio.create_task(self._poll())

    async def set_position_rate(self, rate_hz: float) -> None:
        await self.inner.set_position_rate(rate_hz)

    async def global_origin(self) -> GlobalOrigin | None:
        return await self.inner.global_origin()

    async def arm(self) -> None:
        if self.offset_ned_m is None or self.lost is not None:
            raise ap.AutopilotRefused(f"arm refused: {self.lost or NO_GLOBAL_ORIGIN}")
        await self.inner.arm()

    async def takeoff(self, altitude_m: float) -> None:
        await self.inner.takeoff(altitude_m)

    async def land(self) -> None:
        await self.inner.land()

    async def hold(self) -> None:
        await self.inner.hold()

    async def return_to_launch(self) -> None:
        await self.inner.return_to_launch()

    async def start_offboard(self) -> None:
        await self.inner.start_offboard()

    def link_info(self) -> ap.LinkInfo:
        return self.inner.link_info()

    async def params(self, names: Sequence[str]) -> dict[str, float]:
        return await self.inner.params(names)

    async def health_reasons(self) -> list[str]:
        return await self.inner.health_reasons()

    async def upload_geofence(self, fence: ap.Geofence) -> None:
        """The fence is in WGS-84 already: the same for every frame."""
        await self.inner.upload_geofence(fence)

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self.inner.close()


def _fmt_origin(o: GlobalOrigin) -> str:
    return f"{o.lat_deg:.7f}, {o.lon_deg:.7f}, {o.alt_m:.1f} m"
