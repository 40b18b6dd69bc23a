"""An in-memory autopilot for unit tests of the drone shell: a PX4-ish double integrator.

Time is explicit: :meth:`FakeAutopilot.step` advances the vehicle by ``dt``; the test drives it
(hook it to a :class:`~companion.testing.manual_clock.ManualClock` with ``clock.on_advance``).
It copies the PX4 behaviour the companion relies on — takeoff climbs and holds, OFFBOARD needs a
setpoint first and falls back to Hold when setpoints stop for ``offboard_loss_s``, land descends
and disarms on touchdown — and can be told to fail: refuse a command, stop sending position,
drop the link, or answer slowly (``delay_s`` per command name, waited with ``sleep``, e.g. the
manual clock's). The failure modes of a real MAVLink port: no heartbeat (``link_up`` off), a
heartbeat only (``answers`` off: no read is ever answered; with ``position_frozen``, no
position either), slow answers (``answer_delay_s`` on every read) and a port another program
holds (``port_taken``: connecting fails at once). For preflight it answers PX4 parameters
(:data:`PX4_DEFAULTS`, change ``param_values``), reports ``battery_pct``, ``gps_fix``,
``eph_m``/``epv_m``, ``armable`` and ``reasons`` as told, and keeps every geofence uploaded
(``fences``; refuse ``"geofence"`` to play a refusal).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

from companion.errors import LinkError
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

#: The PX4 parameters the fake answers, at PX4's (and the bundled SITL's) values.
PX4_DEFAULTS: dict[str, float] = {
    "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0, "MPC_XY_VEL_MAX": 12.0,
    "MPC_ACC_HOR_MAX": 5.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
    "GF_ACTION": 2.0, "GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0,
}


@dataclass
class FakeAutopilot:
    """See the module docstring. ``now_s`` is the fake's clock (the test's monotonic time)."""

    home_ned_m: Vec3 = (0.0, 0.0, 0.0)
    takeoff_speed_m_s: float = 2.0
    land_speed_m_s: float = 1.0
    offboard_loss_s: float = 1.0
    offboard_loss_mode: str = "HOLD"  # PX4's COM_OBL_RC_ACT: "HOLD" (default) or "LAND"
    now_s: float = 0.0
    refuse: set[str] = field(default_factory=set)  # command names to refuse
    delay_s: dict[str, float] = field(default_factory=dict)  # command name → answer time
    sleep: Callable[[float], Awaitable[None]] | None = None
    position_frozen: bool = False
    link_up: bool = True
    #: ``False``: parameters, health, the origin and the fence upload are never answered
    answers: bool = True
    answer_delay_s: float = 0.0  # every read's answer time (with ``sleep``, else asyncio's)
    port_taken: bool = False
    connected_: bool = False
    setpoints_sent: int = 0
    #: What :meth:`global_origin` answers (``None``: no GPS fix yet); ``origin_answers``
    #: ``False``: it does not answer at all (``LinkError``, as a lost request).
    origin: GlobalOrigin | None = None
    origin_answers: bool = True
    battery_pct: float = 100.0
    gps_fix: int = 3
    #: the reported accuracy (m, 1 σ; NaN: none), as the bundled SITL without ``--sensing``
    #: reports its truth; a test degrades it mid-flight by setting it
    eph_m: float = 0.001
    epv_m: float = 0.001
    armable: bool = True
    reasons: list[str] = field(default_factory=list)  # what health_reasons() answers
    param_values: dict[str, float] = field(default_factory=lambda: dict(PX4_DEFAULTS))
    fences: list[Geofence] = field(default_factory=list)  # every fence uploaded, in order
    on_sample: Callable[[], None] | None = None  # the Protocol's: called on each new sample
    #: ``False``: no sample at each ``step``; the test calls :meth:`publish` on a schedule
    samples_on_step: bool = True

    def __post_init__(self) -> None:
        if self.offboard_loss_mode == "LAND":  # PX4's COM_OBL_RC_ACT as it flies it: 4 Land
            self.param_values["COM_OBL_RC_ACT"] = 4.0
        self.pos = list(self.home_ned_m)
        self.vel = [0.0, 0.0, 0.0]
        self.mode = "READY"
        self.armed = False
        self.in_air = False
        self.takeoff_alt_m = 2.5
        self._sp: tuple[SetpointKind, Vec3, Vec3, Vec3] | None = None
        self._sp_time = -math.inf
        self._sample: PositionSample | None = None
        self.rate_hz = 30.0
        self.calls: list[str] = []  # command names, in the order they were called

    # --- the test's handle --------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the vehicle by ``dt`` seconds and publish a position sample."""
        self.now_s += dt
        p, v = self.pos, self.vel
        if self.mode == "OFFBOARD" and self.now_s - self._sp_time > self.offboard_loss_s:
            self.mode = self.offboard_loss_mode
        acc = [0.0, 0.0, 0.0]
        if self.mode == "OFFBOARD" and self._sp is not None:
            kind, sp_p, sp_v, sp_a = self._sp
            if kind == "acceleration":
                acc = list(sp_a)
            elif kind == "velocity":
                acc = [4.0 * (sp_v[k] - v[k]) for k in range(3)]
            else:
                acc = [sp_a[k] + 4.0 * (sp_p[k] - p[k]) + 4.0 * (sp_v[k] - v[k]) for k in range(3)]
        elif self.mode == "TAKEOFF":
            target = self.home_ned_m[2] - self.takeoff_alt_m
            v[:] = [0.0, 0.0, -self.takeoff_speed_m_s]
            if p[2] + v[2] * dt <= target:
                p[2], v[2], self.mode = target, 0.0, "HOLD"
        elif self.mode == "LAND":
            v[:] = [0.0, 0.0, self.land_speed_m_s]
        elif self.mode in ("HOLD", "RETURN_TO_LAUNCH"):
            v[:] = [0.0, 0.0, 0.0]
            if self.mode == "RETURN_TO_LAUNCH":
                p[0], p[1] = self.home_ned_m[0], self.home_ned_m[1]
                self.mode = "LAND"
        if self.armed:
            for k in range(3):
                p[k] += v[k] * dt + 0.5 * acc[k] * dt * dt
                v[k] += acc[k] * dt
        ground = self.home_ned_m[2]
        if p[2] >= ground:
            p[2], v[2] = ground, min(v[2], 0.0)
            if self.mode == "LAND" and self.armed:
                self.armed, self.in_air, self.mode = False, False, "READY"
        else:
            self.in_air = self.armed
        if self.samples_on_step:
            self.publish()

    def publish(self) -> None:
        """Publish a position sample of the vehicle now (unless frozen or cut), as a real
        autopilot's stream does; ``step`` calls it unless ``samples_on_step`` is off."""
        if not self.position_frozen and self.link_up:
            self._sample = PositionSample(tuple(self.pos), tuple(self.vel),  # type: ignore[arg-type]
                                          self.now_s)
            if self.on_sample is not None:
                self.on_sample()

    # --- the Protocol -------------------------------------------------------------------
    async def _answer(self) -> None:
        """A read's wait: ``answer_delay_s``, or forever when the autopilot ``answers`` not."""
        if not self.answers:
            await asyncio.Event().wait()  # the caller's timeout ends it
        if self.answer_delay_s > 0.0:
            await (self.sleep or asyncio.sleep)(self.answer_delay_s)

    async def connect(self, timeout_s: float) -> None:
        if self.port_taken:
            raise LinkError("cannot open MAVLink connection fake://: [Errno 98] Address "
                            "already in use (fake)")
        if not self.link_up:
            raise LinkError(f"no autopilot heartbeat within {timeout_s:g} s (fake)")
        self.connected_ = True
        self.step(0.0)

    async def set_position_rate(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz

    def latest(self) -> PositionSample | None:
        return self._sample

    def status(self) -> AutopilotStatus:
        return AutopilotStatus(connected=self.connected_ and self.link_up, armed=self.armed,
                               in_air=self.in_air,
                               flight_mode=self.mode, armable=self.armable, local_position_ok=True,
                               battery_pct=self.battery_pct,
                               gps_fix=self.gps_fix, eph_m=self.eph_m, epv_m=self.epv_m)

    def link_info(self) -> LinkInfo:
        return LinkInfo("fake://", 1, "fake" if self.connected_ else None)

    async def params(self, names: Sequence[str]) -> dict[str, float]:
        await self._answer()
        if not self.link_up:
            raise LinkError("parameters: autopilot link down (fake)")
        return {n: self.param_values[n] for n in names if n in self.param_values}

    async def health_reasons(self) -> list[str]:
        await self._answer()
        return list(self.reasons) if self.link_up else []

    async def upload_geofence(self, fence: Geofence) -> None:
        """Not in ``calls`` (they list the flight's commands); refuse ``"geofence"``."""
        await self._answer()
        if not self.link_up:
            raise LinkError("geofence upload: autopilot link down (fake)")
        if "geofence" in self.refuse:
            raise AutopilotRefused("geofence upload refused by the autopilot (fake)")
        self.fences.append(fence)
        if fence.max_above_home_m is not None:
            self.param_values["GF_MAX_VER_DIST"] = fence.max_above_home_m

    async def global_origin(self) -> GlobalOrigin | None:
        await self._answer()
        if not (self.link_up and self.origin_answers):
            raise LinkError("GPS global origin not answered (fake)")
        return self.origin

    def move_origin(self, origin: GlobalOrigin, shift_ned_m: Vec3) -> None:
        """An EKF origin reset: the new origin, and the estimate shifted by ``shift_ned_m``
        (the vehicle itself does not move; its local coordinates do, as PX4's do)."""
        self.origin = origin
        for k in range(3):
            self.pos[k] += shift_ned_m[k]
        h = self.home_ned_m
        self.home_ned_m = (h[0] + shift_ned_m[0], h[1] + shift_ned_m[1], h[2] + shift_ned_m[2])

    async def _check(self, what: str) -> None:
        self.calls.append(what)
        delay = self.delay_s.get(what, 0.0)
        if delay > 0.0 and self.sleep is not None:
            await self.sleep(delay)
        if not self.link_up:
            raise LinkError(f"{what}: autopilot link down (fake)")
        if what in self.refuse:
            raise AutopilotRefused(f"{what} refused by the autopilot (fake)")

    async def arm(self) -> None:
        await self._check("arm")
        if self.in_air:
            raise AutopilotRefused("arm refused: in the air")
        self.armed = True

    async def takeoff(self, altitude_m: float) -> None:
        await self._check("takeoff")
        if not self.armed:
            raise AutopilotRefused("takeoff refused: not armed")
        self.takeoff_alt_m = altitude_m
        self.mode = "TAKEOFF"

    async def land(self) -> None:
        await self._check("land")
        self.mode = "LAND"

    async def hold(self) -> None:
        await self._check("hold")
        self.mode = "HOLD"

    async def return_to_launch(self) -> None:
        await self._check("return")
        self.mode = "RETURN_TO_LAUNCH"

    async def start_offboard(self) -> None:
        await self._check("start_offboard")
        if self._sp is None or self.now_s - self._sp_time > self.offboard_loss_s:
            raise AutopilotRefused("offboard refused: no setpoint stream")
        self.mode = "OFFBOARD"

    def send_setpoint(self, kind: SetpointKind, pos_ned_m: Vec3, vel_ned_m_s: Vec3,
                      acc_ned_m_s2: Vec3) -> None:
        if not all(math.isfinite(x) for x in (*pos_ned_m, *vel_ned_m_s, *acc_ned_m_s2)):
            raise ValueError("refusing to send a non-finite setpoint (fake)")  # as MAVSDK's
        if not self.link_up:
            return
        self._sp = (kind, pos_ned_m, vel_ned_m_s, acc_ned_m_s2)
        self._sp_time = self.now_s
        self.setpoints_sent += 1

    async def close(self) -> None:
        self.connected_ = False
