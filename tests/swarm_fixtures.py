"""Helpers for the real-stack swarm tests: a swarm TOML of one's own, and the SITL's truth."""

from __future__ import annotations

import csv
import math
import time
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from companion.ground.rehearsal import SwarmRun
from tests.workers import free_tcp_base, free_udp_base, on_every_cpu


def write_config(tmp_path: Path, extra: str = "", name: str = "swarm.toml",
                 swarm: str = "") -> Path:
    """A swarm TOML with a unique swarm name and free Zenoh ports (tests can run side by side);
    ``swarm`` is added to its ``[swarm]`` table (lines), ``extra`` appended (more tables)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = tmp_path / name
    cfg.write_text(f'[swarm]\nname = "t{uuid.uuid4().hex[:10]}"\n{swarm}'
                   f"[zenoh]\nport_base = {free_tcp_base(17)}\n{extra}")
    return cfg


def swarm_run(config_path: Path, drones: int, out_dir: Path, **kwargs: Any) -> SwarmRun:
    """A :class:`SwarmRun` whose SITL is on ports of this test worker's own
    (:func:`tests.workers.free_udp_base`) unless ``base_port`` is given, and on every CPU
    (:func:`tests.workers.on_every_cpu`); while it waits, it resumes a drone held for an
    overloaded loop, as the operator would (``SwarmRun.resume_overloaded``: the flights share
    two cores, and that hold waits for the operator by design)."""
    if kwargs.get("base_port") is None:
        kwargs["base_port"] = free_udp_base(drones)
    kwargs.setdefault("sitl_preexec", on_every_cpu)
    kwargs.setdefault("resume_overloaded", True)
    return SwarmRun(config_path, drones, out_dir, **kwargs)


def side_by_side(*flights: Callable[[int], Any], drones: int) -> list[Any]:
    """Fly ``flights`` at the same time, each ``flight(udp_base_port)`` on its own SITL and
    Zenoh ports: a comparison under the same machine load, in the time of one flight. The
    ports are picked here, one after the other (the pickers are not made for threads)."""
    bases = [free_udp_base(drones) for _ in flights]
    with ThreadPoolExecutor(len(flights)) as pool:
        futures = [pool.submit(f, b) for f, b in zip(flights, bases, strict=True)]
        return [f.result() for f in futures]


def truth_rows(run: SwarmRun) -> list[dict[str, str]]:
    """The SITL's ground-truth log of ``run`` (see README "Ground-truth log")."""
    with (run.out / "truth.csv").open() as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def closest_flying_m(run: SwarmRun, since_s: float = 0.0) -> float:
    """Closest approach in the truth log from ``since_s`` on between a flying vehicle and any
    other, landed or not (a drone landing onto a landed one is a collision)."""
    return _closest(r for r in truth_rows(run) if float(r["t_s"]) >= since_s)


def _closest(rows: Iterable[dict[str, str]]) -> float:
    by_t: dict[str, list[tuple[tuple[float, float, float], bool]]] = {}
    for r in rows:
        by_t.setdefault(r["t_s"], []).append(
            ((float(r["n_m"]), float(r["e_m"]), float(r["d_m"])), r["landed"] == "0"))
    return min((math.dist(a, b) for pts in by_t.values() for i, (a, fa) in enumerate(pts)
                for b, fb in pts[i + 1:] if fa or fb), default=math.inf)

def truth_time_s(run: SwarmRun) -> float:
    """Now on the SITL's truth-log clock (seconds since its ready line)."""
    assert run.sitl is not None
    return time.monotonic() - run.sitl.ready_monotonic


def closest_flying_between_m(run: SwarmRun, from_s: float, to_s: float) -> float:
    """Closest approach in the truth log within [from_s, to_s) between a flying vehicle and any
    other, landed or not."""
    return _closest(r for r in truth_rows(run) if from_s <= float(r["t_s"]) < to_s)


def spacing_error_pct(run: SwarmRun, from_unix_s: float, to_unix_s: float) -> float | None:
    """The formation's worst relative gap error (%), median over [from_unix_s, to_unix_s) of
    wall time, from the companions' flight logs (None: no formation rows in it)."""
    from companion.analysis.summary import spacing_series, time_zero
    from companion.logs.reading import read_flight_logs

    log = read_flight_logs(run.log_dir)
    series = spacing_series(log)
    if series is None:
        return None
    t_unix = time_zero(log) + series.t_s
    inside = (t_unix >= from_unix_s) & (t_unix < to_unix_s)
    return float(np.median(series.error_frac[inside])) * 100.0 if inside.any() else None


def assert_ulog_and_csv_agree(csv: dict, px4: dict, speed_max_m_s: float = 3.0) -> None:
    """``companion analyze --json`` of one flight's companion CSVs (``csv``) and of its PX4
    ULogs (``px4``) tell the same story: drones, spacing times, separation and RMSE.

    PX4 stamps a setpoint when it arrives, the sample→setpoint latency after the companion's
    reference, so a ULog's RMSE may exceed the CSV's by as far as a reference moves in that
    time (``speed_max_m_s``: ``limits.speed_max_m_s``; seen in a loaded pool: 15 ms median
    latency, 0.8 mm in the CSV against 14.7 mm in the ULog)."""
    lag_m = speed_max_m_s * (csv["latency_ms_median"] or 0.0) / 1e3
    assert px4["agents"] == csv["agents"] and px4["n_live"] == px4["agents"]
    assert csv["time_to_spacing_5pct_s"] is not None and px4["time_to_spacing_5pct_s"] is not None
    assert abs(px4["time_to_spacing_5pct_s"] - csv["time_to_spacing_5pct_s"]) < 2.0
    assert abs(px4["final_spacing_error_pct"] - csv["final_spacing_error_pct"]) < 2.0
    assert abs(px4["formation_duration_s"] - csv["formation_duration_s"]) < 2.0
    assert abs(px4["min_separation_m"] - csv["min_separation_m"]) < 0.2
    for agent, r in csv["rmse_m"].items():
        for ax, v in r.items():
            u = px4["rmse_m"][agent][ax]
            assert u < 3 * v + 0.01 + lag_m and v < 3 * u + 0.01, (agent, ax, v, u, lag_m)
