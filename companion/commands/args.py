"""What every ``companion`` verb shares: exit codes, flag types that answer ``config error:
FLAG: …`` in one line, the ports a drone id implies, and writing the figures."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from companion.errors import ConfigError

if TYPE_CHECKING:
    from companion.config.schema import SwarmConfig
    from companion.logs.flight_log import FlightLog

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
#: The exit code after Ctrl-C.
EXIT_INTERRUPTED = 130
PORT_MAX = 65535


def int_in(flag: str, lo: int, hi: int) -> Callable[[str], int]:
    """An argparse ``type=``: an integer in ``lo..hi``, else ``config error: FLAG: …`` (exit 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ConfigError(flag, f"expected an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise ConfigError(flag, f"must be {lo}..{hi}, got {value}")
        return value

    return parse


def float_in(flag: str, lo: float, hi: float) -> Callable[[str], float]:
    """An argparse ``type=``: a finite number in ``lo..hi``, else ``config error: FLAG: …``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(flag, f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ConfigError(flag, f"must be {lo:g}..{hi:g}, got {text}")
        return value

    return parse


def seconds_in(flag: str, hi_s: float) -> Callable[[str], float]:
    """An argparse ``type=``: finite seconds in ``0..hi_s``, else ``config error: FLAG: …``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(flag, f"expected a number of seconds, got {text!r}") from None
        if not (math.isfinite(value) and 0.0 <= value <= hi_s):
            raise ConfigError(flag, f"must be finite seconds in 0..{hi_s:g}, got {text}")
        return value

    return parse


def check_ports(cfg: SwarmConfig, drone_id: int, connect: str | None) -> None:
    """Drone ``drone_id``'s MAVLink port (``{port}`` in ``mavlink.url``) and loopback Zenoh
    port must exist; raise ``ConfigError`` naming ``--id`` and the key otherwise."""
    problems = []
    mav_port = cfg.mavlink.base_port + drone_id - 1
    if connect is None and "{port}" in cfg.mavlink.url and mav_port > PORT_MAX:
        problems.append(("--id", f"drone {drone_id}'s MAVLink port mavlink.base_port + id − 1 = "
                         f"{mav_port} is above {PORT_MAX}"))
    z = cfg.zenoh
    if z.config_file is None and z.config is None and z.port_base + drone_id > PORT_MAX:
        problems.append(("--id", f"drone {drone_id}'s loopback Zenoh port zenoh.port_base + id = "
                         f"{z.port_base + drone_id} is above {PORT_MAX}"))
    if problems:
        raise ConfigError(problems)


def check_member(cfg: SwarmConfig, drone_id: int) -> None:
    """Drone ``drone_id`` must be one of the swarm: in ``swarm.drones`` when it is set, else,
    with ``security.profile = "mtls"``, in the range the access rules are written for
    (``swarm.drone_ids()``); raise ``ConfigError`` naming ``--id`` otherwise."""
    ids = cfg.swarm.drone_ids()
    if drone_id in ids or not (cfg.swarm.drones or cfg.security.profile == "mtls"):
        return
    where = (f"swarm.drones = {list(cfg.swarm.drones)}" if cfg.swarm.drones else
             f"the access rules of security.profile = \"mtls\" (drones 1..{ids[-1]} while "
             "swarm.drones is unset)")
    raise ConfigError("--id", f"drone {drone_id} is not in the swarm: not in {where}")


def write_figures(log: FlightLog, out: Path, flag: str, to_stderr: bool) -> None:
    """Write the figures into ``out`` and list them; an unwritable ``out`` names ``flag``."""
    from companion.analysis.plots import write_plots  # matplotlib: only when figures are asked

    try:
        paths = write_plots(log, out)
    except OSError as exc:
        raise ConfigError(flag, f"cannot write figures to {out}: {exc.strerror or exc}") from None
    for path in paths:
        print(f"figure: {path}", file=sys.stderr if to_stderr else sys.stdout)
