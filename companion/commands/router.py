"""``companion router``: the swarm's Zenoh router (a ground station, or the loopback recipe's
with ``zenoh.topology = "router"``), until a signal."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.commands.args import int_in
from companion.config.load import load_config
from companion.ground.router_node import run_router


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True,
                   help="the swarm's TOML (zenoh.router_config_file or zenoh.topology = "
                        "\"router\", security.router)")
    p.add_argument("--listen", nargs="+", metavar="ENDPOINT",
                   help="listen here instead (e.g. tls/0.0.0.0:7447)")
    p.add_argument("--connect", nargs="+", metavar="ENDPOINT",
                   help="also link to these routers (other ground stations, e.g. "
                        "tls/192.168.1.11:7447)")
    p.add_argument("--index", type=int_in("--index", 0, 15), default=0,
                   help="which of the loopback recipe's zenoh.routers to be (default 0: "
                        "port_base + 0)")


def run(args: argparse.Namespace) -> int:
    return run_router(load_config(args.config), args.listen or (), index=args.index,
                      connect=args.connect or ())
