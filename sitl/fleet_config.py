"""Fleet configuration: parsed and validated once into a frozen :class:`FleetConfig`.

Sources, later ones win: defaults → ``--config FILE`` (TOML) → command-line flags.

Errors are the SITL's own :class:`ConfigError` (the SITL never imports the companion): every
problem found is reported at once, one ``key: message`` line each, where the key is the field /
TOML key (``count``, ``spawn``, …) or the flag (``--home``) at fault.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from . import airframe_config
from . import faults as faults_mod
from .airframe_config import AirframeConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

__all__ = ["DEFAULT_HOME", "ConfigError", "FleetConfig", "from_args", "from_toml", "validate"]

class ConfigError(Exception):
    """A fleet configuration value is missing, of the wrong type or out of range.

    ``problems`` is one ``(key, message)`` per problem; ``str(err)`` is one line per problem,
    each starting with the key, e.g. ``count: must be 1..250, got 0``.
    """

    def __init__(self, problems: list[tuple[str, str]] | str, message: str | None = None):
        if isinstance(problems, str):
            problems = [(problems, message or "invalid value")]
        self.problems = problems
        super().__init__("\n".join(f"{key}: {msg}" for key, msg in problems))


DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL default home (Zurich): lat, lon, alt m
MAX_VEHICLES = 250
SPAWN_NORTH_M = -5.0
SPAWN_SPACING_M = 2.5
SPAWN_ROW = 5
MIN_SPAWN_SEPARATION_M = 1.0
PHYSICS_HZ_RANGE = (20.0, 2000.0)
NON_NEGATIVE = ("lag_s", "pos_noise_m", "vel_noise_m_s", "wind_m_s2", "downwash_radius_m",
                "downwash_m_s2")

Problems = list[tuple[str, str]]


@dataclass(frozen=True)
class FleetConfig:
    """Everything a fleet needs. Ports: vehicle i (0-based) sends to ``base_port + i``."""

    count: int = 3
    base_port: int = 14540
    gcs_port: int = 14550  # 0 disables the ground-station link
    host: str = "127.0.0.1"
    spawn: tuple[tuple[float, float], ...] = ()  # (north, east) m; empty = default grid
    local_origin: str = "shared"  # or "spawn"
    home: tuple[float, float, float] = DEFAULT_HOME  # lat deg, lon deg, alt m AMSL
    seed: int = 0
    offboard_loss: str = "hold"  # or "land"
    physics_hz: float = 200.0
    truth_log: str | None = None
    truth_hz: float = 20.0
    ulog_dir: str | None = None  # one PX4-style ULog per vehicle, DIR/vehicle-<sysid>.ulg
    faults: tuple[faults_mod.Fault, ...] = ()
    params: tuple[tuple[str, float], ...] = ()  # overrides of the vehicle parameter defaults
    lag_s: float = 0.0
    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    wind_m_s2: float = 0.0
    downwash_radius_m: float = 0.6
    downwash_m_s2: float = 3.0
    attitude_hz: float = 50.0  # PX4 onboard default is 100 Hz; SET_MESSAGE_INTERVAL overrides
    duration_s: float | None = None  # stop by itself after this long (benchmarks, rehearsals)
    battery_pct: float = 100.0  # every vehicle's charge at start (preflight rehearsals)
    model: str = "point"  # or "multirotor" (sitl.airframe; docs/airframe.md)
    sensing: str | None = None  # None: the truth; mocap, rtk, gps (sitl.airframe.sensing)
    wind_m_s: float = 0.0  # steady wind, multirotor only
    airframe: AirframeConfig = field(default_factory=AirframeConfig)
    quiet: bool = False
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def spawn_points(self) -> list[tuple[float, float]]:
        """Spawn (north, east) of every vehicle, in the shared local frame."""
        return list(self.spawn) if self.spawn else default_spawn(self.count)


def default_spawn(count: int) -> list[tuple[float, float]]:
    """Rows of 5 at North = -5 m, -7.5 m, …, 2.5 m apart, each row centred on East 0."""
    pts = []
    for i in range(count):
        row, col = divmod(i, SPAWN_ROW)
        in_row = min(SPAWN_ROW, count - row * SPAWN_ROW)
        pts.append(
            (SPAWN_NORTH_M - row * SPAWN_SPACING_M, (col - (in_row - 1) / 2) * SPAWN_SPACING_M)
        )
    return pts


def parse_spawn(text: str) -> tuple[tuple[float, float], ...]:
    """``"N,E;N,E;…"`` → ((n, e), …); raises :class:`ConfigError` naming ``--spawn``."""
    out = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        try:
            n, e = (float(x) for x in part.split(","))
        except ValueError:
            raise ConfigError("--spawn", f"{part!r}: expected N,E in metres") from None
        out.append((n, e))
    return tuple(out)


def validate(cfg: FleetConfig) -> FleetConfig:
    """Check a config; raises one :class:`ConfigError` listing every problem (key: message)."""
    problems = problems_of(cfg)
    if problems:
        raise ConfigError(problems)
    return cfg


def problems_of(cfg: FleetConfig) -> Problems:
    """Every problem of ``cfg`` as ``(key, message)``, in field order; empty if it is valid."""
    p: Problems = []
    count_ok = 1 <= cfg.count <= MAX_VEHICLES
    if not count_ok:
        p.append(("count", f"must be 1..{MAX_VEHICLES}, got {cfg.count}"))
    if not 1 <= cfg.base_port <= 65535 - cfg.count:
        p.append(("base_port", f"{cfg.base_port} out of range 1..65535-count"))
    if not 0 <= cfg.gcs_port <= 65535:
        p.append(("gcs_port", f"{cfg.gcs_port} out of range (0 = off)"))
    elif cfg.gcs_port and cfg.base_port <= cfg.gcs_port < cfg.base_port + cfg.count:
        p.append(("gcs_port", f"{cfg.gcs_port} collides with a vehicle port"))
    if cfg.local_origin not in ("shared", "spawn"):
        p.append(("local_origin", f"must be shared or spawn, got {cfg.local_origin!r}"))
    if cfg.offboard_loss not in ("hold", "land"):
        p.append(("offboard_loss", f"must be hold or land, got {cfg.offboard_loss!r}"))
    lat, lon, alt = cfg.home
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        p.append(("home", "must be LAT,LON,ALT with valid latitude/longitude"))
    lo, hi = PHYSICS_HZ_RANGE
    if not lo <= cfg.physics_hz <= hi:
        p.append(("physics_hz", f"must be {lo:g}..{hi:g}, got {cfg.physics_hz:g}"))
    if not 0 < cfg.truth_hz <= cfg.physics_hz:
        p.append(("truth_hz", "must be in (0, physics_hz]"))
    if not 0.0 <= cfg.battery_pct <= 100.0:
        p.append(("battery_pct", f"must be 0..100 %, got {cfg.battery_pct:g}"))
    if cfg.ulog_dir is not None and (not cfg.ulog_dir or Path(cfg.ulog_dir).is_file()):
        p.append(("ulog_dir", f"must name a folder, got {cfg.ulog_dir!r}"))
    if count_ok:  # the spawn checks are meaningless (and slow) for an absurd count
        p += _spawn_problems(cfg)
    for f in cfg.faults:
        if f.vehicle > cfg.count:
            p.append(("fault", f"fault for vehicle {f.vehicle} but only {cfg.count} vehicles"))
    for name in NON_NEGATIVE:
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v >= 0):
            p.append((name, f"must be finite and >= 0, got {v}"))
    return p + airframe_config.problems_of(cfg.model, cfg.sensing, cfg.wind_m_s, cfg.airframe)


def _spawn_problems(cfg: FleetConfig) -> Problems:
    pts = cfg.spawn_points()
    if len(pts) != cfg.count:
        return [("spawn", f"{len(pts)} spawn points given for {cfg.count} vehicles")]
    if not all(math.isfinite(x) for a in pts for x in a):
        return [("spawn", "spawn points must be finite")]
    close = [(j + 1, i + 1) for i, a in enumerate(pts) for j, b in enumerate(pts[:i])
             if math.hypot(a[0] - b[0], a[1] - b[1]) < MIN_SPAWN_SEPARATION_M]
    if not close:
        return []
    (a, b), more = close[0], len(close) - 1
    also = f" (and {more} more pairs)" if more else ""
    return [("spawn", f"spawn points of vehicles {a} and {b} are closer than "
                      f"{MIN_SPAWN_SEPARATION_M} m{also}")]


_TOML_KEYS = {
    "count", "base_port", "gcs_port", "spawn", "local_origin", "home", "seed", "offboard_loss",
    "physics_hz", "truth_log", "truth_hz", "fault", "params", "lag_s", "pos_noise_m",
    "vel_noise_m_s", "wind_m_s2", "downwash_radius_m", "downwash_m_s2", "attitude_hz",
    "duration_s", "ulog_dir", "battery_pct", "model", "sensing", "wind_m_s", "airframe",
}


# TOML scalar keys and the type they need (float keys take integers too)
_TOML_TYPES: dict[str, type] = {
    "count": int, "base_port": int, "gcs_port": int, "local_origin": str, "seed": int,
    "offboard_loss": str, "physics_hz": float, "truth_log": str, "truth_hz": float,
    "lag_s": float, "pos_noise_m": float, "vel_noise_m_s": float, "wind_m_s2": float,
    "downwash_radius_m": float, "downwash_m_s2": float, "attitude_hz": float,
    "duration_s": float, "ulog_dir": str, "battery_pct": float, "model": str, "sensing": str,
    "wind_m_s": float,
}


def _toml_value(k: str, v: Any) -> Any:
    """One TOML value → the FleetConfig field value; ValueError/TypeError etc. if malformed."""
    if k == "spawn":
        return tuple((float(p[0]), float(p[1])) for p in v)
    if k == "home":
        return (float(v[0]), float(v[1]), float(v[2]))
    if k == "fault":
        return tuple(faults_mod.from_mapping(dict(f)) for f in v)
    if k == "params":
        return tuple((str(n), float(x)) for n, x in v.items())
    want = _TOML_TYPES[k]
    if want is float and isinstance(v, int | float) and not isinstance(v, bool):
        return float(v)
    if type(v) is not want:  # bool is an int subclass: refused for int keys too
        raise TypeError(f"expected {want.__name__}, got {type(v).__name__}")
    return v


def from_toml(path: str | Path, base: FleetConfig | None = None) -> FleetConfig:
    """Read a TOML file (see sitl/README.md for the format) over ``base``.

    Raises one :class:`ConfigError` with a problem per bad or unknown key (not yet validated:
    :func:`validate` checks the values).
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(str(path), str(e)) from None
    problems: Problems = [(k, f"unknown key in {path}") for k in sorted(set(data) - _TOML_KEYS)]
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k == "airframe":
            kw[k], more = airframe_config.from_table(v, str(path))
            problems += more
            continue
        if k not in _TOML_KEYS:
            continue
        try:
            kw["faults" if k == "fault" else k] = _toml_value(k, v)
        except faults_mod.FaultSyntaxError as e:
            problems.append((k, str(e)))
        except (TypeError, ValueError, LookupError, AttributeError) as e:
            problems.append((k, f"malformed in {path}: {e}"))
    if problems:
        raise ConfigError(problems)
    if kw.get("model") == "multirotor" and "physics_hz" not in kw:
        kw["physics_hz"] = airframe_config.MULTIROTOR_PHYSICS_HZ
    return replace(base or FleetConfig(), **kw)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl",
        description="A fleet of PX4-like double-integrator vehicles speaking MAVLink 2 over UDP.",
    )
    a = p.add_argument
    a("--config", metavar="FILE", help="TOML file; flags given on the command line override it")
    a("--count", type=int, help="number of vehicles (default 3); vehicle i has sysid i+1")
    a("--base-port", type=int, help="vehicle i sends to UDP host:BASE+i (default 14540)")
    a("--gcs-port", type=int, help="ground-station port for all vehicles (default 14550; 0 off)")
    a("--host", help="address the vehicles send to (default 127.0.0.1)")
    a("--spawn", help='spawn points "N,E;N,E;..." in metres (shared local NED frame)')
    a("--local-origin", choices=["shared", "spawn"],
      help="LOCAL_POSITION_NED origin: one shared origin (default) or each vehicle's spawn")
    a("--home", help="LAT,LON,ALT of the shared local origin (default PX4's Zurich home)")
    a("--seed", type=int, help="random seed (noise, wind, packet drops)")
    a("--offboard-loss", choices=["hold", "land"], help="offboard-loss failsafe (default hold)")
    a("--fault", action="append", default=[], metavar="SPEC",
      help='e.g. "vehicle=2 at=20 link=cut for=3" (repeatable; vehicle = sysid, 1-based)')
    a("--param", action="append", default=[], metavar="NAME=VALUE",
      help="override a vehicle parameter at start (repeatable), e.g. MIS_TAKEOFF_ALT=3")
    a("--truth-log", metavar="PATH", help="CSV ground-truth log (+ PATH.summary.json)")
    a("--truth-hz", type=float, help="ground-truth log rate (default 20 Hz)")
    a("--ulog-dir", metavar="DIR",
      help="write a PX4-style ULog per vehicle, DIR/vehicle-<sysid>.ulg")
    a("--physics-hz", type=float, help="physics rate (default 200 Hz; 250 Hz multirotor)")
    a("--attitude-hz", type=float, help="default ATTITUDE rate (default 50 Hz)")
    a("--lag", type=float, dest="lag_s", help="first-order acceleration lag, s (default 0)")
    a("--pos-noise", type=float, dest="pos_noise_m", help="position noise sigma, m")
    a("--vel-noise", type=float, dest="vel_noise_m_s", help="velocity noise sigma, m/s")
    a("--model", choices=list(airframe_config.MODELS),
      help="vehicle model: point (double integrator, default) or multirotor (rigid body + PX4 "
           "cascade)")
    a("--airframe", help="multirotor preset: sih_quadx (default) or qdrone")
    a("--wind", type=float, dest="wind_m_s", help="steady wind, m/s (multirotor; default 0)")
    a("--sensing", choices=list(airframe_config.SENSING),
      help="position-estimate error profile (default: none, the truth)")
    a("--gust", type=float, dest="wind_m_s2",
      help="point model: gust sigma, m/s^2 (default 0 = calm)")
    a("--downwash-radius", type=float, dest="downwash_radius_m", help="m (default 0.6)")
    a("--downwash", type=float, dest="downwash_m_s2", help="m/s^2 (default 3; 0 off)")
    a("--duration", type=float, dest="duration_s", help="exit by itself after this many s")
    a("--battery", type=float, dest="battery_pct",
      help="every vehicle's battery charge at start, %% (default 100)")
    a("--quiet", action="store_true", help="no exit summary on stderr")
    return p


def _parse_home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError("--home", f"{text!r}: expected LAT,LON,ALT") from None
    return lat, lon, alt


def _parse_params(items: Sequence[str], base: tuple[tuple[str, float], ...],
                  problems: Problems) -> tuple[tuple[str, float], ...]:
    """``NAME=VALUE`` items over ``base``; a bad item is a problem and is skipped."""
    ps = dict(base)
    for item in items:
        name, sep, val = item.partition("=")
        try:
            if not sep:
                raise ValueError
            ps[name.strip()] = float(val)
        except ValueError:
            problems.append(("--param", f"{item!r}: expected NAME=NUMBER"))
    return tuple(ps.items())


def _parse_faults(specs: Sequence[str], problems: Problems) -> tuple[faults_mod.Fault, ...]:
    """``--fault`` specs; a bad spec is a problem and is skipped."""
    out = []
    for spec in specs:
        try:
            out.append(faults_mod.parse(spec))
        except faults_mod.FaultSyntaxError as e:
            problems.append(("--fault", f"{spec!r}: {e}"))
    return tuple(out)


_SIMPLE_FLAGS = (
    "count", "base_port", "gcs_port", "host", "local_origin", "seed", "offboard_loss",
    "truth_log", "truth_hz", "physics_hz", "attitude_hz", "lag_s", "pos_noise_m",
    "vel_noise_m_s", "wind_m_s2", "downwash_radius_m", "downwash_m_s2", "duration_s",
    "ulog_dir", "battery_pct", "model", "wind_m_s", "sensing",
)


def from_args(argv: Sequence[str] | None = None) -> FleetConfig:
    """Parse command-line arguments into a validated config.

    Raises one :class:`ConfigError` with every problem: the ``--config`` file's alone if it
    cannot be read, else those of the flags and of the resulting config together (a flag that
    does not parse is left out of the config, so it adds no follow-on problems).
    """
    ns = build_parser().parse_args(argv)
    cfg = from_toml(ns.config) if ns.config else FleetConfig()
    kw: dict[str, Any] = {n: getattr(ns, n) for n in _SIMPLE_FLAGS if getattr(ns, n) is not None}
    if ns.quiet:
        kw["quiet"] = True
    problems: Problems = []
    for flag, parse in (("spawn", parse_spawn), ("home", _parse_home)):
        if getattr(ns, flag):
            try:
                kw[flag] = parse(getattr(ns, flag))
            except ConfigError as e:
                problems += e.problems
    if ns.fault:
        kw["faults"] = cfg.faults + _parse_faults(ns.fault, problems)
    if ns.param:
        kw["params"] = _parse_params(ns.param, cfg.params, problems)
    if ns.airframe:
        kw["airframe"] = replace(cfg.airframe, preset=ns.airframe)
    if ns.model == "multirotor" and ns.physics_hz is None and \
            cfg.physics_hz == FleetConfig.physics_hz:
        kw["physics_hz"] = airframe_config.MULTIROTOR_PHYSICS_HZ
    cfg = replace(cfg, **kw)
    problems += problems_of(cfg)
    if problems:
        raise ConfigError(problems)
    return cfg
