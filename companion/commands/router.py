"""``companion router``: the swarm's Zenoh router (a ground station), until a signal."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.config.load import load_config
from companion.ground.router_node import run_router


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True,
                   help="the swarm's TOML (zenoh.router_config_file, security.router)")
    p.add_argument("--listen", nargs="+", metavar="ENDPOINT",
                   help="listen here instead (e.g. tls/0.0.0.0:7447)")


def run(args: argparse.Namespace) -> int:
    return run_router(load_config(args.config), args.listen or ())
