"""Fleet configuration: parsed and validated once into a frozen :class:`FleetConfig`.

Sources, later ones win: defaults → ``--config FILE`` (TOML) → command-line flags.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from . import faults as faults_mod

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL default home (Zurich)
SPAWN_NORTH_M = -5.0
SPAWN_SPACING_M = 2.5
SPAWN_ROW = 5
MIN_SPAWN_SEPARATION_M = 1.0


class ConfigError(ValueError):
    """Invalid configuration (the user's fault)."""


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
    """``"N,E;N,E;…"`` → ((n, e), …)."""
    out = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        try:
            n, e = (float(x) for x in part.split(","))
        except ValueError:
            raise ConfigError(f"spawn {part!r}: expected N,E in metres") from None
        out.append((n, e))
    return tuple(out)


def validate(cfg: FleetConfig) -> FleetConfig:
    """Check a config; raises :class:`ConfigError` with a message naming the bad field."""
    if not 1 <= cfg.count <= 250:
        raise ConfigError("count must be 1..250")
    if not 1 <= cfg.base_port <= 65535 - cfg.count:
        raise ConfigError("base_port out of range")
    if not 0 <= cfg.gcs_port <= 65535:
        raise ConfigError("gcs_port out of range")
    if cfg.gcs_port and cfg.base_port <= cfg.gcs_port < cfg.base_port + cfg.count:
        raise ConfigError("gcs_port collides with a vehicle port")
    if cfg.local_origin not in ("shared", "spawn"):
        raise ConfigError("local_origin must be shared or spawn")
    if cfg.offboard_loss not in ("hold", "land"):
        raise ConfigError("offboard_loss must be hold or land")
    lat, lon, alt = cfg.home
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise ConfigError("home must be LAT,LON,ALT with valid latitude/longitude")
    if not 20 <= cfg.physics_hz <= 2000:
        raise ConfigError("physics_hz must be 20..2000")
    if not 0 < cfg.truth_hz <= cfg.physics_hz:
        raise ConfigError("truth_hz must be in (0, physics_hz]")
    pts = cfg.spawn_points()
    if len(pts) != cfg.count:
        raise ConfigError(f"{len(pts)} spawn points given for {cfg.count} vehicles")
    for i, a in enumerate(pts):
        if not all(math.isfinite(x) for x in a):
            raise ConfigError("spawn points must be finite")
        for j in range(i):
            b = pts[j]
            if math.hypot(a[0] - b[0], a[1] - b[1]) < MIN_SPAWN_SEPARATION_M:
                raise ConfigError(
                    f"spawn points of vehicles {j + 1} and {i + 1} are closer than "
                    f"{MIN_SPAWN_SEPARATION_M} m"
                )
    for f in cfg.faults:
        if f.vehicle > cfg.count:
            raise ConfigError(f"fault for vehicle {f.vehicle} but only {cfg.count} vehicles")
    for v in (cfg.lag_s, cfg.pos_noise_m, cfg.vel_noise_m_s, cfg.wind_m_s2,
              cfg.downwash_radius_m, cfg.downwash_m_s2):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError("physics options must be finite and >= 0")
    return cfg


_TOML_KEYS = {
    "count", "base_port", "gcs_port", "spawn", "local_origin", "home", "seed", "offboard_loss",
    "physics_hz", "truth_log", "truth_hz", "fault", "params", "lag_s", "pos_noise_m",
    "vel_noise_m_s", "wind_m_s2", "downwash_radius_m", "downwash_m_s2", "attitude_hz",
    "duration_s",
}


def from_toml(path: str | Path, base: FleetConfig | None = None) -> FleetConfig:
    """Read a TOML file (see sitl/README.md for the format) over ``base``."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: {e}") from None
    unknown = set(data) - _TOML_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    cfg = base or FleetConfig()
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k == "spawn":
            kw["spawn"] = tuple((float(p[0]), float(p[1])) for p in v)
        elif k == "home":
            kw["home"] = (float(v[0]), float(v[1]), float(v[2]))
        elif k == "fault":
            try:
                kw["faults"] = tuple(faults_mod.from_mapping(dict(f)) for f in v)
            except faults_mod.FaultSyntaxError as e:
                raise ConfigError(f"{path}: fault: {e}") from None
        elif k == "params":
            kw["params"] = tuple((str(n), float(x)) for n, x in v.items())
        else:
            kw[k] = v
    try:
        return replace(cfg, **kw)
    except TypeError as e:
        raise ConfigError(f"{path}: {e}") from None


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
    a("--physics-hz", type=float, help="physics rate (default 200 Hz)")
    a("--attitude-hz", type=float, help="default ATTITUDE rate (default 50 Hz)")
    a("--lag", type=float, dest="lag_s", help="first-order acceleration lag, s (default 0)")
    a("--pos-noise", type=float, dest="pos_noise_m", help="position noise sigma, m")
    a("--vel-noise", type=float, dest="vel_noise_m_s", help="velocity noise sigma, m/s")
    a("--wind", type=float, dest="wind_m_s2", help="gust sigma, m/s^2 (default 0 = calm)")
    a("--downwash-radius", type=float, dest="downwash_radius_m", help="m (default 0.6)")
    a("--downwash", type=float, dest="downwash_m_s2", help="m/s^2 (default 3; 0 off)")
    a("--duration", type=float, dest="duration_s", help="exit by itself after this many s")
    a("--quiet", action="store_true", help="no exit summary on stderr")
    return p


def from_args(argv: Sequence[str] | None = None) -> FleetConfig:
    """Parse command-line arguments into a validated config."""
    ns = build_parser().parse_args(argv)
    cfg = from_toml(ns.config) if ns.config else FleetConfig()
    kw: dict[str, Any] = {}
    for name in ("count", "base_port", "gcs_port", "host", "local_origin", "seed",
                 "offboard_loss", "truth_log", "truth_hz", "physics_hz", "attitude_hz",
                 "lag_s", "pos_noise_m", "vel_noise_m_s", "wind_m_s2", "downwash_radius_m",
                 "downwash_m_s2", "duration_s"):
        v = getattr(ns, name)
        if v is not None:
            kw[name] = v
    if ns.quiet:
        kw["quiet"] = True
    if ns.spawn:
        kw["spawn"] = parse_spawn(ns.spawn)
    if ns.home:
        try:
            lat, lon, alt = (float(x) for x in ns.home.split(","))
        except ValueError:
            raise ConfigError("--home must be LAT,LON,ALT") from None
        kw["home"] = (lat, lon, alt)
    if ns.fault:
        try:
            kw["faults"] = cfg.faults + tuple(faults_mod.parse(s) for s in ns.fault)
        except faults_mod.FaultSyntaxError as e:
            raise ConfigError(f"--fault: {e}") from None
    if ns.param:
        ps = dict(cfg.params)
        for item in ns.param:
            name, sep, val = item.partition("=")
            try:
                ps[name.strip()] = float(val)
            except ValueError:
                raise ConfigError(f"--param {item!r}: expected NAME=NUMBER") from None
            if not sep:
                raise ConfigError(f"--param {item!r}: expected NAME=NUMBER")
        kw["params"] = tuple(ps.items())
    return validate(replace(cfg, **kw))
