"""What the console's page shows, computed from what the swarm says (pure: no sockets, no loop).

A *frame* is one JSON-able picture of the swarm at one instant: a row per drone (its newest
state, whichever of the roster and the full-rate stream brought it last), its ring neighbours,
the gaps, and the swarm's figures. The live console (:mod:`companion.console.live`) and the
replay (:mod:`companion.console.replay`) both build frames with :class:`FrameBuilder`, so the
page draws one format. What is computed from the ring (gaps, spacing error) is
:func:`companion.ground.status_table.swarm_rows`'s, the very numbers ``companion status``
prints; which commands a drone would take is read from
:data:`companion.flight.machine.TRANSITIONS`, never restated here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from companion.flight.checks import failsafe_text
from companion.flight.machine import AIRBORNE, IN_RING, OPERATOR_COMMANDS, TRANSITIONS, State
from companion.ground.status_table import GPS_FIX, Row, hold_text, swarm_rows
from companion.law.ring import ring_neighbours
from companion.link.swarm.store import Received
from companion.link.swarm.wire import (
    AP_ARMED,
    AP_IN_AIR,
    AP_LOCAL_OK,
    FLIGHT_MODES,
    FORMATION_HELD,
    GUARD_ACTIVE,
    UNKNOWN_U8,
    AgentState,
)

#: The console's buttons: action → the operator command it sends. ``start`` and ``resume`` are
#: both the ``start`` command: a drone on the ground takes it as take-off, one in the air
#: (holding) as resume; the page offers each where it means that.
ACTIONS: dict[str, str] = {"start": "start", "resume": "start", "hold": "hold",
                           "return": "return", "land": "land"}

#: Seconds of history behind each drone's link-loss estimate.
LOSS_WINDOW_S = 5.0


def takes(action: str, state: State) -> bool:
    """Whether a drone in ``state`` would take ``action`` (the flight machine's table decides;
    ``start`` only on the ground, ``resume`` only in the air)."""
    accepted = (state, OPERATOR_COMMANDS[ACTIONS[action]]) in TRANSITIONS
    if action == "start":
        return accepted and state not in AIRBORNE
    if action == "resume":
        return accepted and state in AIRBORNE
    return accepted


def enabled_actions(states: Mapping[int, State]) -> dict[str, list[int]]:
    """Per action, the drones that would take it (an empty list: the button is disabled)."""
    return {a: sorted(i for i, s in states.items() if takes(a, s)) for a in ACTIONS}


def _state(code: int) -> State | None:
    try:
        return State(code)
    except ValueError:
        return None


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _pos(s: AgentState) -> list[float] | None:
    return [round(v, 3) for v in s.pos_ned_m] if all(map(math.isfinite, s.pos_ned_m)) else None


def drone_cells(s: AgentState) -> dict[str, Any]:
    """One drone's own cells, as the page shows them (``None``: not reported)."""
    st = _state(s.flight_state)
    return {
        "id": s.agent_id, "state": st.label if st else f"?{s.flight_state}",
        "mode": FLIGHT_MODES[s.flight_mode] if s.flight_mode < len(FLIGHT_MODES) else "?",
        "armed": bool(s.autopilot_flags & AP_ARMED), "in_air": bool(s.autopilot_flags & AP_IN_AIR),
        "ekf_ok": bool(s.autopilot_flags & AP_LOCAL_OK),
        "held": bool(s.autopilot_flags & FORMATION_HELD), "layer": s.layer or None,
        "hold_why": hold_text(s),
        "battery": None if s.battery_pct == UNKNOWN_U8 else s.battery_pct,
        "gps": None if s.gps_fix == UNKNOWN_U8 else GPS_FIX.get(s.gps_fix, f"fix {s.gps_fix}"),
        "eph": None if s.eph_m < 0.0 else round(s.eph_m, 3),
        "epv": None if s.epv_m < 0.0 else round(s.epv_m, 3),
        "guard": bool(s.autopilot_flags & GUARD_ACTIVE), "failsafe": failsafe_text(s.failsafe),
        "phase": round(s.phase_rad, 4), "pos": _pos(s), "pos_err": _finite(s.pos_error_m),
        "n_live": s.n_live, "seq": s.seq, "sent_s": s.time_s,
        "cmd_ok": s.cmd_accepted, "cmd_refused": s.cmd_rejected,
    }


def newest(*received: Received | None) -> Received | None:
    """The most recently arrived of ``received`` (the roster and the full-rate state)."""
    got = [r for r in received if r is not None]
    return max(got, key=lambda r: r.rx_mono_s) if got else None


@dataclass
class _Seen:
    """What the builder remembers of one drone between frames."""

    state: str = ""
    held: bool = False
    refused: int = 0
    failsafe: str | None = None
    live: bool = False
    loss: list[tuple[float, int, int]] = field(default_factory=list)  # (t, seq, received)


class FrameBuilder:
    """Frames from successive pictures of the swarm, with the events between them and the
    figures that need history (time in formation, closest approach seen).

    ``state_every``: the drones' ticks per full-rate state (``control.state_every_ticks``),
    for the link-loss estimate; ``expected``: the ids that should fly (``swarm.drones``).
    """

    def __init__(self, expected: tuple[int, ...] = (), state_every: int = 5) -> None:
        self.expected = expected
        self.state_every = max(1, state_every)
        self.seen: dict[int, _Seen] = {}
        self.last: dict[int, Received] = {}  # each drone's newest state, kept when it goes
        self.events: list[dict[str, Any]] = []
        self.closest_m: float | None = None
        self.formation_s = 0.0
        self._last_t: float | None = None

    def frame(self, now_s: float, live: frozenset[int], roster: Mapping[int, Received],
              latest: Mapping[int, Received], received: Mapping[int, int] | None = None,
              wall_s: float | None = None) -> dict[str, Any]:
        """The frame at ``now_s`` (the arrival clock of ``roster``/``latest``); ``received``:
        full-rate states taken per drone so far (for the loss estimate); ``wall_s``: the time
        events are stamped with (default ``now_s``). A drone no longer live keeps its last
        state, ``live`` false, and its age growing."""
        best = {i: r for i in set(roster) | set(latest)
                if i in live and (r := newest(roster.get(i), latest.get(i))) is not None}
        self.last.update(best)
        rows = {r.agent_id: r for r in swarm_rows(best, live, now_s, self.expected)}
        drones = [self._drone(i, self.last.get(i), rows.get(i), now_s, i in best,
                              (received or {}).get(i))
                  for i in sorted(set(rows) | set(self.last))]
        self._neighbours(drones, best)
        new_events = self._events(drones, now_s if wall_s is None else wall_s)
        figures = self._figures(drones, best, now_s)
        states = {d["id"]: State(d["code"]) for d in drones if d["live"] and d["code"] is not None}
        return {"type": "frame", "t": now_s, "drones": drones, "figures": figures,
                "events": new_events, "enabled": enabled_actions(states)}

    def _drone(self, i: int, r: Received | None, row: Row | None, now_s: float, live: bool,
               got: int | None) -> dict[str, Any]:
        if r is None:
            return {"id": i, "state": row.state if row else "missing", "live": False,
                    "code": None}
        d = drone_cells(r.state)
        st = _state(r.state.flight_state)
        d.update(code=int(st) if st is not None else None, live=live,
                 age_s=round(now_s - r.rx_mono_s, 2),
                 gap_ahead=row.gap_ahead_rad if row and live else None,
                 gap_behind=row.gap_behind_rad if row and live else None,
                 spacing_err=row.spacing_error_pct if row and live else None,
                 loss_pct=self._loss(i, now_s, r.state.seq, got) if live else None)
        return d

    def _loss(self, i: int, now_s: float, seq: int, got: int | None) -> float | None:
        """≈ 1 − states received / states sent over :data:`LOSS_WINDOW_S` (sent: the seq
        advance over ``state_every``; roster extras make it an upper bound, clamped at 0)."""
        if got is None:
            return None
        hist = self.seen.setdefault(i, _Seen()).loss
        hist.append((now_s, seq, got))
        while hist and now_s - hist[0][0] > LOSS_WINDOW_S:
            hist.pop(0)
        _t0, seq0, got0 = hist[0]
        sent = (seq - seq0) / self.state_every
        if sent < 5:
            return None
        return round(max(0.0, 100.0 * (1.0 - (got - got0) / sent)), 1)

    @staticmethod
    def _neighbours(drones: list[dict[str, Any]], best: Mapping[int, Received]) -> None:
        """Each ring member's lead and lag (the ring of the drones in ``IN_RING``)."""
        ring_codes = {int(s) for s in IN_RING}
        ring = {i: r.state.phase_rad for i, r in best.items()
                if r.state.flight_state in ring_codes}
        for d in drones:
            if d["id"] in ring and len(ring) > 1:
                d["lead"], d["lag"] = ring_neighbours(d["id"], ring[d["id"]], ring)
            else:
                d["lead"] = d["lag"] = None

    def _events(self, drones: list[dict[str, Any]], now_s: float) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []

        def say(i: int, kind: str, text: str) -> None:
            out.append({"t": now_s, "id": i, "kind": kind, "text": f"drone {i} {text}"})

        for d in drones:
            i = d["id"]
            seen = self.seen.setdefault(i, _Seen())
            if not d["live"] or d["code"] is None:
                if seen.live:
                    say(i, "silent", f"went silent (last seen {seen.state or 'alive'})")
                seen.live = False
                continue
            if not seen.live and seen.state:
                say(i, "back", "is heard again")
            seen.live = True
            _state_events(d, seen, say)
        self.events.extend(out)
        del self.events[:-500]
        return out

    def _figures(self, drones: list[dict[str, Any]], best: Mapping[int, Received],
                 now_s: float) -> dict[str, Any]:
        ring = [d for d in drones if d["live"] and d["code"] in {int(s) for s in IN_RING}]
        errs = [d["spacing_err"] for d in ring if d.get("spacing_err") is not None]
        in_formation = bool(ring) and all(d["code"] == int(State.FORMATION) for d in ring)
        if self._last_t is not None and in_formation:
            self.formation_s += max(0.0, now_s - self._last_t)
        self._last_t = now_s
        air = [r.state.pos_ned_m for r in best.values()
               if _state(r.state.flight_state) in AIRBORNE and all(map(math.isfinite,
                                                                       r.state.pos_ned_m))]
        pairs = [math.dist(a, b) for k, a in enumerate(air) for b in air[k + 1:]]
        if pairs:
            self.closest_m = min(min(pairs), self.closest_m or math.inf)
        return {"n_live": sum(1 for d in drones if d["live"]),
                "n_ring": len(ring), "target_gap": 2 * math.pi / len(ring) if ring else None,
                "spacing_err": max(errs) if errs else None,
                "formation_s": round(self.formation_s, 1),
                "closest_m": None if self.closest_m is None else round(self.closest_m, 3)}


def _state_events(d: dict[str, Any], seen: _Seen, say: Any) -> None:
    """The events one drone's row tells since the last frame (state, hold, layer, refusals)."""
    i, state = d["id"], d["state"]
    if state != seen.state:
        layer = f" on transit layer {d['layer']}" if d.get("layer") else ""
        text = {"joining": "is joining the curve", "formation": "is in formation",
                "leaving": f"is leaving{layer}",
                "holding": f"holds in PX4 Hold, {d.get('hold_why') or '?'}",
                "failsafe": "FAILSAFE: landing", "landing": "is landing",
                "returning": "is returning to launch", "done": "is done"}.get(
                    state, f"is {state.replace('_', ' ')}")
        say(i, "failsafe" if state == "failsafe" else "state", text)
        seen.state = state
    if d.get("held") != seen.held:
        say(i, "hold", "holds the formation for a reason of its own" if d.get("held")
            else "releases its hold")
        seen.held = bool(d.get("held"))
    if d.get("failsafe") != seen.failsafe:
        if d.get("failsafe"):
            say(i, "failsafe", f"failed safe: {d['failsafe']}")
        seen.failsafe = d.get("failsafe")
    refused = d.get("cmd_refused") or 0
    if refused > seen.refused:
        say(i, "refused", f"refused {refused - seen.refused} command(s) ({refused} in all)")
    seen.refused = refused
