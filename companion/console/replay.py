"""A flight's logs as the console's frames: ``companion console --replay DIR``.

The logs are read by :func:`companion.logs.reading.read_flight` (the companion's CSVs or PX4's
ULogs, what ``analyze`` reads). Each drone's row nearest before each instant of a
:data:`RATE_HZ` grid becomes the state it would have announced, and the very
:class:`~companion.console.feed.FrameBuilder` of the live console turns those into frames,
events and figures; the page then plays them itself (timeline, 1–8×). What the logs do not
hold (the autopilot's mode, battery, GNSS, link figures) is left empty.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.console.feed import FrameBuilder
from companion.flight.machine import State
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AgentState
from companion.logs.flight_log import FlightLog

#: Frames per second of the replay.
RATE_HZ = 10.0
#: A drone whose newest row is older than this at an instant is not drawn live there, s.
STALE_S = 1.0
_COLUMNS = ("state", "phase_rad", "phase_rate_rad_s", "n_live", "x_m", "y_m", "z_m",
            "xd_m", "yd_m", "zd_m")


def _code(label: object) -> int:
    try:
        return int(State[str(label).upper()])
    except KeyError:
        return int(State.FORMATION)  # a ULog knows no companion state: it flew


def _num(v: float) -> float:
    return float(v) if math.isfinite(v) else 0.0


def _state_at(cols: dict[str, NDArray[Any]], k: int, agent: int) -> AgentState:
    """Drone ``agent``'s row ``k`` as the state message it would have sent."""
    pos = (float(cols["x_m"][k]), float(cols["y_m"][k]), float(cols["z_m"][k]))
    ref = (float(cols["xd_m"][k]), float(cols["yd_m"][k]), float(cols["zd_m"][k]))
    return AgentState(agent_id=agent, seq=k, time_s=float(cols["t_s"][k]),
                      phase_rad=_num(cols["phase_rad"][k]),
                      phase_rate_rad_s=_num(cols["phase_rate_rad_s"][k]),
                      flight_state=_code(cols["state"][k]),
                      n_live=int(_num(cols["n_live"][k])), pos_error_m=math.dist(pos, ref),
                      pos_ned_m=pos)


def replay_frames(log: FlightLog, rate_hz: float = RATE_HZ) -> dict[str, Any]:
    """``{"t0": first row's time, "duration": s, "frames": [...], "events": [...]}``; each
    frame's ``t`` is seconds since ``t0``."""
    c = log.columns
    per: dict[int, dict[str, NDArray[Any]]] = {}
    for agent in log.agent_ids():
        m = c["id"] == agent
        per[agent] = {k: c[k][m] for k in ("t_s", *_COLUMNS) if k in c}
    t0 = float(np.min(c["t_s"])) if len(log) else 0.0
    t1 = float(np.max(c["t_s"])) if len(log) else 0.0
    builder = FrameBuilder(expected=tuple(per), state_every=1)
    frames = []
    for t in np.arange(t0, t1 + 1e-9, 1.0 / rate_hz):
        roster: dict[int, Received] = {}
        for agent, cols in per.items():
            k = int(np.searchsorted(cols["t_s"], t, side="right")) - 1
            if k >= 0 and t - cols["t_s"][k] <= STALE_S:
                roster[agent] = Received(_state_at(cols, k, agent), float(cols["t_s"][k]))
        f = builder.frame(float(t), frozenset(roster), roster, {})
        f["t"] = round(float(t) - t0, 3)
        for e in f["events"]:
            e["t"] = round(e["t"] - t0, 3)
        del f["enabled"]
        frames.append(f)
    return {"type": "replay", "t0": t0, "duration": round(t1 - t0, 3), "frames": frames,
            "events": [e for f in frames for e in f["events"]]}


def load_replay(path: Path) -> dict[str, Any]:
    """Read the logs at ``path`` (CSV or ULog; ``FlightLogError`` if they cannot be) and
    make the replay."""
    from companion.logs.reading import read_flight

    return replay_frames(read_flight(path))
