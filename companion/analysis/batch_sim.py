"""``companion sim``: N double-integrator agents flown by the same controller as a drone.

No network and no autopilot: each tick every agent measures its position (plus optional
noise), reads its ring neighbours' phases as they were published on the previous tick (plus
an optional message delay, extrapolated by their phase rates, as the companion does), runs
:meth:`Controller.step` on the whole swarm at once, and integrates ``p̈ = u`` exactly over the
tick. The ring is re-derived from phase order every tick, as the companion derives it from the
roster. Seeded: the same config and seed give the same flight.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config.schema import SwarmConfig
from companion.errors import ConfigError
from companion.law.control import Controller
from companion.law.ops import ARRAY
from companion.logs.flight_log import COLUMNS, FlightLog, FlightLogWriter, LogRow, log_meta

MAX_LOG_ROWS = 5_000_000


@dataclass(frozen=True)
class RingIndex:
    """Leading and lagging neighbour index of every agent (−1 when alone)."""

    lead: NDArray[np.int64]
    lag: NDArray[np.int64]

    @staticmethod
    def by_phase(phase_rad: NDArray[np.float64]) -> RingIndex:
        n = len(phase_rad)
        order = np.argsort(phase_rad % (2 * math.pi), kind="stable")
        lead = np.empty(n, dtype=np.int64)
        lag = np.empty(n, dtype=np.int64)
        lead[order] = np.roll(order, -1)
        lag[order] = np.roll(order, 1)
        if n == 1:
            lead[:] = lag[:] = -1
        return RingIndex(lead, lag)


def initial_state(cfg: SwarmConfig, rng: np.random.Generator) -> tuple[NDArray[Any], NDArray[Any]]:
    """Random phases on the curve, offset by ``sim.start_spread_m`` (1 σ); at rest. NED."""
    n = cfg.sim.agents
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    pts = cfg.make_curve().points(phases) + rng.normal(0.0, cfg.sim.start_spread_m, (n, 3))
    return cfg.curve_frame().points_to_ned(pts), np.zeros((n, 3))


def simulate(
    cfg: SwarmConfig,
    record: bool = True,
    controller: Controller | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> FlightLog | None:
    """Fly the configured swarm for ``sim.duration_s``; return the flight log if ``record``.

    ``controller`` replaces the one the config builds (tests use it to fly the paper's printed
    consensus sign, which the config cannot ask for).
    """
    sim, ctl = cfg.sim, controller or cfg.controller()
    n, dt = sim.agents, 1.0 / cfg.control.rate_hz
    steps, log_every = _log_plan(cfg, record)
    rng = np.random.default_rng(sim.seed)
    pos, vel = initial_state(cfg, rng)
    delay_ticks = int(round(sim.neighbour_delay_s / dt))

    def measure() -> NDArray[np.float64]:
        if sim.position_noise_m > 0:
            noisy: NDArray[np.float64] = pos + rng.normal(0.0, sim.position_noise_m, pos.shape)
            return noisy
        return pos

    meas = measure()
    phase0 = ctl.phase(meas[:, 0], meas[:, 1], meas[:, 2], ARRAY)
    published: deque[tuple[NDArray[Any], NDArray[Any]]] = deque(maxlen=delay_ticks + 1)
    published.append((phase0, np.full(n, cfg.control.phase_rate_rad_s)))
    rec: dict[str, list[NDArray[Any]]] = {c: [] for c in COLUMNS if c != "state"}

    for k in range(steps + 1):
        old_phase, old_rate = published[0]
        age_s = (len(published)) * dt
        seen = old_phase + old_rate * age_s  # neighbours' phases extrapolated to now
        ring = RingIndex.by_phase(seen)
        lead_ph = np.where(ring.lead >= 0, seen[ring.lead], np.nan)
        lag_ph = np.where(ring.lag >= 0, seen[ring.lag], np.nan)
        out = ctl.step(
            (meas[:, 0], meas[:, 1], meas[:, 2]), (vel[:, 0], vel[:, 1], vel[:, 2]),
            lead_ph, lag_ph, ARRAY,
        )
        rate = out.phase_rate_rad_s
        if record and k % log_every == 0:
            _record(rec, k * dt, n, out, ring, lead_ph, lag_ph, meas, vel, rate)
        if k == steps:
            break
        acc = np.stack(out.acc_cmd_ned_m_s2, axis=-1)
        pos = pos + vel * dt + 0.5 * acc * dt * dt
        vel = vel + acc * dt
        meas = measure()
        published.append((out.phase_rad, rate))
        if progress is not None:
            progress(k + 1, steps)

    if not record:
        return None
    cols: dict[str, NDArray[Any]] = {c: np.concatenate(v) for c, v in rec.items()}
    cols["state"] = np.full(len(cols["t_s"]), "formation", dtype=object)
    meta = log_meta(cfg, source="sim")
    return FlightLog(cols, {i + 1: {**meta, "agent_id": i + 1} for i in range(n)})


def _log_plan(cfg: SwarmConfig, record: bool) -> tuple[int, int]:
    """Control ticks to fly, and every how many ticks a row is logged (bounded in total)."""
    sim, rate_hz = cfg.sim, cfg.control.rate_hz
    steps = int(round(sim.duration_s * rate_hz))
    log_every = max(1, int(round(rate_hz / sim.log_rate_hz))) if sim.log_rate_hz else 1
    rows = (steps // log_every + 1) * sim.agents
    if record and rows > MAX_LOG_ROWS:
        raise ConfigError("sim.log_rate_hz", f"{rows:,} log rows is too many; lower "
                          "sim.log_rate_hz (--log-rate-hz) or pass --no-log")
    return steps, log_every


def _record(rec: dict[str, list[Any]], t: float, n: int, out: Any, ring: RingIndex,
            lead_ph: Any, lag_ph: Any, meas: Any, vel: Any, rate: Any) -> None:
    ids = np.arange(1, n + 1)
    row = LogRow(
        t_s=np.full(n, t), id=ids, state=None, phase_rad=out.phase_rad, phase_rate_rad_s=rate,
        lead_id=np.where(ring.lead >= 0, ring.lead + 1, -1), lead_phase_rad=lead_ph,
        lag_id=np.where(ring.lag >= 0, ring.lag + 1, -1), lag_phase_rad=lag_ph,
        n_live=np.full(n, n),
        x_m=meas[:, 0], y_m=meas[:, 1], z_m=meas[:, 2],
        vx_m_s=vel[:, 0], vy_m_s=vel[:, 1], vz_m_s=vel[:, 2],
        xd_m=out.pos_ref_ned_m[0], yd_m=out.pos_ref_ned_m[1], zd_m=out.pos_ref_ned_m[2],
        vxd_m_s=out.vel_ref_ned_m_s[0], vyd_m_s=out.vel_ref_ned_m_s[1],
        vzd_m_s=out.vel_ref_ned_m_s[2],
        ax_cmd_m_s2=out.acc_cmd_ned_m_s2[0], ay_cmd_m_s2=out.acc_cmd_ned_m_s2[1],
        az_cmd_m_s2=out.acc_cmd_ned_m_s2[2], saturated=out.saturation,
        latency_ms=np.full(n, np.nan),
    )
    for c, v in zip(COLUMNS, row.values(), strict=True):
        if c == "state":
            continue  # every simulated agent is in formation (added once at the end)
        rec[c].append(np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy())


def write_sim_log(log: FlightLog, out_dir: str | Path) -> list[Path]:
    """Write a simulated flight as one flight-log file per agent in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("agent-*.csv"):
        old.unlink()
    paths = []
    ids = log.columns["id"]
    for agent in log.agent_ids():
        mask = ids == agent
        path = out / f"agent-{agent:03d}.csv"
        with FlightLogWriter(path, log.meta[agent]) as w:
            w.write_columns({c: v[mask] for c, v in log.columns.items()})
        paths.append(path)
    return paths
