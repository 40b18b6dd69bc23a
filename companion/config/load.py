"""Loading the swarm's TOML: merge the per-drone and command-line overrides, validate into a
:class:`~companion.config.schema.SwarmConfig`, then check what no single key can say (the curve
against the safety distances and the ceiling, the formation's spacing, the gains' stability).
Every problem is one line that names its key (:class:`~companion.errors.ConfigError`).
"""

from __future__ import annotations

import copy
import functools
import json
import math
import re
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from companion.config.schema import STATE_PERIODS_PER_TIMEOUT, SecuritySection, SwarmConfig
from companion.errors import ConfigError
from companion.law.control import validate_gains
from companion.law.curves import make_curve
from companion.law.safety import (
    formation_min_separation_m,
    highest_altitude_m,
    lowest_altitude_m,
    min_self_separation_m,
)
from companion.link.swarm.wire import MAX_AGENT_ID

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

#: The default swarm (``configs/sitl.toml`` in a checkout), found as package data so that it is
#: there in an installed wheel too.
DEFAULT_CONFIG = Path(str(resources.files("companion.defaults").joinpath("sitl.toml")))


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


def curve_problems(cfg: SwarmConfig) -> list[tuple[str, str]]:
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


def formation_problems(cfg: SwarmConfig) -> list[tuple[str, str]]:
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
    problems += curve_problems(cfg)
    sw = cfg.swarm
    problems += formation_problems(cfg)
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
    sec = cfg.security
    if sec.router is not None and sec.router in (sec.operator, *sec.operators):
        problems.append(("security.router", f"{sec.router!r} is an operator's certificate "
                         "(security.operator, security.operators); the router needs its own: "
                         "companion keys --routers NAME"))
    problems += _topology_problems(cfg)
    for drone_id in cfg.drone:
        if not drone_id.isdigit() or not 1 <= int(drone_id) <= MAX_AGENT_ID:
            problems.append((f"drone.{drone_id}", "drone tables are named by id "
                             f"1..{MAX_AGENT_ID}: [drone.2]"))
    return problems


def _topology_problems(cfg: SwarmConfig) -> list[tuple[str, str]]:
    """``zenoh.routers`` belongs to the loopback router recipe; its routers need a certificate
    under ``mtls``."""
    z, sec = cfg.zenoh, cfg.security
    problems: list[tuple[str, str]] = []
    if z.routers > 1 and z.topology != "router":
        problems.append(("zenoh.routers", "needs zenoh.topology = \"router\""))
    elif z.routers > 1 and (z.config_file or z.config is not None):
        problems.append(("zenoh.routers", "is for the loopback recipe; with zenoh.config_file "
                         "the routers are in the Zenoh files (docs: Several routers)"))
    if z.topology == "router" and sec.profile == "mtls" and sec.router is None:
        problems.append(("security.router", "zenoh.topology = \"router\" with mtls needs the "
                         "router's certificate name (companion keys --routers router)"))
    return problems


def parse_config(
    data: dict[str, Any],
    drone_id: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> SwarmConfig:
    """Validate a parsed TOML document (plus per-drone and command-line overrides): the shared
    tables, then every ``[drone.<id>]`` table over them (a problem there named by its whole
    path, ``drone.2.mavlink.ulr``, whichever drone is loading), then the semantics for
    ``drone_id``."""
    shared = _merge(copy.deepcopy(data), overrides) if overrides else copy.deepcopy(data)
    try:
        cfg = SwarmConfig.model_validate(shared)
    except ValidationError as exc:
        raise ConfigError([_describe(e) for e in exc.errors()]) from None  # type: ignore[arg-type]
    per_drone_problems: list[tuple[str, str]] = []
    for key, table in (data.get("drone") or {}).items():
        if not (isinstance(table, dict) and key.isdigit()):
            continue  # not a drone table: _check_semantics says so
        merged = _merge(_merge(copy.deepcopy(data), table), overrides or {})
        try:
            mine = SwarmConfig.model_validate(merged)
        except ValidationError as exc:
            described = [_describe(e) for e in exc.errors()]  # type: ignore[arg-type]
            per_drone_problems += [(f"drone.{key}.{k}", m) for k, m in described]
            continue
        if drone_id is not None and key == str(drone_id):
            cfg = mine
    if per_drone_problems:
        raise ConfigError(per_drone_problems)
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
