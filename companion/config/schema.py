"""The swarm's one configuration format: a TOML file, parsed once into frozen, typed objects.

The same file serves ``companion sim``, ``companion run`` (one per drone) and the tools. Every
problem is reported as one line that starts with the dotted key (``control.k_v: …``), and all
of them are reported at once, before anything flies. Per-drone overrides live under
``[drone.<id>]`` and are merged over the shared tables for that drone only (e.g.
``[drone.2.mavlink] url = "serial:///dev/ttyAMA0:921600"``).
"""

from __future__ import annotations

import copy
import functools
import json
import math
import re
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from companion.errors import ConfigError
from companion.law.control import Controller, Gains, Limits, validate_gains
from companion.law.curves import Curve, make_curve
from companion.law.frame import CurveFrame
from companion.law.safety import (
    formation_min_separation_m,
    highest_altitude_m,
    lowest_altitude_m,
    min_self_separation_m,
)
from companion.link.swarm.wire import MAX_AGENT_ID
from companion.link.swarm.zenoh_config import DEFAULT_SPAN, Secure, loopback_config, security_blocks

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

#: The default swarm (``configs/sitl.toml`` in a checkout), found as package data so that it is
#: there in an installed wheel too.
DEFAULT_CONFIG = Path(str(resources.files("companion.defaults").joinpath("sitl.toml")))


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
    setpoint: Literal["acceleration", "velocity", "pva"] = "acceleration"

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
    #: What PX4 does with a drone whose companion died (its COM_OBL_RC_ACT): "land" lets the
    #: swarm fly on after ``orphan_timeout_s``; "hold" (PX4's default) lands the swarm then.
    orphan_action: Literal["hold", "land"] = "hold"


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


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _dotted(loc: list[Any]) -> str:
    """``curve.radius_m``; a part that is not a bare TOML key is quoted (``control."a b"``)."""
    parts = [p if isinstance(p, int) or _BARE_KEY.fullmatch(p) else json.dumps(p) for p in loc]
    return ".".join(str(p) for p in parts)


_NED = "[north, east, down]"
_VEC3_NAMES = {"frame.origin": "[lat_deg, lon_deg, alt_m]"}  # the 3-vectors that are not NED


def _describe(err: dict[str, Any]) -> tuple[str, str]:
    loc = list(err["loc"])
    kind = err["type"]
    if loc and isinstance(loc[-1], int):  # an item of a [north, east, down] list
        key = _dotted(loc[:-1])
        if kind in ("missing", "too_long"):
            return key, f"expected a list of 3 numbers {_VEC3_NAMES.get(key, _NED)}"
        return key, f"item {loc[-1] + 1}: {err['msg']} (got {json.dumps(err.get('input'))})"
    key = _dotted(loc) or "(top level)"
    if kind == "too_long":  # a [north, east, down] vector, or a list of ids that is too long
        vec3 = (err.get("ctx") or {}).get("max_length") == 3
        names = _VEC3_NAMES.get(key, _NED)
        return key, f"expected a list of 3 numbers {names}" if vec3 else err["msg"]
    if kind == "extra_forbidden":
        return key, "unknown key (check the spelling; see README 'Configuration')"
    if kind == "missing":
        return key, "required key is missing"
    got = err.get("input")
    shown = json.dumps(got, default=str) if not isinstance(got, dict) else "a table"
    return key, f"{err['msg']} (got {shown})"


@functools.lru_cache(maxsize=64)
def _self_separation_m(curve_type: str, radius_m: float) -> float:
    """:func:`min_self_separation_m` of a named curve, memoised (it compares 720² points)."""
    return min_self_separation_m(make_curve(curve_type, radius_m))


def _check_curve(cfg: SwarmConfig) -> list[tuple[str, str]]:
    """The curve against the safety distance, the lowest altitude and the ceiling."""
    problems: list[tuple[str, str]] = []
    curve, frame = cfg.make_curve(), cfg.curve_frame()
    sep = _self_separation_m(curve.name, curve.radius_m)
    if sep < cfg.safety.min_self_separation_m:
        problems.append((
            "curve.radius_m",
            f"the {curve.name} of radius {curve.radius_m:g} m comes within {sep:.2f} m of itself "
            f"(points ≥ π/2 apart in phase), below safety.min_self_separation_m = "
            f"{cfg.safety.min_self_separation_m:g} m",
        ))
    low = lowest_altitude_m(curve, frame)
    if low < cfg.limits.min_altitude_m:
        problems.append((
            "curve.centre_ned_m",
            f"the curve's lowest point is {low:.2f} m above the origin, below "
            f"limits.min_altitude_m = {cfg.limits.min_altitude_m:g} m (NED: down is positive)",
        ))
    top = highest_altitude_m(curve, frame)
    if top > cfg.limits.geofence_max_altitude_m:
        problems.append(("curve.centre_ned_m", f"the curve's highest point is {top:.2f} m up, "
                         "above limits.geofence_max_altitude_m = "
                         f"{cfg.limits.geofence_max_altitude_m:g} m"))
    return problems


def _check_formation(cfg: SwarmConfig) -> list[tuple[str, str]]:
    """Separation by design: the steady formation of ``swarm.drones`` keeps drones apart."""
    n, want = len(cfg.swarm.drones), cfg.safety.min_separation_m
    if n < 2:
        return []
    curve = cfg.make_curve()
    d = formation_min_separation_m(curve, n)
    if d >= want:
        return []
    fits = math.ceil(curve.radius_m * want / d * 10.0) / 10.0  # distances scale with r_d
    return [("curve.radius_m", f"{n} drones evenly spaced on the {curve.name} of radius "
             f"{curve.radius_m:g} m come {d:.2f} m apart, below safety.min_separation_m = "
             f"{want:g} m; a radius of {fits:g} m would fit")]


def _check_semantics(cfg: SwarmConfig) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    c = cfg.control
    try:
        validate_gains(c.k_x, c.k_v, c.k_phi)
    except ValueError as exc:
        problems.append(("control.k_v" if c.k_x > 0 else "control.k_x", str(exc)))
    problems += _check_curve(cfg)
    sw = cfg.swarm
    problems += _check_formation(cfg)
    if len(set(sw.drones)) != len(sw.drones):
        problems.append(("swarm.drones", "an id appears twice"))
    if sw.min_members is not None and sw.drones and sw.min_members > len(sw.drones):
        problems.append(("swarm.min_members", f"{sw.min_members} is more than the "
                         f"{len(sw.drones)} drones in swarm.drones"))
    ceiling_m = cfg.limits.geofence_max_altitude_m
    if cfg.mavlink.takeoff_altitude_m > ceiling_m:
        problems.append(("mavlink.takeoff_altitude_m",
                         f"must not exceed limits.geofence_max_altitude_m = {ceiling_m:g}"))
    if cfg.frame.mode == "geodetic" and cfg.frame.origin is None:
        problems.append(("frame.origin", "required with frame.mode = \"geodetic\": "
                         "[lat_deg, lon_deg, alt_m] of the swarm's origin (WGS-84, AMSL)"))
    state_period_s = c.state_every_ticks / c.rate_hz
    if cfg.flight.neighbour_timeout_s < STATE_PERIODS_PER_TIMEOUT * state_period_s:
        problems.append(("flight.neighbour_timeout_s", "must be at least "
                         f"{STATE_PERIODS_PER_TIMEOUT} state periods "
                         f"({STATE_PERIODS_PER_TIMEOUT * state_period_s:g} s at "
                         f"control.state_rate_hz = {c.state_rate_hz:g})"))
    if cfg.sim.log_rate_hz is not None and cfg.sim.log_rate_hz > c.rate_hz:
        problems.append(("sim.log_rate_hz", f"must not exceed control.rate_hz = {c.rate_hz:g}"))
    for drone_id in cfg.drone:
        if not drone_id.isdigit() or not 1 <= int(drone_id) <= MAX_AGENT_ID:
            problems.append((f"drone.{drone_id}", "drone tables are named by id "
                             f"1..{MAX_AGENT_ID}: [drone.2]"))
    return problems


def parse_config(
    data: dict[str, Any],
    drone_id: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> SwarmConfig:
    """Validate a parsed TOML document (plus per-drone and command-line overrides)."""
    merged = copy.deepcopy(data)
    if drone_id is not None:
        per_drone = merged.get("drone", {}).get(str(drone_id), {})
        if not isinstance(per_drone, dict):
            raise ConfigError(f"drone.{drone_id}", "must be a table")
        merged = _merge(merged, per_drone)
    if overrides:
        merged = _merge(merged, overrides)
    try:
        cfg = SwarmConfig.model_validate(merged)
    except ValidationError as exc:
        raise ConfigError([_describe(e) for e in exc.errors()]) from None  # type: ignore[arg-type]
    problems = _check_semantics(cfg)
    if problems:
        raise ConfigError(problems)
    return cfg


def load_config(
    path: str | Path | None = None,
    drone_id: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> SwarmConfig:
    """Read and validate a TOML config (default ``configs/sitl.toml``); raise ``ConfigError``."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("(file)", f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(file)", f"{p} is not valid TOML: {exc}") from None
    resolve_relative_paths(data, p.resolve().parent)
    return parse_config(data, drone_id, overrides)


#: Paths in the file that are taken relative to the file's own folder.
RELATIVE_PATHS = (("zenoh", "config_file"), ("zenoh", "router_config_file"),
                  ("security", "keys_dir"))


def resolve_relative_paths(data: dict[str, Any], folder: Path) -> None:
    """Make the file's relative paths (:data:`RELATIVE_PATHS`) absolute from ``folder``."""
    security = data.get("security")
    if isinstance(security, dict):  # the default keys_dir too: "keys" beside the file
        security.setdefault("keys_dir", SecuritySection().keys_dir)
    for section, key in RELATIVE_PATHS:
        table = data.get(section)
        value = table.get(key) if isinstance(table, dict) else None
        if isinstance(value, str) and value and not Path(value).is_absolute():
            table[key] = str(folder / value)  # type: ignore[index]


def set_path(overrides: dict[str, Any], dotted: str, value: Any) -> None:
    """``set_path(d, "sim.agents", 3)`` → ``d["sim"]["agents"] = 3`` (for command-line flags)."""
    *parents, leaf = dotted.split(".")
    node = overrides
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def mavlink_url(cfg: SwarmConfig, drone_id: int) -> str:
    """``mavlink.url`` with ``{port}`` = ``base_port + id − 1`` (PX4 SITL: 14540 + instance)."""
    return cfg.mavlink.url.replace("{port}", str(cfg.mavlink.base_port + drone_id - 1))


def zenoh_json5(cfg: SwarmConfig, drone_id: int | None) -> str:
    """The Zenoh session config: the configured file, the inline table, or the loopback recipe.

    ``drone_id`` ``None`` is a tool (``status``, ``swarm``, the demo's watcher).
    """
    z = cfg.zenoh
    if z.config_file:
        return _secured(_read(z.config_file, "zenoh.config_file"), cfg, drone_id,
                        "zenoh.config_file")
    if z.config is not None:
        return _secured(json.dumps(z.config), cfg, drone_id, "zenoh.config")
    return loopback_config(drone_id, z.port_base, lease_ms=z.lease_ms,
                           secure=secure_session(cfg, drone_id, verify_names=True))


def _read(path: str, key: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(key, f"cannot read {path}: {exc}") from None


def router_json5(cfg: SwarmConfig, listen: Sequence[str] = ()) -> str:
    """The session config of ``companion router``: ``zenoh.router_config_file`` (mode
    ``router``) with its listen endpoints replaced by ``listen`` if given, secured like
    :func:`zenoh_json5` but with ``security.router``'s certificate and the router's access
    control (:func:`~companion.link.swarm.zenoh_config.security_blocks` with ``router=True``)."""
    key = "zenoh.router_config_file"
    if not cfg.zenoh.router_config_file:
        raise ConfigError(key, "companion router needs a Zenoh JSON5 file in mode \"router\" "
                          "(e.g. configs/zenoh/field-router.json5)")
    import zenoh

    try:
        zc = zenoh.Config.from_json5(_read(cfg.zenoh.router_config_file, key))
        mode = json.loads(zc.get_json("mode") or "null")
    except (zenoh.ZError, ValueError) as exc:
        raise ConfigError(key, f"not a valid Zenoh config: {exc}") from None
    if mode != "router":
        raise ConfigError(key, f"mode must be \"router\", got {json.dumps(mode)}")
    if listen:
        try:
            zc.insert_json5("listen/endpoints", json.dumps(list(listen)))
        except zenoh.ZError as exc:
            raise ConfigError("--listen", f"{', '.join(listen)}: {exc}") from None
    return _secured(str(zc), cfg, None, key, router=True)


def secure_session(cfg: SwarmConfig, drone_id: int | None, verify_names: bool,
                   router: bool = False) -> Secure | None:
    """The ``mtls`` profile's part of a session's config (``None`` with ``profile = "none"``).

    Drones present ``drone-<id>``, tools ``security.operator``, the router (``router``)
    ``security.router``; every file must be there.
    """
    sec = cfg.security
    if sec.profile == "none":
        return None
    if router and sec.router is None:
        raise ConfigError("security.router", "companion router needs the router's certificate "
                          "name (make it with 'companion keys --routers NAME')")
    cn = (sec.router if router else None) or (
        sec.operator if drone_id is None else f"drone-{drone_id}")
    keys = Path(sec.keys_dir)
    missing = [f for f in ("ca.pem", f"{cn}.pem", f"{cn}.key") if not (keys / f).is_file()]
    if missing:
        raise ConfigError("security.keys_dir", f"{keys} lacks {', '.join(missing)} (make them "
                          "with 'companion keys', see README 'Security')")
    return Secure(str(keys.resolve()), cn, cfg.swarm.name, cfg.swarm.drone_ids(),
                  sec.operators, verify_names, router_cn=None if router else sec.router)


def _secured(json5: str, cfg: SwarmConfig, drone_id: int | None, key: str,
             router: bool = False) -> str:
    """A user's Zenoh config with the ``mtls`` profile's TLS and access control put in.

    Its endpoints must be ``tls/`` (no plain listener may stay open); peer names are not
    verified against the addresses dialled (field addresses are in no certificate).
    """
    sec = secure_session(cfg, drone_id, verify_names=False, router=router)
    if sec is None:
        return json5
    import zenoh

    try:
        zc = zenoh.Config.from_json5(json5)
        mode = json.loads(zc.get_json("mode") or '"peer"')
        endpoints = [e for path in ("listen/endpoints", "connect/endpoints")
                     for e in _per_mode(json.loads(zc.get_json(path) or "[]"), mode)]
    except (zenoh.ZError, ValueError) as exc:
        raise ConfigError(key, f"not a valid Zenoh config: {exc}") from None
    plain = [e for e in endpoints if not str(e).startswith("tls/")]
    if plain:
        raise ConfigError(key, f"security.profile = \"mtls\" needs tls/ endpoints only, got "
                          f"{', '.join(map(str, plain))}")
    tls, acl = security_blocks(sec, drone_id, router=router)
    zc.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    zc.insert_json5("transport/link/tls", json.dumps(tls))
    zc.insert_json5("access_control", json.dumps(acl))
    return str(zc)


def _per_mode(value: Any, mode: str) -> list[Any]:
    """Zenoh endpoint lists are a list, or a table by mode (its defaults: ``{peer: [...]}``)."""
    if isinstance(value, dict):
        value = value.get(mode) or []
    return list(value) if isinstance(value, list) else []
