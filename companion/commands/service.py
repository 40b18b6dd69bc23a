"""``companion service install``: the systemd unit that runs a drone's companion at boot."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.commands.args import EXIT_OK, check_member, check_ports, int_in
from companion.config.load import load_config
from companion.link.swarm.session import check_sessions
from companion.link.swarm.wire import MAX_AGENT_ID
from companion.shell.systemd_unit import make_spec, render_unit, write_unit


def add_arguments(p: argparse.ArgumentParser) -> None:
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = actions.add_parser("install", help="write companion@<id>.service (or --print it)")
    q.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), required=True, dest="drone_id",
                   help=f"the drone's id (1..{MAX_AGENT_ID}), the unit's instance")
    q.add_argument("--config", type=Path, required=True, help="the drone's swarm TOML")
    q.add_argument("--user", help="who runs the companion (default: $SUDO_USER, else you)")
    q.add_argument("--workdir", type=Path,
                   help="its working directory (a relative log.dir is in it; default: here)")
    q.add_argument("--unit-dir", type=Path, default=Path("/etc/systemd/system"),
                   help="where the unit goes (default /etc/systemd/system)")
    q.add_argument("--print", action="store_true", dest="print_only",
                   help="print the unit on stdout instead of writing it")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, drone_id=args.drone_id)
    check_member(cfg, args.drone_id)
    check_ports(cfg, args.drone_id, None)
    check_sessions(cfg, args.drone_id, listen_free=False)  # its keys; it may be running now
    text = render_unit(make_spec(cfg, args.drone_id, args.config, args.user, args.workdir))
    if args.print_only:
        print(text, end="")
        return EXIT_OK
    path = write_unit(text, args.unit_dir, args.drone_id)
    print(f"wrote {path}; to start it now and at every boot: sudo systemctl daemon-reload "
          f"&& sudo systemctl enable --now {path.name}")
    return EXIT_OK
