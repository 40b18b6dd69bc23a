"""``companion preflight``: one drone's checklist (pass/warn/fail) on a fresh MAVSDK link and a
read-only Zenoh watcher; nothing is armed. Exit 1 if a line failed, else 0."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from companion.checklist.facts import ROSTER_LISTEN_S, checklist, log_dir_facts, swarm_facts
from companion.checklist.lines import Line, SwarmFacts
from companion.checklist.verdicts import exit_code, summary
from companion.commands.args import EXIT_INTERRUPTED, check_member, check_ports, int_in, seconds_in
from companion.config.load import load_config
from companion.config.schema import SwarmConfig
from companion.errors import ConfigError, LinkError
from companion.link.autopilot.connect import real_autopilot
from companion.link.swarm.neighbours import RosterView
from companion.link.swarm.session import check_sessions, zenoh_json5
from companion.link.swarm.wire import MAX_AGENT_ID
from companion.link.swarm.zenoh_link import RosterWatcher
from companion.shell.clock import SystemClock, wait_for
from companion.shell.runner import run_bounded

#: ``--wait``'s default: how long to wait for the autopilot, s.
WAIT_DEFAULT_S = 10.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), required=True, dest="drone_id",
                   help=f"the drone's id (1..{MAX_AGENT_ID})")
    p.add_argument("--connect", help="MAVLink URL (overrides mavlink.url)")
    p.add_argument("--wait", type=seconds_in("--wait", 600.0), default=WAIT_DEFAULT_S,
                   help=f"seconds to wait for the autopilot (default {WAIT_DEFAULT_S:g})")
    p.add_argument("--json", action="store_true", help="print the lines as JSON")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, drone_id=args.drone_id)
    check_member(cfg, args.drone_id)
    check_ports(cfg, args.drone_id, args.connect)
    check_sessions(cfg, args.drone_id)  # the Zenoh files and the certificate, before connecting
    return main_preflight(cfg, args.drone_id, args.connect, args.wait, args.json)


def _watcher(cfg: SwarmConfig, drone_id: int) -> tuple[RosterView | None, str | None]:
    """A read-only roster watcher: with the tools' identity, else the drone's own (a drone's
    computer holds its own certificate, not the operator's)."""
    try:
        try:
            json5 = zenoh_json5(cfg, None)
        except ConfigError:
            json5 = zenoh_json5(cfg, drone_id)
        return RosterWatcher(json5, cfg.swarm.name), None
    except (ConfigError, LinkError) as exc:
        return None, str(exc)


def print_lines(lines: list[Line], drone_id: int, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"drone": drone_id, "exit": exit_code(lines), "lines": [
            {"name": ln.name, "verdict": ln.verdict.value, "text": ln.text} for ln in lines]},
            indent=2))
        return
    width = max(len(ln.name) for ln in lines)
    for ln in lines:
        print(f"{ln.verdict.value:4}  {ln.name:{width}}  {ln.text}")
    print(f"preflight of drone {drone_id}: {summary(lines)}")


async def run_preflight(cfg: SwarmConfig, drone_id: int, url: str | None, wait_s: float,
                        as_json: bool) -> int:
    """``companion preflight``: connect, collect, print; 1 if a line failed, else 0."""
    def say(text: str) -> None:  # the link's own lines: to stderr, stdout may be JSON
        print(f"preflight: {text}", file=sys.stderr, flush=True)

    clock = SystemClock()
    view, error = _watcher(cfg, drone_id)
    ap = real_autopilot(cfg, drone_id, url, say, forward=False)
    try:
        timeout_s = min(cfg.mavlink.connect_timeout_s, wait_s)
        try:
            await wait_for(clock, ap.connect(timeout_s), timeout_s + 2.0)
        except (LinkError, TimeoutError) as exc:
            say(f"cannot connect: {exc or 'timed out'}")
        lines, _ = await checklist(
            cfg, drone_id, ap, clock,
            (lambda: swarm_facts(view, clock)) if view is not None else (
                lambda: SwarmFacts(error)), log_dir_facts(Path(cfg.log.dir)),
            wait_s=wait_s, upload=False, min_wait_s=ROSTER_LISTEN_S)
    finally:
        await ap.close()
        if view is not None:
            view.close()
    print_lines(lines, drone_id, as_json)
    return exit_code(lines)


def main_preflight(cfg: SwarmConfig, drone_id: int, url: str | None, wait_s: float,
                   as_json: bool) -> int:
    start = time.monotonic()
    try:
        return run_bounded(run_preflight(cfg, drone_id, url, wait_s, as_json))
    except KeyboardInterrupt:
        print(f"preflight: interrupted after {time.monotonic() - start:.0f} s", file=sys.stderr)
        return EXIT_INTERRUPTED
