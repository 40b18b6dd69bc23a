"""One simulated vehicle, sans-I/O: MAVLink messages in, encoded MAVLink bytes out.

A :class:`Vehicle` owns a :class:`~sitl.physics.Body` (the truth), one
:class:`~sitl.link.Link` per peer (the offboard/companion link and the ground-station link) and
is composed of

* :class:`~sitl.autopilot.Autopilot` — mode machine state, estimate, failsafes, position
  controller, RTL;
* :class:`~sitl.mavlink_io.MavlinkIO` — MAVLink input (dispatch, setpoints, parameters; the
  commands in ``sitl.commands``), STATUSTEXT and acks;
* ``sitl.telemetry`` — the streams and their encoders;
* :class:`~sitl.fence.Geofence` — the uploaded fence (mission protocol) and its breach check.

The fleet (``sitl.fleet``) feeds it received datagrams with :meth:`Vehicle.receive`, advances it
with :meth:`Vehicle.tick`, queues due telemetry with :meth:`Vehicle.telemetry`, and drains
``link.outbox``. Nothing here touches a socket or a clock: times ``now`` are seconds on the
fleet's clock (boot = 0).

Frames: the body lives in the fleet's *shared* local NED frame; the vehicle reports positions
in its own local frame, whose origin is ``origin`` in the shared frame (:meth:`Vehicle.local`,
:meth:`Vehicle.shared`). ``home_lla`` is the latitude/longitude/altitude of the shared origin,
``origin_lla`` that of the vehicle's own origin (its GPS_GLOBAL_ORIGIN, ``sitl.geodesy``);
:meth:`Vehicle.set_origin` moves it as an EKF origin reset does (SET_GPS_GLOBAL_ORIGIN).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass

from . import modes, physics
from .faults import ActiveFaults
from .fence import Geofence
from .fleet_config import DEFAULT_HOME
from .geodesy import GeoRef, ned_to_lla
from .intervals import IntervalHistogram
from .mavlink_io import MavlinkIO
from .modes import Input, State
from .navigator import Autopilot
from .params import ParamTable, default_params
from .peer_link import Link
from .telemetry import gcs_rates, onboard_rates, send_due, send_heartbeat

BATTERY_DRAIN_PCT_S = 100.0 / 1200.0  # 20 minutes of flight when armed


@dataclass
class Counters:
    """Bad or unexpected input, counted (printed at exit, exposed by the fleet)."""

    rx_packets: int = 0
    malformed: int = 0
    foreign_target: int = 0
    unknown_command: int = 0
    rejected_command: int = 0
    bad_setpoint: int = 0
    unsupported_setpoint: int = 0
    bad_param: int = 0
    ignored_message: int = 0
    failsafes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Vehicle:
    """A PX4-like vehicle. Times ``now`` are seconds on the fleet's clock (boot = 0)."""

    def __init__(
        self,
        sysid: int,
        spawn_ne: tuple[float, float],
        origin_ned: physics.Vec3 = (0.0, 0.0, 0.0),
        home_lla: tuple[float, float, float] = DEFAULT_HOME,
        seed: int = 0,
        offboard_loss: str = "hold",
        params: dict[str, float] | None = None,
        attitude_hz: float = 50.0,
        lag_s: float = 0.0,
        pos_noise_m: float = 0.0,
        vel_noise_m_s: float = 0.0,
        wind_m_s2: float = 0.0,
        links: tuple[str, ...] = ("offboard", "gcs"),
        battery_pct: float = 100.0,
    ) -> None:
        self.sysid = sysid
        self.spawn: physics.Vec3 = (spawn_ne[0], spawn_ne[1], 0.0)
        self.home_lla = home_lla  # lat/lon/alt of the shared frame origin
        self.set_origin(origin_ned)
        self.rng = random.Random(seed * 7919 + sysid)
        self.body = physics.Body(pos=[spawn_ne[0], spawn_ne[1], 0.0])
        self.healthy = True
        self.lag_s = lag_s
        self.pos_noise_m = pos_noise_m
        self.vel_noise_m_s = vel_noise_m_s
        self.gust = physics.Gust(sigma_m_s2=wind_m_s2)
        self.faults = ActiveFaults()
        self.counters = Counters()
        self.params = ParamTable(default_params(sysid, offboard_loss), params)
        self.links = [
            Link(n, onboard_rates(attitude_hz) if n == "offboard" else gcs_rates(), sysid)
            for n in links
        ]
        self.battery_pct = battery_pct
        self.now = 0.0
        self.events: list[tuple[float, str]] = []  # (t, text) of mode changes and failsafes
        self.on_statustext: Callable[[int, str], None] | None = None
        #: the fleet's setpoint-interval histogram (:mod:`sitl.intervals`), fed on arrival
        self.setpoint_intervals: IntervalHistogram | None = None
        self.autopilot = Autopilot(self)
        self.io = MavlinkIO(self)
        self.fence = Geofence(self)

    # ---------------------------------------------------------------- frames and params
    def set_origin(self, origin_ned: physics.Vec3) -> None:
        """Put the reported local frame's origin at ``origin_ned`` (shared frame). Like an EKF
        origin reset: reported positions jump, the vehicle does not move (its targets are kept
        in the shared frame), and GPS_GLOBAL_ORIGIN goes out with the next telemetry."""
        self.origin = origin_ned
        self.origin_lla = ned_to_lla(origin_ned, self.home_lla)
        self.geo = GeoRef(self.origin_lla)
        self.origin_pending = True

    def local(self, p: list[float] | physics.Vec3) -> physics.Vec3:
        """Shared-frame point → this vehicle's reported local frame."""
        o = self.origin
        return (p[0] - o[0], p[1] - o[1], p[2] - o[2])

    def shared(self, p: physics.Vec3) -> physics.Vec3:
        """Reported local-frame point → the shared frame."""
        o = self.origin
        return (p[0] + o[0], p[1] + o[1], p[2] + o[2])

    def param(self, name: str) -> float:
        return self.params.value(name)

    # ---------------------------------------------------------------- autopilot state
    @property
    def state(self) -> State:
        return self.autopilot.state

    @property
    def est_pos(self) -> physics.Vec3:
        """Estimated position, reported local frame (what telemetry and control use)."""
        return self.autopilot.est_pos

    @property
    def est_vel(self) -> physics.Vec3:
        return self.autopilot.est_vel

    @property
    def takeoff_alt_m(self) -> float:
        return self.autopilot.takeoff_alt_m

    def setpoints_streaming(self) -> bool:
        return self.autopilot.setpoints_streaming()

    def apply(self, inp: Input) -> modes.Outcome:
        """Run one mode-machine input and perform the entry actions of the new state."""
        return self.autopilot.apply(inp)

    # ---------------------------------------------------------------- MAVLink
    def receive(self, data: bytes, link_index: int) -> None:
        """Parse one datagram from a peer and handle every message in it. Never raises."""
        self.io.receive(data, self.links[link_index])

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """Queue a STATUSTEXT (≤ 50 chars) on one or all links."""
        self.io.statustext(severity, text, link)

    def send_heartbeat(self) -> None:
        send_heartbeat(self)

    def telemetry(self, now: float) -> None:
        """Queue every stream message that is due at ``now`` on every link."""
        send_due(self, now)

    # ---------------------------------------------------------------- simulation
    def tick(self, now: float, dt: float, external_acc: physics.Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Advance the vehicle by ``dt``: failsafes, mode logic, controller, physics."""
        self.now = now
        ap = self.autopilot
        self.fence.check()
        acc, lim = ap.update()
        gust = self.gust.step(self.rng, dt)
        dist = (gust[0] + external_acc[0], gust[1] + external_acc[1],
                gust[2] + external_acc[2])
        armed = ap.state is not State.DISARMED
        physics.step(self.body, acc, dt, lim, armed, self.lag_s, dist)
        ap.after_step(dt)
        if armed:
            self.battery_pct = max(0.0, self.battery_pct - BATTERY_DRAIN_PCT_S * dt)
