"""The ``companion`` command line. Each subcommand is documented in README.md."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.errors import ConfigError, FlightLogError, LinkError, SwarmError

if TYPE_CHECKING:
    from companion.config.schema import SwarmConfig
    from companion.logs.flight_log import FlightLog

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
ACK_WAIT_S = 3.0  # companion swarm: how long to wait for the drones' acknowledgements
PORT_MAX = 65535
PREFLIGHT_WAIT_S = 10.0  # companion preflight --wait: how long to wait for the autopilot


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


def _add_sim(sub: Any) -> None:
    p = sub.add_parser("sim", help="batch simulation of N double-integrator agents (no network)")
    p.add_argument("--config", type=Path, default=None,
                   help="swarm TOML (default configs/sitl.toml)")
    p.add_argument("--agents", type=int, help="number of agents (paper: 10)")
    p.add_argument("--duration", type=float, help="seconds to simulate (paper: 40)")
    p.add_argument("--curve", help="circle | dumbbell | bernoulli | gerono")
    p.add_argument("--radius", type=float, help="curve radius r_d, m")
    p.add_argument("--feedforward", help="exact | paper")
    p.add_argument("--seed", type=int, help="random seed of the start positions and noise")
    p.add_argument("--accel-max", type=float, help="acceleration limit, m/s²")
    p.add_argument("--speed-max", type=float, help="speed limit, m/s")
    p.add_argument("--noise", type=float, help="position noise (1 σ), m")
    p.add_argument("--delay", type=float, help="neighbour message delay, s")
    p.add_argument("--spread", type=float, help="start offset from the curve (1 σ), m")
    p.add_argument("--log-rate-hz", type=float, help="log rows per agent per second")
    p.add_argument("--out", type=Path, default=Path("runs/sim"), help="flight log folder")
    p.add_argument("--no-log", action="store_true", help="write no flight log")
    p.add_argument("--plots", action="store_true", help="also write the PNG figures to --out")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_sim)


_SIM_FLAGS = {
    "agents": "sim.agents", "duration": "sim.duration_s", "curve": "curve.type",
    "radius": "curve.radius_m", "feedforward": "control.feedforward", "seed": "sim.seed",
    "accel_max": "limits.accel_max_m_s2", "speed_max": "limits.speed_max_m_s",
    "noise": "sim.position_noise_m", "delay": "sim.neighbour_delay_s",
    "spread": "sim.start_spread_m", "log_rate_hz": "sim.log_rate_hz",
}


def _overrides(args: argparse.Namespace, flags: dict[str, str]) -> dict[str, Any]:
    from companion.config.schema import set_path

    out: dict[str, Any] = {}
    for attr, key in flags.items():
        value = getattr(args, attr, None)
        if value is not None:
            set_path(out, key, value)
    return out


def _progress() -> tuple[Callable[[int, int], None] | None, Callable[[], None]]:
    if not sys.stderr.isatty():
        return None, lambda: None
    from rich.progress import Progress

    bar = Progress(transient=True)
    task = bar.add_task("simulating", total=None)
    bar.start()

    def update(done: int, total: int) -> None:
        if done % 25 == 0 or done == total:
            bar.update(task, completed=done, total=total)

    return update, bar.stop


def cmd_sim(args: argparse.Namespace) -> int:
    from companion.analysis.batch_sim import simulate, write_sim_log
    from companion.analysis.summary import format_summary, summarize
    from companion.config.schema import load_config

    cfg = load_config(args.config, overrides=_overrides(args, _SIM_FLAGS))
    update, stop = _progress()
    try:
        log = simulate(cfg, record=not args.no_log, progress=update)
    finally:
        stop()
    if log is None:
        print(f"simulated {cfg.sim.agents} agents for {cfg.sim.duration_s:g} s (no log written)")
        return EXIT_OK
    try:
        write_sim_log(log, args.out)
    except OSError as exc:
        raise ConfigError("--out", f"cannot write {args.out}: {exc.strerror or exc}") from None
    summary = summarize(log)
    if args.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(f"flight log: {args.out}/ ({cfg.sim.agents} files, format flight-log/1)")
        print(format_summary(summary))
    if args.plots:
        _write_plots(log, args.out, "--out", args.json)
    return EXIT_OK


def _write_plots(log: FlightLog, out: Path, flag: str, to_stderr: bool) -> None:
    """Write the figures into ``out`` and list them; an unwritable ``out`` names ``flag``."""
    from companion.analysis.plots import write_plots

    try:
        paths = write_plots(log, out)
    except OSError as exc:
        raise ConfigError(flag, f"cannot write figures to {out}: {exc.strerror or exc}") from None
    for path in paths:
        print(f"figure: {path}", file=sys.stderr if to_stderr else sys.stdout)


def ulog_id(text: str) -> tuple[str, int]:
    """An argparse ``type=`` for ``--ulog-id NAME=ID`` (a .ulg file's name → its drone id)."""
    name, sep, value = text.rpartition("=")
    try:
        drone_id = int(value)
    except ValueError:
        drone_id = 0
    if not sep or not name or drone_id < 1:
        raise ConfigError("--ulog-id", f"expected NAME=ID (e.g. log_3.ulg=2), got {text!r}")
    return name, drone_id


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser("analyze", help="summarise a flight from its logs (sim or real)")
    p.add_argument("log", type=Path,
                   help="a flight-log .csv, a PX4 .ulg, or a folder of either")
    p.add_argument("--source", choices=("auto", "csv", "ulog"), default="auto",
                   help="read the companion's CSVs or PX4 ULogs (auto: CSVs if any, else ULogs)")
    p.add_argument("--config", type=Path, default=None,
                   help="swarm TOML whose curve ULogs are analysed on (default configs/sitl.toml)")
    p.add_argument("--ulog-id", type=ulog_id, action="append", default=[], metavar="NAME=ID",
                   help="drone id of a .ulg file not named vehicle-<id>.ulg (repeatable)")
    p.add_argument("--run", metavar="NAME",
                   help="the run to analyse in a folder of companion logs (default: the newest)")
    p.add_argument("--list-runs", action="store_true",
                   help="list the runs in the folder (name, files, span) and exit")
    p.add_argument("--plots", action="store_true", help="write PNG figures beside the logs")
    p.add_argument("--plots-dir", type=Path, help="where to write the figures")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_analyze)


def cmd_analyze(args: argparse.Namespace) -> int:
    from companion.analysis.summary import SUMMARY_COLUMNS, format_summary, summarize
    from companion.logs.flight_log import read_flight

    if args.list_runs:
        from companion.logs.flight_log import list_runs

        for r in list_runs(args.log):
            print(f"{r.name}  {len(r.files)} files  {r.end_s - r.start_s:7.1f} s  "
                  + " ".join(f.name for f in r.files))
        return EXIT_OK
    log = read_flight(args.log, args.source, args.config, dict(args.ulog_id), args.run,
                      None if args.plots else SUMMARY_COLUMNS)
    summary = summarize(log)
    if args.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(format_summary(summary))
    if args.plots:
        out = args.plots_dir or (args.log if args.log.is_dir() else args.log.parent)
        _write_plots(log, out, "--plots-dir", args.json)
    return EXIT_OK


def _add_run(sub: Any) -> None:
    from companion.link.swarm.wire import MAX_AGENT_ID

    p = sub.add_parser("run", help="fly one drone: MAVSDK ↔ controller ↔ Zenoh")
    p.add_argument("--config", type=Path, required=True, help="swarm TOML (e.g. configs/sitl.toml)")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), required=True, dest="drone_id",
                   help=f"this drone's id (1..{MAX_AGENT_ID})")
    p.add_argument("--connect", help="MAVLink URL (overrides mavlink.url), e.g. "
                   "udpin://127.0.0.1:14540 or serial:///dev/ttyAMA0:921600")
    p.add_argument("--autostart", action="store_true",
                   help="arm and fly at once instead of waiting for 'companion swarm start'")
    p.add_argument("--log-dir", type=Path, help="flight log folder (overrides log.dir)")
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from companion.config.schema import load_config
    from companion.shell.app import main_run

    cfg = load_config(args.config, drone_id=args.drone_id)
    check_ports(cfg, args.drone_id, args.connect)
    return main_run(cfg, args.drone_id, args.autostart, args.connect, args.log_dir)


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


def _add_preflight(sub: Any) -> None:
    from companion.link.swarm.wire import MAX_AGENT_ID

    p = sub.add_parser("preflight", help="one drone's checklist (pass/warn/fail), nothing armed")
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), required=True, dest="drone_id",
                   help=f"the drone's id (1..{MAX_AGENT_ID})")
    p.add_argument("--connect", help="MAVLink URL (overrides mavlink.url)")
    p.add_argument("--wait", type=seconds_in("--wait", 600.0), default=PREFLIGHT_WAIT_S,
                   help=f"seconds to wait for the autopilot (default {PREFLIGHT_WAIT_S:g})")
    p.add_argument("--json", action="store_true", help="print the lines as JSON")
    p.set_defaults(func=cmd_preflight)


def cmd_preflight(args: argparse.Namespace) -> int:
    from companion.checklist.facts import main_preflight
    from companion.config.schema import load_config

    cfg = load_config(args.config, drone_id=args.drone_id)
    check_ports(cfg, args.drone_id, args.connect)
    return main_preflight(cfg, args.drone_id, args.connect, args.wait, args.json)


def _add_swarm(sub: Any) -> None:
    p = sub.add_parser("swarm", help="send an operator command to one drone or the whole swarm")
    from companion.link.swarm.wire import COMMANDS, MAX_AGENT_ID

    p.add_argument("command", choices=COMMANDS)
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--id", type=int_in("--id", 1, MAX_AGENT_ID), dest="drone_id",
                   help="only this drone (default: all)")
    p.set_defaults(func=cmd_swarm)


def cmd_swarm(args: argparse.Namespace) -> int:
    from companion.commands.operator import send_command
    from companion.config.schema import load_config

    cfg = load_config(args.config)
    who = f"drone {args.drone_id}" if args.drone_id else f"swarm '{cfg.swarm.name}'"
    sent = send_command(cfg, args.command, args.drone_id, wait_ack_s=ACK_WAIT_S)
    if not sent.heard:
        print(f"'{args.command}' sent, but no drone of {who} was listening", file=sys.stderr)
        return EXIT_FAILED
    acked = ", ".join(map(str, sorted(sent.acked))) or "none"
    print(f"sent '{args.command}' to {who}; acknowledged by drones: {acked}")
    if sent.missing:
        print(f"not acknowledged within {ACK_WAIT_S:g} s by drones: "
              f"{', '.join(map(str, sent.missing))}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _add_status(sub: Any) -> None:
    p = sub.add_parser("status", help="live table of the swarm from the Zenoh roster")
    p.add_argument("--config", type=Path, required=True, help="the swarm's TOML")
    p.add_argument("--once", action="store_true", help="print one table after --wait and exit")
    p.add_argument("--wait", type=seconds_in("--wait", 600.0), default=1.5,
                   help="seconds to listen before --once (0..600)")
    p.set_defaults(func=cmd_status)


def cmd_status(args: argparse.Namespace) -> int:
    from companion.commands.status import run_status
    from companion.config.schema import load_config

    code: int = run_status(load_config(args.config), once=args.once, wait_s=args.wait)
    return code


DEMO_DRONES_MAX = 100  # one SITL process and a companion process each, on one machine


def _add_demo(sub: Any) -> None:
    p = sub.add_parser("demo", help="SITL fleet + N companions on loopback, flown and analysed")
    p.add_argument("--drones", type=int_in("--drones", 1, DEMO_DRONES_MAX), default=5,
                   help=f"number of drones (default 5, at most {DEMO_DRONES_MAX})")
    p.add_argument("--config", type=Path, default=None,
                   help="swarm TOML (default configs/sitl.toml)")
    p.add_argument("--formation-s", type=seconds_in("--formation-s", 3600.0), default=40.0,
                   help="seconds of formation after every drone has joined (default 40)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="logs and figures folder")
    p.add_argument("--secure", action="store_true",
                   help="fly on the mtls profile with fresh keys in OUT/keys (README 'Security')")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from companion.commands.demo import run_demo

    code: int = run_demo(args.config, args.drones, args.formation_s, args.out, args.secure)
    return code


def _add_keys(sub: Any) -> None:
    p = sub.add_parser("keys", help="make the swarm's CA and a certificate per drone and operator")
    p.add_argument("--out", type=Path, required=True, help="folder for the keys (made 0700)")
    p.add_argument("--drones", type=int, required=True, help="drones 1..N get drone-<id> keys")
    p.add_argument("--operators", nargs="+", default=["operator"], metavar="NAME",
                   help="operator certificate names (default: operator)")
    p.add_argument("--routers", nargs="+", default=[], metavar="NAME",
                   help="Zenoh router certificate names (companion router; default: none)")
    p.add_argument("--swarm", default="swarm", help="organisation name in the certificates")
    p.set_defaults(func=cmd_keys)


def cmd_keys(args: argparse.Namespace) -> int:
    import re

    from companion.link.swarm.certs import write_swarm_keys
    from companion.link.swarm.wire import MAX_AGENT_ID

    if not 1 <= args.drones <= MAX_AGENT_ID:
        raise ConfigError("--drones", f"must be 1..{MAX_AGENT_ID}, got {args.drones}")
    for flag, name in [("--operators", n) for n in args.operators] + [
            ("--routers", n) for n in args.routers]:
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", name) or name.startswith("drone-"):
            raise ConfigError(flag, f"{name!r}: 1-32 letters, digits, '_' or '-', "
                              "not starting with 'drone-'")
    written = write_swarm_keys(args.out, args.swarm, range(1, args.drones + 1), args.operators,
                               args.routers)
    print(f"wrote {len(written)} files to {args.out}/: ca.pem (every drone and operator), "
          f"ca.key (keep it on this computer only), drone-1..{args.drones}, "
          f"{', '.join(args.operators + args.routers)} (.pem + .key each)")
    return EXIT_OK


def _add_router(sub: Any) -> None:
    p = sub.add_parser("router", help="the swarm's Zenoh router (ground station), until a signal")
    p.add_argument("--config", type=Path, required=True,
                   help="the swarm's TOML (zenoh.router_config_file, security.router)")
    p.add_argument("--listen", nargs="+", metavar="ENDPOINT",
                   help="listen here instead (e.g. tls/0.0.0.0:7447)")
    p.set_defaults(func=cmd_router)


def cmd_router(args: argparse.Namespace) -> int:
    from companion.commands.router import run_router
    from companion.config.schema import load_config

    code: int = run_router(load_config(args.config), args.listen or ())
    return code


def _add_service(sub: Any) -> None:
    from companion.link.swarm.wire import MAX_AGENT_ID

    p = sub.add_parser("service", help="the systemd unit that runs a drone's companion at boot")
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
    q.set_defaults(func=cmd_service)


def cmd_service(args: argparse.Namespace) -> int:
    from companion.commands.service import make_spec, render_unit, write_unit
    from companion.config.schema import load_config

    cfg = load_config(args.config, drone_id=args.drone_id)
    check_ports(cfg, args.drone_id, None)
    text = render_unit(make_spec(cfg, args.drone_id, args.config, args.user, args.workdir))
    if args.print_only:
        print(text, end="")
        return EXIT_OK
    path = write_unit(text, args.unit_dir, args.drone_id)
    print(f"wrote {path}; to start it now and at every boot: sudo systemctl daemon-reload "
          f"&& sudo systemctl enable --now {path.name}")
    return EXIT_OK


def package_version() -> str:
    """This installation's version, from the package metadata."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm-companion")
    except PackageNotFoundError:
        return "unknown (not installed)"


PARSERS: list[Callable[[Any], None]] = [
    _add_sim, _add_analyze, _add_run, _add_preflight, _add_swarm, _add_status, _add_demo, _add_keys,
    _add_router, _add_service,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Flight companion for self-organising drone swarms (see README.md).",
    )
    parser.add_argument("--version", action="version", version=f"companion {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in PARSERS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)  # a flag's type= may raise ConfigError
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
        return 130


if __name__ == "__main__":
    sys.exit(main())
