"""``companion run``: fly one drone — MAVSDK ↔ the drone's core ↔ Zenoh — until it has landed,
a signal landed it, or a failsafe ended the flight."""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from companion.commands.args import EXIT_INTERRUPTED, check_member, check_ports, int_in
from companion.config.load import load_config
from companion.config.schema import SwarmConfig
from companion.errors import ConfigError
from companion.link.autopilot.connect import real_autopilot
from companion.link.swarm.session import check_sessions, zenoh_json5
from companion.link.swarm.wire import MAX_AGENT_ID
from companion.link.swarm.zenoh_link import ZenohNeighbourLink
from companion.logs.flight_log import FlightLogWriter, log_meta
from companion.logs.runs import log_path
from companion.shell.app import DroneApp
from companion.shell.journal import DroneLog
from companion.shell.sdnotify import SdNotify


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True, help="swarm TOML (e.g. configs/sitl.toml)")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), required=True, dest="drone_id",
                   help=f"this drone's id (1..{MAX_AGENT_ID})")
    p.add_argument("--connect", help="MAVLink URL (overrides mavlink.url), e.g. "
                   "udpin://127.0.0.1:14540 or serial:///dev/ttyAMA0:921600")
    p.add_argument("--autostart", action="store_true",
                   help="arm and fly at once instead of waiting for 'companion swarm start'")
    p.add_argument("--log-dir", type=Path, help="flight log folder (overrides log.dir)")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, drone_id=args.drone_id)
    check_member(cfg, args.drone_id)
    check_ports(cfg, args.drone_id, args.connect)
    check_sessions(cfg, args.drone_id)  # the Zenoh files and the certificate, before connecting
    return main_run(cfg, args.drone_id, args.autostart, args.connect, args.log_dir)


async def run_drone(cfg: SwarmConfig, drone_id: int, *, autostart: bool, url: str | None,
                    log_dir: Path | None) -> int:
    """Fly drone ``drone_id`` with the real MAVSDK and Zenoh links; return the exit code."""
    path = log_path(cfg, drone_id, log_dir)
    try:  # first: an unwritable folder is a configuration error, before anything connects
        writer = FlightLogWriter(path, {**log_meta(cfg, "companion"), "agent_id": drone_id})
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise ConfigError("log.dir", f"cannot write {path}: "
                          f"{getattr(exc, 'strerror', None) or exc}") from None
    with writer:
        link = ZenohNeighbourLink(zenoh_json5(cfg, drone_id), cfg.swarm.name, drone_id)
        say = DroneLog(drone_id)
        autopilot = real_autopilot(cfg, drone_id, url, say)
        try:
            app = DroneApp(cfg, drone_id, autopilot, link, writer, autostart=autostart, say=say,
                           notifier=SdNotify.from_env())
            app.log_dir = path.parent
            await app.run()
            app.check_log()  # the log's last flush, when run() closed it, can fail too
            return app.exit_code
        finally:
            link.close()
            await autopilot.close()


def main_run(cfg: SwarmConfig, drone_id: int, autostart: bool, url: str | None,
             log_dir: Path | None) -> int:
    try:
        return asyncio.run(run_drone(cfg, drone_id, autostart=autostart, url=url,
                                     log_dir=log_dir))
    except KeyboardInterrupt:
        print(f"drone {drone_id}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
