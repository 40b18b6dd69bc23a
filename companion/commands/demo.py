"""``companion demo``: the bundled SITL fleet and N companions on loopback, flown through take-off,
the join, ``--formation-s`` seconds of formation and the landing, then analysed; exit 0 when
the formation converged (5 % spacing) and every drone landed."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from companion.analysis.summary import Summary, format_summary, summarize
from companion.commands.args import (
    EXIT_FAILED,
    EXIT_OK,
    float_in,
    int_in,
    seconds_in,
    write_figures,
)
from companion.config.load import DEFAULT_CONFIG, load_config
from companion.errors import ConfigError, LinkError
from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from companion.logs.reading import read_flight_logs

JOIN_TIMEOUT_S = 120.0
LAND_TIMEOUT_S = 90.0
DEMO_DRONES_MAX = 100  # one SITL process and a companion process each, on one machine
CONSOLE_LISTEN = "127.0.0.1:8080"


def join_timeout_s(drones: int) -> float:
    """How long the demo waits for the formation: the join's layers climb one drone at a time
    (30 drones on configs/sitl-30.toml: 84 s)."""
    return max(JOIN_TIMEOUT_S, 60.0 + 3.0 * drones)


def land_timeout_s(drones: int) -> float:
    """How long the demo waits for every drone to land: the leave's layers empty one drone at
    a time (30 drones: the last one 98 s after the land command)."""
    return max(LAND_TIMEOUT_S, 30.0 + 4.0 * drones)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--drones", type=int_in("--drones", 1, DEMO_DRONES_MAX), default=5,
                   help=f"number of drones (default 5, at most {DEMO_DRONES_MAX})")
    p.add_argument("--config", type=Path, default=None,
                   help="swarm TOML (default configs/sitl.toml)")
    p.add_argument("--formation-s", type=seconds_in("--formation-s", 3600.0), default=40.0,
                   help="seconds of formation after every drone has joined (default 40)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="logs and figures folder")
    p.add_argument("--secure", action="store_true",
                   help="fly on the mtls profile with fresh keys in OUT/keys (docs: Security)")
    p.add_argument("--console", metavar="HOST:PORT", default=CONSOLE_LISTEN,
                   help=f"serve the operator console here while it flies (default "
                   f"{CONSOLE_LISTEN}; 'off': none)")
    p.add_argument("--model", choices=["point", "multirotor"], default=None,
                   help="the SITL's vehicle model: point (default) or multirotor, a rigid body "
                        "flown by PX4's cascade (docs: Real airframe)")
    p.add_argument("--wind", type=float_in("--wind", 0.0, 20.0), default=None, metavar="M_S",
                   help="steady wind in m/s, with turbulence (implies --model multirotor)")
    p.add_argument("--sensing", choices=["mocap", "rtk", "gps"], default=None,
                   help="position-estimate error profile (default: the truth)")


def sitl_args(args: argparse.Namespace) -> list[str]:
    """The SITL flags of the demo's ``--model``, ``--wind`` and ``--sensing``; ``--wind`` on
    ``--model point`` is a ConfigError (the point model has no drag)."""
    model = args.model or ("multirotor" if args.wind is not None else "point")
    if model == "point" and args.wind:
        raise ConfigError("--wind", "needs --model multirotor (the point model has no drag)")
    out = ["--model", model]
    if args.wind is not None:
        out += ["--wind", f"{args.wind:g}"]
    if args.sensing is not None:
        out += ["--sensing", args.sensing]
    return out


def run(args: argparse.Namespace) -> int:
    return run_demo(args.config, args.drones, args.formation_s, args.out, args.secure,
                    console=None if args.console == "off" else args.console,
                    sitl=sitl_args(args))


def start_console(config: Path, listen: str, say: Callable[[str], None]
                  ) -> subprocess.Popen[bytes] | None:
    """``companion console`` on ``config`` as its operator, its address said; ``None`` (and
    why) if it could not start (the port taken, say): the demo flies without it."""
    p = subprocess.Popen([sys.executable, "-m", "companion", "console", "--config",
                          str(config), "--listen", listen, "--operator",
                          load_config(config).security.operator],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert p.stdout is not None
    line = p.stdout.readline().decode(errors="replace").strip()
    if not line.startswith("console: "):
        say(f"no console: {line or 'it exited'}")
        stop_console(p)
        return None
    say(f"operator console: {line.split()[1]} (open it in a browser while the demo flies)")
    return p


def stop_console(p: subprocess.Popen[bytes] | None) -> None:
    if p is None:
        return
    if p.poll() is None:
        os.kill(p.pid, signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
    if p.stdout is not None:
        p.stdout.close()


def secure_demo_config(config: Path, drones: int, out: Path) -> Path:
    """``config`` on the ``mtls`` profile, with fresh keys for ``drones`` drones in ``out/keys``.

    Writes ``out/swarm-secure.toml`` (relative paths of ``config`` made absolute) and returns it.
    """
    import tomli_w

    from companion.config.load import resolve_relative_paths
    from companion.link.swarm.certs import write_swarm_keys

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python 3.10: the same parser, as a package
        import tomli as tomllib

    data = tomllib.loads(config.read_text(encoding="utf-8"))
    resolve_relative_paths(data, config.resolve().parent)
    keys = (out / "keys").resolve()
    security = data.setdefault("security", {})
    security.update(profile="mtls", keys_dir=str(keys))
    operators = security.setdefault("operators", ["operator"])
    data.setdefault("swarm", {})["drones"] = list(range(1, drones + 1))
    routers = []
    if data.get("zenoh", {}).get("topology") == "router":  # the router's certificate too
        routers = [security.setdefault("router", "router")]
    write_swarm_keys(keys, str(data["swarm"].get("name", "sitl")), range(1, drones + 1),
                     operators, routers)
    path = out / "swarm-secure.toml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def _fly(run: SwarmRun, drones: int, formation_s: float, say: Callable[[str], None]) -> bool:
    """Take off, join, fly ``formation_s`` in formation and land; whether all went well."""
    ok = True
    try:
        say(f"starting the SITL fleet and {drones} companions (logs in {run.out}/)")
        run.start()
        say("taking off and joining the curve")
        if not run.wait_until(lambda: run.all_in(State.FORMATION), join_timeout_s(drones),
                              say):
            say("not every drone reached the formation: " + run.progress_line())
            ok = False
        else:
            say(f"all {drones} in formation; flying {formation_s:g} s")
            run.wait_until(lambda: False, formation_s, say)
        say("landing the swarm")
        if not run.command("land"):
            say("no drone heard the land command")
        codes = run.wait_exit(land_timeout_s(drones))
        bad = {i: c for i, c in codes.items() if c != 0}
        if bad:
            say(f"drones that did not land normally (exit codes): {bad}")
            ok = False
    except (LinkError, RuntimeError) as exc:
        say(f"failed: {exc}")
        ok = False
    except KeyboardInterrupt:
        say("interrupted: landing everyone")
        ok = False
    finally:
        run.stop()
    return ok


def _report(run: SwarmRun, out: Path, say: Callable[[str], None]) -> Summary | None:
    """Analyse the flight logs, print the summary and the SITL's truth, write the figures."""
    try:
        log = read_flight_logs(run.log_dir)
    except Exception as exc:
        say(f"no flight logs to analyse: {exc}")
        return None
    summary = summarize(log)
    print(format_summary(summary))
    sep = run.sitl_exit.get("min_separation_flying_m")
    if sep is not None:
        print(f"SITL ground truth: closest approach {sep} m (a flying drone to any other, "
              "landed or not)")
    write_figures(log, out, "--out", to_stderr=False)
    return summary


def check_listed_drones(config: Path, drones: int) -> None:
    """A config that lists ``swarm.drones`` is flown with exactly those: ids 1 … ``drones``
    (the demo's vehicles). Raises :class:`ConfigError` naming the key otherwise."""
    listed = tuple(load_config(config).swarm.drones)
    if not listed or listed == tuple(range(1, drones + 1)):
        return
    if listed == tuple(range(1, len(listed) + 1)):
        fix = f"lists drones 1 … {len(listed)}: pass --drones {len(listed)}"
    else:
        fix = (f"lists drones {', '.join(str(i) for i in listed)}: the demo flies ids "
               f"1 … N only")
    raise ConfigError("swarm.drones", f"{config} {fix} (the demo was asked for 1 … {drones})")


def run_demo(config: Path | None, drones: int, formation_s: float, out: Path,
             secure: bool = False, console: str | None = None, *,
             sitl: Sequence[str] = ()) -> int:
    """Fly the demo; 0 when the formation converged (5 %) and every drone landed."""
    t0 = time.monotonic()

    def say(text: str) -> None:
        print(f"[demo {time.monotonic() - t0:5.1f} s] {text}", flush=True)

    if drones < 1:
        print("config error: --drones: must be ≥ 1", file=sys.stderr)
        return 2
    config = config or DEFAULT_CONFIG
    if secure:
        config = secure_demo_config(config, drones, out)
        say(f"secure profile: mutual TLS with keys in {out / 'keys'}/, config {config}")
    check_listed_drones(config, drones)
    run = SwarmRun(config, drones, out, sitl_args=sitl)
    page = None
    try:
        run.start_routers()  # zenoh.topology = "router": before anyone needs them
        if run.routers:
            say(f"{len(run.routers)} Zenoh router(s) up (companion router, pid "
                f"{', '.join(str(p.pid) for p in run.routers.values())})")
        page = start_console(config, console, say) if console else None
        ok = _fly(run, drones, formation_s, say)
    except RuntimeError as exc:  # a router that did not start
        say(f"failed: {exc}")
        run.stop()
        ok = False
    finally:
        stop_console(page)
    summary = _report(run, out, say)
    if summary is not None:
        say(f"replay it: companion console --replay {run.log_dir}")
    if summary is None:
        return EXIT_FAILED
    if summary.time_to_spacing_5pct_s is None:
        say("the formation did not converge to 5 % spacing")
        ok = False
    return EXIT_OK if ok else EXIT_FAILED
