"""``companion status``: a live table of the swarm, from liveliness and the low-rate roster.

The table is computed by :func:`swarm_rows` (pure) and drawn with rich.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from rich.console import Console
from rich.live import Live
from rich.table import Table

from companion.config.schema import SwarmConfig
from companion.drone.air_hold import HoldWhy
from companion.flight.checks import failsafe_text
from companion.flight.machine import IN_RING, State
from companion.law.ring import ring_neighbours, wrap_2pi
from companion.link.swarm.neighbours import RosterView
from companion.link.swarm.store import Received
from companion.link.swarm.wire import (
    AP_ARMED,
    AP_LOCAL_OK,
    FLIGHT_MODES,
    GUARD_ACTIVE,
    UNKNOWN_U8,
    AgentState,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Row:
    agent_id: int
    state: str
    phase_rad: float
    gap_ahead_rad: float | None
    gap_behind_rad: float | None
    spacing_error_pct: float | None
    pos_error_m: float
    n_live: int
    age_s: float
    cmd_accepted: int = 0
    cmd_refused: int = 0
    autopilot: str = "–"  # the autopilot's own view: mode, armed, battery, GPS/EKF
    alerts: str = ""  # its separation guard pushing, its last failsafe


def hold_text(s: AgentState) -> str | None:
    """Why the drone that sent ``s`` holds in the air (air_hold.py), and for how long (None:
    it does not)."""
    if s.flight_state != State.HOLDING:
        return None
    try:
        why = HoldWhy(s.hold_why).text or "PX4 Hold"
    except ValueError:
        why = f"reason {s.hold_why}"
    return f"{s.state_age_s:.0f} s: {why}"


def _state_label(s: AgentState) -> str:
    """The flight state; a drone holding in the air with how long and why."""
    try:
        label = State(s.flight_state).label
    except ValueError:
        return f"?{s.flight_state}"
    held = hold_text(s)
    return label if held is None else f"{label} {held}"


def swarm_rows(roster: dict[int, Received], live: frozenset[int], now_s: float,
               expected: tuple[int, ...] = ()) -> list[Row]:
    """One row per live drone, and one per expected drone that is not live ("missing").

    ``now_s`` is this computer's monotonic time: ages and phases go by arrival time, so a
    drone whose wall clock is off shows right. Gaps are measured among the drones in the ring.
    """
    ring_codes = {int(s) for s in IN_RING}
    entries = {i: r for i, r in roster.items() if i in live}
    ring = {i: r.state.phase_rad + r.state.phase_rate_rad_s * max(0.0, now_s - r.rx_mono_s)
            for i, r in entries.items() if r.state.flight_state in ring_codes}
    target = TWO_PI / len(ring) if ring else None
    rows = []
    for i in sorted(live | set(expected)):
        r = entries.get(i)
        if r is None:
            label = "alive, no roster yet" if i in live else "missing"
            rows.append(Row(agent_id=i, state=label, phase_rad=math.nan, gap_ahead_rad=None,
                            gap_behind_rad=None, spacing_error_pct=None, pos_error_m=math.nan,
                            n_live=0, age_s=math.nan))
            continue
        s = r.state
        ahead = behind = err = None
        if i in ring and len(ring) > 1 and target is not None:
            lead, lag = ring_neighbours(i, ring[i], ring)
            ahead = wrap_2pi(ring[lead] - ring[i])
            behind = wrap_2pi(ring[i] - ring[lag])
            err = 100.0 * max(abs(ahead - target), abs(behind - target)) / target
        rows.append(Row(agent_id=i, state=_state_label(s),
                        phase_rad=wrap_2pi(s.phase_rad), gap_ahead_rad=ahead, gap_behind_rad=behind,
                        spacing_error_pct=err, pos_error_m=s.pos_error_m, n_live=s.n_live,
                        age_s=now_s - r.rx_mono_s, cmd_accepted=s.cmd_accepted,
                        cmd_refused=s.cmd_rejected, autopilot=autopilot_view(s),
                        alerts=alerts_text(s)))
    return rows


GPS_FIX = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float",
           6: "RTK fixed", 7: "static", 8: "PPP"}


def accuracy_text(s: AgentState) -> str | None:
    """``±0.018/0.022 m``: the reported accuracy, eph/epv (``None``: not reported)."""
    if s.eph_m < 0.0 and s.epv_m < 0.0:
        return None
    return "±" + "/".join("?" if a < 0.0 else f"{a:.3f}" for a in (s.eph_m, s.epv_m)) + " m"


def alerts_text(s: AgentState) -> str:
    """``guard, failsafe: geofence`` — its separation guard pushing it, its last failsafe."""
    fs = failsafe_text(s.failsafe)
    return ", ".join((["guard"] if s.autopilot_flags & GUARD_ACTIVE else [])
                     + ([f"failsafe: {fs}"] if fs else []))


def autopilot_view(s: AgentState) -> str:
    """``OFFBOARD armed 87% 3D ±0.018/0.022 m EKF ok`` — the autopilot's mode, armed state,
    battery, GPS fix and accuracy, EKF."""
    mode = FLIGHT_MODES[s.flight_mode] if s.flight_mode < len(FLIGHT_MODES) else "?"
    parts = [mode, "armed" if s.autopilot_flags & AP_ARMED else "disarmed"]
    if s.battery_pct != UNKNOWN_U8:
        parts.append(f"{s.battery_pct}%")
    if s.gps_fix != UNKNOWN_U8:
        parts.append(GPS_FIX.get(s.gps_fix, f"fix {s.gps_fix}"))
    acc = accuracy_text(s)
    if acc:
        parts.append(acc)
    parts.append("EKF ok" if s.autopilot_flags & AP_LOCAL_OK else "EKF not ok")
    return " ".join(parts)


def _num(v: float | None, fmt: str) -> str:
    return "–" if v is None or math.isnan(v) else format(v, fmt)


def render(cfg: SwarmConfig, rows: list[Row]) -> Table:
    n_ring = sum(1 for r in rows if r.gap_ahead_rad is not None)
    missing = [r.agent_id for r in rows if r.state == "missing"]
    title = (f"swarm '{cfg.swarm.name}': {len(rows) - len(missing)} live, {n_ring} in formation"
             + (f", MISSING {missing}" if missing else "")
             + (f", target gap {TWO_PI / n_ring:.3f} rad" if n_ring else ""))
    t = Table(title=title)
    for col in ("id", "state", "phase rad", "gap ahead", "gap behind", "spacing err %",
                "pos err m", "N_live", "age s", "cmds ok/refused", "autopilot", "alerts"):
        t.add_column(col, justify="left" if col == "state" else "right", no_wrap=True)
    for r in rows:
        t.add_row(str(r.agent_id), r.state, _num(r.phase_rad, ".3f"), _num(r.gap_ahead_rad, ".3f"),
                  _num(r.gap_behind_rad, ".3f"), _num(r.spacing_error_pct, ".1f"),
                  _num(r.pos_error_m, ".3f"), str(r.n_live) if r.n_live else "–",
                  _num(r.age_s, ".1f"), f"{r.cmd_accepted}/{r.cmd_refused}", r.autopilot,
                  r.alerts)
    return t


def _snapshot(view: RosterView, expected: tuple[int, ...]) -> list[Row]:
    return swarm_rows(view.roster_received(), view.live_ids(), time.monotonic(), expected)


def run_status(cfg: SwarmConfig, once: bool = False, wait_s: float = 1.5) -> int:
    """Show the table until Ctrl-C (or once, after ``wait_s``). 0, or 1 if nobody was seen."""
    from companion.link.swarm.session import zenoh_json5
    from companion.link.swarm.zenoh_link import RosterWatcher

    console = Console()
    if not console.is_terminal:  # piped into a file or a script: do not squeeze the columns
        console = Console(width=200)
    with RosterWatcher(zenoh_json5(cfg, None), cfg.swarm.name) as watcher:
        if once:
            time.sleep(wait_s)
            rows = _snapshot(watcher, cfg.swarm.drones)
            console.print(render(cfg, rows))
            return 0 if any(r.state != "missing" for r in rows) else 1
        try:
            with Live(render(cfg, []), console=console, refresh_per_second=4) as live:
                while True:
                    time.sleep(0.5)
                    live.update(render(cfg, _snapshot(watcher, cfg.swarm.drones)))
        except KeyboardInterrupt:
            return 0
