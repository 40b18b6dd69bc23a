"""The state of one simulated vehicle, as its parts read and write it.

A :class:`VehicleState` is what the parts of a vehicle share: the truth (``body``), the
parameters, the links and their outboxes, the faults in force, the counters and the events,
the autopilot's reported state (mode, RTL phase, estimate) and the reported local frame. The
parts (``sitl.navigator``, ``sitl.mavlink_io``, ``sitl.mav_commands``, ``sitl.telemetry``,
``sitl.fence``) each take one and never the :class:`~sitl.vehicle.Vehicle` that composes them;
what only the vehicle can do (run a mode-machine input, answer a command once the mode machine
has had its say, route a fence message) they return to it as an intent or a result.

This module imports none of the parts, so none of them depends on another through it.

Frames: the body lives in the fleet's *shared* local NED frame; the vehicle reports positions
in its own local frame, whose origin is ``origin`` in the shared frame (:meth:`local`,
:meth:`shared`). ``home_lla`` is the latitude/longitude/altitude of the shared origin,
``origin_lla`` that of the vehicle's own origin (its GPS_GLOBAL_ORIGIN, ``sitl.geodesy``);
:meth:`set_origin` moves it as an EKF origin reset does (SET_GPS_GLOBAL_ORIGIN).
"""

from __future__ import annotations

import enum
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from . import physics
from .airframe.sensing import Sensing
from .faults import ActiveFaults
from .geodesy import GeoRef, ned_to_lla
from .intervals import IntervalHistogram
from .modes import State
from .params import ParamTable
from .peer_link import Link

LLA = tuple[float, float, float]
ZERO: physics.Vec3 = (0.0, 0.0, 0.0)


class RtlPhase(enum.IntEnum):
    """Where an RTL is: entered, climbing, returning at altitude, descending over home."""

    START = 0
    CLIMB = 1
    RETURN = 2
    DESCEND = 3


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


@dataclass(kw_only=True, eq=False)
class VehicleState:
    """One vehicle's shared state. Times (``now``, events) are seconds on the fleet's clock
    (boot = 0); ``spawn`` and ``body`` are in the shared frame."""

    sysid: int
    spawn: physics.Vec3
    home_lla: LLA  # lat/lon/alt of the shared frame origin
    body: physics.Body
    params: ParamTable
    links: list[Link]
    rng: random.Random
    gust: physics.Gust
    lag_s: float = 0.0
    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    battery_pct: float = 100.0
    #: the position estimate's error model (None: the truth, plus pos/vel noise if set)
    sensing: Sensing | None = None
    rigid_body: bool = False  # the multirotor model moves the body (and its yaw)
    healthy: bool = True
    faults: ActiveFaults = field(default_factory=ActiveFaults)
    counters: Counters = field(default_factory=Counters)
    now: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)  # mode changes, failsafes
    on_statustext: Callable[[int, str], None] | None = None
    #: the fleet's setpoint-interval histogram (:mod:`sitl.intervals`), fed on arrival
    setpoint_intervals: IntervalHistogram | None = None
    # the autopilot's reported state: written by sitl.navigator, read by the other parts
    mode: State = State.DISARMED
    rtl_phase: RtlPhase = RtlPhase.START
    est_pos: physics.Vec3 = ZERO  # estimated position, reported local frame
    est_vel: physics.Vec3 = ZERO
    takeoff_alt_override: float | None = None  # from NAV_TAKEOFF param7, m above home
    # the reported local frame: its origin in the shared frame (see set_origin)
    origin: physics.Vec3 = ZERO
    origin_lla: LLA = field(init=False)
    geo: GeoRef = field(init=False)
    origin_pending: bool = field(init=False)  # GPS_GLOBAL_ORIGIN to go out with telemetry

    def __post_init__(self) -> None:
        self.set_origin(self.origin)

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
