"""The ``companion`` command line: one verb per module of :mod:`companion.commands`.

Only the verb asked for is imported (each brings its own dependencies: ``analyze`` of CSV logs
never imports the config schema, MAVSDK or Zenoh); the others are listed with their help line.
Every error a user can make ends in one line and an exit code: ``config error: KEY: …`` (2),
``flight log error: …`` (2), ``link error: …`` (1).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from companion import __version__
from companion.commands.args import EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED
from companion.errors import ConfigError, FlightLogError, LinkError, SwarmError
from companion.shell.journal import LEVELS, configure

#: verb → (module in companion.commands, help line)
VERBS: dict[str, tuple[str, str]] = {
    "sim": ("sim", "batch simulation of N double-integrator agents (no network)"),
    "analyze": ("analyze", "summarise a flight from its logs (sim or real)"),
    "run": ("run", "fly one drone: MAVSDK ↔ controller ↔ Zenoh"),
    "preflight": ("preflight", "one drone's checklist (pass/warn/fail), nothing armed"),
    "swarm": ("operate", "send an operator command to one drone or the whole swarm"),
    "status": ("status", "live table of the swarm from the Zenoh roster"),
    "console": ("serve_console", "the operator console in the browser: live, or a replay"),
    "demo": ("demo", "SITL fleet + N companions on loopback, flown and analysed"),
    "keys": ("keys", "make the swarm's CA and a certificate per drone and operator"),
    "router": ("router", "the swarm's Zenoh router (ground station), until a signal"),
    "service": ("service", "the systemd unit that runs a drone's companion at boot"),
}


def _verb_of(argv: Sequence[str]) -> str | None:
    """The verb in ``argv``: its first word that is not an option."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser with ``verb``'s arguments in full (its module imported) and every other verb
    by its help line only."""
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Flight companion for self-organising drone swarms (see README.md).",
    )
    parser.add_argument("--version", action="version", version=f"companion {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--log-level", choices=LEVELS, default="info",
                        help="the companion's log lines at this level and above (default info)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_line) in VERBS.items():
        p = sub.add_parser(name, help=help_line, parents=[common])
        if name == verb:
            module = importlib.import_module(f"companion.commands.{module_name}")
            module.add_arguments(p)
            p.set_defaults(func=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser(_verb_of(argv)).parse_args(argv)  # a type= may raise ConfigError
        configure(args.log_level)
        code: int = args.func(args)
        return code
    except ConfigError as exc:
        for line in str(exc).splitlines():
            print(f"config error: {line}", file=sys.stderr)
        return EXIT_CONFIG
    except FlightLogError as exc:
        print(f"flight log error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except LinkError as exc:
        print(f"link error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except SwarmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
