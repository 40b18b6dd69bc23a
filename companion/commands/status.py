"""``companion status``: the live table of the swarm from its Zenoh roster (``--once``: one
table after ``--wait`` seconds)."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.commands.args import seconds_in
from companion.config.load import load_config
from companion.ground.status_table import run_status


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--once", action="store_true", help="print one table after --wait and exit")
    p.add_argument("--wait", type=seconds_in("--wait", 600.0), default=1.5,
                   help="seconds to listen before --once (0..600)")


def run(args: argparse.Namespace) -> int:
    return run_status(load_config(args.config), once=args.once, wait_s=args.wait)
