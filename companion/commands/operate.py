"""``companion swarm COMMAND``: one operator command to one drone or the whole swarm, signed
with the operator's identity, and who acknowledged it — or refused it, and why (exit 1 if
anyone expected did not take it)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.commands.args import EXIT_FAILED, EXIT_OK, check_member, int_in
from companion.config.load import load_config
from companion.ground.operator_link import send_command
from companion.link.swarm.wire import COMMANDS, MAX_AGENT_ID

#: How long to wait for the drones' acknowledgements, s.
ACK_WAIT_S = 3.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("command", choices=COMMANDS)
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), dest="drone_id",
                   help="only this drone (default: all)")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.drone_id is not None:
        check_member(cfg, args.drone_id)
    who = f"drone {args.drone_id}" if args.drone_id else f"swarm '{cfg.swarm.name}'"
    sent = send_command(cfg, args.command, args.drone_id, wait_ack_s=ACK_WAIT_S)
    if not sent.heard:
        print(f"'{args.command}' sent, but no drone of {who} was listening", file=sys.stderr)
        return EXIT_FAILED
    acked = ", ".join(map(str, sorted(sent.acked))) or "none"
    print(f"sent '{args.command}' to {who}; acknowledged by drones: {acked}")
    for i, why in sorted(sent.refused.items()):
        print(f"drone {i} refused '{args.command}': {why} (its log says more)", file=sys.stderr)
    if sent.missing:
        print(f"not acknowledged within {ACK_WAIT_S:g} s by drones: "
              f"{', '.join(map(str, sent.missing))}", file=sys.stderr)
    return EXIT_FAILED if sent.refused or sent.missing else EXIT_OK
