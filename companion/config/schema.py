"""The swarm's one configuration format: a TOML file, parsed once into frozen, typed objects.

The same file serves ``companion sim``, ``companion run`` (one per drone) and the tools. Every
problem is reported as one line that starts with the dotted key (``control.k_v: …``), and all
of them are reported at once, before anything flies. Per-drone overrides live under
``[drone.<id>]`` and are merged over the shared tables for that drone only (e.g.
``[drone.2.mavlink] url = "serial:///dev/ttyAMA0:921600"``).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from companion.law.control import Controller, Gains, Limits
from companion.law.curves import Curve, make_curve
from companion.law.frame import CurveFrame
from companion.link.swarm.wire import MAX_AGENT_ID
from companion.link.swarm.zenoh_config import DEFAULT_SPAN


def _listy_to_tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


# Every number in the file has a finite, physically sensible range (README "Configuration",
# table "Bounds"); NaN and ±inf are refused everywhere (``allow_inf_nan=False`` on every model).
MAX_SPEED_M_S = 20.0
MAX_ACCEL_M_S2 = 20.0
MAX_ALTITUDE_M = 500.0
MAX_DISTANCE_M = 10_000.0
MAX_TIMEOUT_S = 600.0
MAX_FLIGHT_S = 3600.0
#: ``flight.neighbour_timeout_s`` spans at least this many of the state's periods.
STATE_PERIODS_PER_TIMEOUT = 4
MAX_SEED = 2**32 - 1  # numpy's SeedSequence takes 0 .. 2**32 - 1 as one word

Coord = Annotated[float, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)]
Vec3 = Annotated[tuple[Coord, Coord, Coord], BeforeValidator(_listy_to_tuple)]
Angle = Annotated[float, Field(ge=-360, le=360)]
Speed = Annotated[float, Field(gt=0, le=MAX_SPEED_M_S)]
Accel = Annotated[float, Field(gt=0, le=MAX_ACCEL_M_S2)]
Altitude = Annotated[float, Field(gt=0, le=MAX_ALTITUDE_M)]
Timeout = Annotated[float, Field(gt=0, le=MAX_TIMEOUT_S)]
Gain = Annotated[float, Field(gt=0, le=100)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class SwarmSection(_Model):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] = "sitl"
    #: The drone ids of the swarm (e.g. ``[1, 2, 3, 4, 5]``); empty: ids 1..16 may fly.
    drones: Annotated[tuple[Annotated[int, Field(ge=1, le=MAX_AGENT_ID)], ...],
                      BeforeValidator(_listy_to_tuple), Field(max_length=1000)] = ()

    #: Fewest live members (itself included) a drone must see to take off; unset: all of
    #: ``drones`` (1 when ``drones`` is empty).
    min_members: Annotated[int, Field(ge=1, le=1000)] | None = None

    def drone_ids(self) -> tuple[int, ...]:
        return self.drones or tuple(range(1, DEFAULT_SPAN + 1))

    def members_needed(self) -> int:
        return self.min_members or max(1, len(self.drones))


class CurveSection(_Model):
    type: Literal["circle", "dumbbell", "bernoulli", "gerono"] = "dumbbell"
    radius_m: Annotated[float, Field(gt=0, le=500)] = 1.5
    centre_ned_m: Vec3 = (0.0, 0.0, -5.0)
    yaw_deg: Angle = 0.0
    pitch_deg: Angle = 0.0
    roll_deg: Angle = 0.0


class ControlSection(_Model):
    rate_hz: Annotated[float, Field(ge=1, le=500)] = 50.0
    #: The state goes to the ring neighbours on every k-th tick, k = round(rate_hz / this).
    state_rate_hz: Annotated[float, Field(ge=1, le=500)] = 10.0
    phase_rate_rad_s: Annotated[float, Field(ge=-10, le=10)] = 0.2
    k_phi: Annotated[float, Field(ge=0, le=100)] = 2.0
    k_x: Gain = 4.0
    k_v: Gain = 5.0
    feedforward: Literal["exact", "paper"] = "exact"
    setpoint: Literal["acceleration", "velocity", "pva"] = "pva"

    @property
    def state_every_ticks(self) -> int:
        """The state goes to the ring neighbours on every this many ticks (at most every one):
        they extrapolate its phase by its rate, and a change goes out in the roster at once."""
        return max(1, round(self.rate_hz / self.state_rate_hz))


class LimitsSection(_Model):
    accel_max_m_s2: Accel = 4.0
    speed_max_m_s: Speed = 3.0
    join_speed_m_s: Speed = 1.0
    min_altitude_m: Annotated[float, Field(ge=0, le=MAX_ALTITUDE_M)] = 1.5
    geofence_radius_m: Annotated[float, Field(gt=0, le=MAX_DISTANCE_M)] = 50.0
    geofence_max_altitude_m: Altitude = 30.0


class SafetySection(_Model):
    min_self_separation_m: Annotated[float, Field(gt=0, le=100)] = 1.0
    separation_guard_m: Annotated[float, Field(gt=0, le=100)] = 0.8
    avoid_speed_m_s: Speed = 2.0
    #: No two drones of the steady formation of ``swarm.drones`` may come closer than this.
    min_separation_m: Annotated[float, Field(gt=0, le=100)] = 1.0
    #: An airborne drone lost from the swarm is an obstacle for this long (README "Faults").
    orphan_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 20.0
    #: Unset: each drone's orphan is planned by what its own PX4 does (its COM_OBL_RC_ACT,
    #: announced: drone/orphan_plan.py). Set, a bound every vehicle must satisfy: preflight
    #: fails on a COM_OBL_RC_ACT that does not "land" (4) or "hold" (5) accordingly.
    orphan_action: Literal["hold", "land"] | None = None


class SimSection(_Model):
    agents: Annotated[int, Field(ge=1, le=100_000)] = 10
    duration_s: Annotated[float, Field(gt=0, le=MAX_FLIGHT_S)] = 40.0
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = 1
    start_spread_m: Annotated[float, Field(ge=0, le=100)] = 0.3
    position_noise_m: Annotated[float, Field(ge=0, le=10)] = 0.0
    neighbour_delay_s: Annotated[float, Field(ge=0, le=10)] = 0.0
    log_rate_hz: Annotated[float, Field(gt=0, le=500)] | None = None


#: A MAVSDK connection URL to forward the autopilot's MAVLink to (a ground station).
ForwardUrl = Annotated[str, Field(pattern=r"^(udpin|udpout|tcpin|tcpout|serial)://[^\s]+$",
                                  max_length=256)]


class MavlinkSection(_Model):
    url: str = "udpin://127.0.0.1:{port}"
    #: Forward the autopilot's MAVLink both ways to this ground station (QGroundControl,
    #: MAVProxy), e.g. ``udpout://192.168.1.10:14550``; unset: no forwarding.
    forward_url: ForwardUrl | None = None
    #: The autopilot's MAVLink system id to pin (unset: the first autopilot heard).
    system_id: Annotated[int, Field(ge=1, le=255)] | None = None
    base_port: Annotated[int, Field(ge=1, le=65535)] = 14540
    connect_timeout_s: Timeout = 20.0
    takeoff_altitude_m: Altitude = 2.5


class ZenohSection(_Model):
    config_file: str | None = None
    config: dict[str, Any] | None = None
    #: The Zenoh JSON5 file of ``companion router`` (mode "router", on the ground station).
    router_config_file: str | None = None
    lease_ms: Annotated[int, Field(ge=100, le=60_000)] = 500
    port_base: Annotated[int, Field(ge=1024, le=65000)] = 7447
    #: The loopback recipe's shape (no ``config_file``): ``mesh`` = every drone a peer of every
    #: other; ``router`` = every drone and tool a client of ``companion router`` on
    #: ``port_base + 0`` (docs "Swarm link", "Mesh or router").
    topology: Literal["mesh", "router"] = "mesh"
    #: Loopback routers, linked (topology ``router``): router k listens on ``port_base + k``.
    routers: Annotated[int, Field(ge=1, le=16)] = 1


class FlightSection(_Model):
    on_signal: Literal["land", "hold"] = "land"
    neighbour_timeout_s: Annotated[float, Field(gt=0, le=60)] = 1.0
    position_timeout_s: Annotated[float, Field(gt=0, le=5)] = 0.5
    shutdown_timeout_s: Timeout = 30.0
    formation_duration_s: Annotated[float, Field(ge=0, le=MAX_FLIGHT_S)] = 0.0  # 0 = until told


class LogSection(_Model):
    dir: str = "runs/flight"


def _not_a_drone(name: str) -> str:
    if name.startswith("drone-"):
        raise ValueError("operator names must not start with 'drone-' (drones' certificates)")
    return name


OperatorName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$"),
                         AfterValidator(_not_a_drone)]


class SecuritySection(_Model):
    """``profile = "mtls"``: every Zenoh link is mutual TLS against the swarm's CA, with access
    control by certificate name (see README "Security"); ``keys_dir`` holds what
    ``companion keys`` made (relative to the config file); ``operator`` is the certificate the
    tools (``swarm``, ``status``, the demo) use."""

    profile: Literal["none", "mtls"] = "none"
    keys_dir: str = "keys"
    operator: OperatorName = "operator"
    #: Certificate names that may command the drones (Zenoh access control).
    operators: Annotated[tuple[OperatorName, ...], BeforeValidator(_listy_to_tuple),
                         Field(min_length=1, max_length=64)] = ("operator",)
    #: The certificate of ``companion router`` when the drones are its clients: it enforces
    #: the per-drone rules, and drones and tools take what it forwards (README "Field
    #: networks"). Unset in a peer mesh.
    router: OperatorName | None = None


LatLonAlt = Annotated[tuple[Annotated[float, Field(ge=-90, le=90)],
                            Annotated[float, Field(ge=-180, le=180)],
                            Annotated[float, Field(ge=-1000, le=MAX_DISTANCE_M)]],
                      BeforeValidator(_listy_to_tuple)]


class FrameSection(_Model):
    """The swarm frame (README "Frames, clocks and networks"): ``local`` = every drone's local
    NED shares one origin (motion capture, the SITL's ``--local-origin shared``); ``geodetic``
    = each drone converts its own local NED to the NED frame at ``origin`` (GPS: PX4 starts
    every vehicle at its own EKF origin)."""

    mode: Literal["local", "geodetic"] = "local"
    #: ``[lat_deg, lon_deg, alt_m]`` of the swarm frame's origin, WGS-84, altitude AMSL.
    origin: LatLonAlt | None = None


class SwarmConfig(_Model):
    """The whole file. Build the controller with :meth:`controller`."""

    swarm: SwarmSection = SwarmSection()
    curve: CurveSection = CurveSection()
    control: ControlSection = ControlSection()
    limits: LimitsSection = LimitsSection()
    safety: SafetySection = SafetySection()
    sim: SimSection = SimSection()
    mavlink: MavlinkSection = MavlinkSection()
    zenoh: ZenohSection = ZenohSection()
    flight: FlightSection = FlightSection()
    log: LogSection = LogSection()
    security: SecuritySection = SecuritySection()
    frame: FrameSection = FrameSection()
    drone: dict[str, dict[str, Any]] = {}

    def make_curve(self) -> Curve:
        return make_curve(self.curve.type, self.curve.radius_m)

    def curve_frame(self) -> CurveFrame:
        c = self.curve
        return CurveFrame(c.centre_ned_m, c.yaw_deg, c.pitch_deg, c.roll_deg)

    def gains(self) -> Gains:
        c = self.control
        return Gains(c.k_x, c.k_v, c.k_phi, c.phase_rate_rad_s, c.feedforward)

    def limits_(self) -> Limits:
        return Limits(self.limits.accel_max_m_s2, self.limits.speed_max_m_s)

    def controller(self) -> Controller:
        return Controller(self.make_curve(), self.curve_frame(), self.gains(), self.limits_())
