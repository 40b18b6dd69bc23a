"""``companion sim``: the batch simulation of N double-integrator agents (no network)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.analysis.batch_sim import simulate, write_sim_log
from companion.analysis.summary import format_summary, summarize
from companion.commands.args import EXIT_OK, write_figures
from companion.config.load import load_config, set_path
from companion.errors import ConfigError

#: Each flag → the config key it overrides.
FLAGS = {
    "agents": "sim.agents", "duration": "sim.duration_s", "curve": "curve.type",
    "radius": "curve.radius_m", "feedforward": "control.feedforward", "seed": "sim.seed",
    "accel_max": "limits.accel_max_m_s2", "speed_max": "limits.speed_max_m_s",
    "noise": "sim.position_noise_m", "delay": "sim.neighbour_delay_s",
    "spread": "sim.start_spread_m", "log_rate_hz": "sim.log_rate_hz",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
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


def overrides(args: argparse.Namespace, flags: dict[str, str]) -> dict[str, Any]:
    """The config keys the given flags set (``None``: not given)."""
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


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, overrides=overrides(args, FLAGS))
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
        write_figures(log, args.out, "--out", args.json)
    return EXIT_OK
