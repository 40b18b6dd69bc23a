"""The swarm's one configuration format: a TOML file, parsed once into frozen, typed objects.

The same file serves ``companion sim``, ``companion run`` (one per drone) and the tools. Every
problem is reported as one line that starts with the dotted key (``control.k_v: …``), and all
of them are reported at once, before anything flies. Per-drone overrides live under
``[drone.<id>]`` and are merged over the shared tables for that drone only (e.g.
``[drone.2.mavlink] url = "serial:///dev/ttyAMA0:921600"``).
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from companion.core.control import Controller, Gains, Limits, validate_gains
from companion.core.curves import Curve, make_curve
from companion.core.frame import CurveFrame
from companion.core.safety import highest_altitude_m, lowest_altitude_m, min_self_separation_m
from companion.errors import ConfigError
from companion.link.zenoh_config import loopback_config

#: The default swarm (``configs/sitl.toml`` in a checkout), found as package data so that it is
#: there in an installed wheel too.
DEFAULT_CONFIG = Path(str(resources.files("companion.defaults").joinpath("sitl.toml")))


def _listy_to_tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_listy_to_tuple)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class SwarmSection(_Model):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] = "sitl"


class CurveSection(_Model):
    type: Literal["circle", "dumbbell", "bernoulli", "gerono"] = "dumbbell"
    radius_m: Positive = 1.5
    centre_ned_m: Vec3 = (0.0, 0.0, -5.0)
    yaw_deg: Finite = 0.0
    pitch_deg: Finite = 0.0
    roll_deg: Finite = 0.0


class ControlSection(_Model):
    rate_hz: Annotated[float, Field(ge=1, le=500)] = 50.0
    phase_rate_rad_s: Finite = 0.2
    k_phi: NonNegative = 2.0
    k_x: Positive = 4.0
    k_v: Positive = 5.0
    feedforward: Literal["exact", "paper"] = "exact"
    setpoint: Literal["acceleration", "velocity", "pva"] = "acceleration"


class LimitsSection(_Model):
    accel_max_m_s2: Positive = 4.0
    speed_max_m_s: Positive = 3.0
    join_speed_m_s: Positive = 1.0
    min_altitude_m: NonNegative = 1.5
    geofence_radius_m: Positive = 50.0
    geofence_max_altitude_m: Positive = 30.0


class SafetySection(_Model):
    min_self_separation_m: Positive = 1.0
    separation_guard_m: Positive = 0.8
    avoid_speed_m_s: Positive = 2.0


class SimSection(_Model):
    agents: Annotated[int, Field(ge=1, le=100_000)] = 10
    duration_s: Positive = 40.0
    seed: int = 1
    start_spread_m: NonNegative = 0.3
    position_noise_m: NonNegative = 0.0
    neighbour_delay_s: NonNegative = 0.0
    log_rate_hz: Positive | None = None


class MavlinkSection(_Model):
    url: str = "udpin://0.0.0.0:{port}"
    base_port: Annotated[int, Field(ge=1, le=65535)] = 14540
    connect_timeout_s: Positive = 20.0
    takeoff_altitude_m: Positive = 2.5


class ZenohSection(_Model):
    config_file: str | None = None
    config: dict[str, Any] | None = None
    lease_ms: Annotated[int, Field(ge=100, le=60_000)] = 500
    port_base: Annotated[int, Field(ge=1024, le=65000)] = 7447


class FlightSection(_Model):
    on_signal: Literal["land", "hold"] = "land"
    neighbour_timeout_s: Positive = 1.0
    position_timeout_s: Positive = 0.5
    shutdown_timeout_s: Positive = 30.0
    formation_duration_s: NonNegative = 0.0  # 0 = fly until told to stop


class LogSection(_Model):
    dir: str = "runs/flight"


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
    drone: dict[str, dict[str, Any]] = {}

    def make_curve(self) -> Curve:
        return make_curve(self.curve.type, self.curve.radius_m)

    def frame(self) -> CurveFrame:
        c = self.curve
        return CurveFrame(c.centre_ned_m, c.yaw_deg, c.pitch_deg, c.roll_deg)

    def gains(self) -> Gains:
        c = self.control
        return Gains(c.k_x, c.k_v, c.k_phi, c.phase_rate_rad_s, c.feedforward)

    def limits_(self) -> Limits:
        return Limits(self.limits.accel_max_m_s2, self.limits.speed_max_m_s)

    def controller(self) -> Controller:
        return Controller(self.make_curve(), self.frame(), self.gains(), self.limits_())


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _describe(err: dict[str, Any]) -> tuple[str, str]:
    loc = list(err["loc"])
    kind = err["type"]
    if loc and isinstance(loc[-1], int):  # an item of a [north, east, down] list
        key = ".".join(str(p) for p in loc[:-1])
        if kind in ("missing", "too_long"):
            return key, "expected a list of 3 numbers [north, east, down]"
        return key, f"item {loc[-1] + 1}: {err['msg']} (got {json.dumps(err.get('input'))})"
    key = ".".join(str(p) for p in loc) or "(top level)"
    if kind == "too_long":
        return key, "expected a list of 3 numbers [north, east, down]"
    if kind == "extra_forbidden":
        return key, "unknown key (check the spelling; see README 'Configuration')"
    if kind == "missing":
        return key, "required key is missing"
    got = err.get("input")
    shown = json.dumps(got, default=str) if not isinstance(got, dict) else "a table"
    return key, f"{err['msg']} (got {shown})"


def _check_semantics(cfg: SwarmConfig) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    c = cfg.control
    try:
        validate_gains(c.k_x, c.k_v, c.k_phi)
    except ValueError as exc:
        problems.append(("control.k_v" if c.k_x > 0 else "control.k_x", str(exc)))
    curve, frame = cfg.make_curve(), cfg.frame()
    sep = min_self_separation_m(curve)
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
    if cfg.sim.log_rate_hz is not None and cfg.sim.log_rate_hz > c.rate_hz:
        problems.append(("sim.log_rate_hz", f"must not exceed control.rate_hz = {c.rate_hz:g}"))
    for drone_id in cfg.drone:
        if not drone_id.isdigit() or int(drone_id) < 1:
            problems.append((f"drone.{drone_id}", "drone tables are named by id ≥ 1: [drone.2]"))
    if not math.isfinite(c.phase_rate_rad_s):
        problems.append(("control.phase_rate_rad_s", "must be finite"))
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
    return parse_config(data, drone_id, overrides)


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
        try:
            return Path(z.config_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError("zenoh.config_file", f"cannot read {z.config_file}: {exc}") from None
    if z.config is not None:
        return json.dumps(z.config)
    return loopback_config(drone_id, z.port_base, lease_ms=z.lease_ms)
