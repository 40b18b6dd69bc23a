"""Flight runs in a folder of flight logs: which files belong to one flight.

A companion never overwrites a log: each start writes ``agent-<id>-<UTC start>.csv`` beside
the old ones (a service restarting after a crash keeps the crash's log). A folder of logs
collected from several drones therefore holds several flights. A **run** is a set of files
whose time spans (the swarm clock of their rows, :mod:`companion.drone.swarm_clock`) overlap or
follow within :data:`RUN_GAP_S` of each other — one flight, including a drone that restarted
during it. A run is named after its first row's time, ``run-YYYYmmdd-HHMMSS`` (UTC);
``companion analyze DIR`` takes the newest run unless ``--run NAME`` names another, and
``--list-runs`` lists them.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from companion.errors import FlightLogError

if TYPE_CHECKING:
    from companion.config.schema import SwarmConfig

#: Files whose spans are closer than this belong to one run (s).
RUN_GAP_S = 60.0


@dataclass
class Run:
    name: str
    start_s: float
    end_s: float
    files: list[Path]


def run_name(start_unix_s: float) -> str:
    t = dt.datetime.fromtimestamp(start_unix_s, tz=dt.timezone.utc)  # not datetime.UTC (3.11+)
    return "run-" + t.strftime("%Y%m%d-%H%M%S")


def group_runs(spans: Sequence[tuple[Path, float, float]]) -> list[Run]:
    """Runs, oldest first, from ``(file, first t_s, last t_s)`` of each non-empty log."""
    runs: list[Run] = []
    for path, t0, t1 in sorted(spans, key=lambda s: s[1]):
        if runs and t0 <= runs[-1].end_s + RUN_GAP_S:
            runs[-1].files.append(path)
            runs[-1].end_s = max(runs[-1].end_s, t1)
        else:
            runs.append(Run(run_name(t0), t0, t1, [path]))
    return runs


def choose(runs: list[Run], name: str | None, where: str) -> Run:
    """The run called ``name`` (``None``: the newest); a :class:`FlightLogError` otherwise."""
    if not runs:
        raise FlightLogError(where, "the flight log has no rows")
    if name is None:
        return runs[-1]
    for r in runs:
        if r.name == name:
            return r
    raise FlightLogError(where, f"no run {name!r} here (runs: "
                         f"{', '.join(r.name for r in runs)})")


def log_path(cfg: SwarmConfig, drone_id: int, log_dir: Path | None) -> Path:
    """A new file for this run, beside the old ones: ``agent-NNN-YYYYmmdd-HHMMSS[-k].csv``
    (UTC start; a restart never overwrites the log of the run before, see
    :func:`group_runs`)."""
    folder = log_dir or Path(cfg.log.dir)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    path = folder / f"agent-{drone_id:03d}-{stamp}.csv"
    k = 1
    while path.exists():
        k += 1
        path = folder / f"agent-{drone_id:03d}-{stamp}-{k}.csv"
    return path
