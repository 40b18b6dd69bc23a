"""Who is in the ring, from one link snapshot: the others' newest states and phases now.

Pure functions of a :class:`~companion.link.store.LinkSnapshot` and the tick's times. A drone
knows the others two ways: everyone's low-rate roster entry (~2 Hz) and, for its two ring
neighbours, the full-rate state. The newer of the two counts; entries older than
:data:`ROSTER_MAX_AGE_S` are dropped. Phases are extrapolated to now by their phase rates
(:func:`companion.core.ring.extrapolate_phase`).
"""

from __future__ import annotations

import math

from companion.core.ring import extrapolate_phase
from companion.flight.machine import AIRBORNE, IN_RING
from companion.link.autopilot import Vec3
from companion.link.store import LinkSnapshot
from companion.link.wire import AgentState

#: Others' news older than this (by their send time) is dropped from ring and guard.
ROSTER_MAX_AGE_S = 3.0
RING_CODES = frozenset(int(s) for s in IN_RING)
AIRBORNE_CODES = frozenset(int(s) for s in AIRBORNE)


def newest_others(link: LinkSnapshot, own_id: int, unix_s: float) -> dict[int, AgentState]:
    """Every other live drone's newest state (full-rate if newer than the roster's)."""
    newest = {}
    for agent_id, st in link.roster.items():
        if agent_id == own_id:
            continue
        latest = link.latest.get(agent_id)
        if latest is not None and latest.state.time_s > st.time_s:
            st = latest.state
        if unix_s - st.time_s <= ROSTER_MAX_AGE_S:
            newest[agent_id] = st
    return newest


def ring_phases(others: dict[int, AgentState], unix_s: float) -> dict[int, float]:
    """Phases now of the other drones that take part in the ring."""
    return {
        agent_id: extrapolate_phase(st.phase_rad, st.phase_rate_rad_s, st.time_s, unix_s,
                                    ROSTER_MAX_AGE_S)
        for agent_id, st in others.items() if st.flight_state in RING_CODES
    }


def airborne_positions(others: dict[int, AgentState]) -> list[tuple[int, Vec3]]:
    """``(id, local NED position)`` of the others that are in the air."""
    return [(i, st.pos_ned_m) for i, st in others.items() if st.flight_state in AIRBORNE_CODES]


def fresh_phase(link: LinkSnapshot, agent_id: int, own_id: int, now_s: float, unix_s: float,
                timeout_s: float, phases: dict[int, float]) -> float:
    """A neighbour's phase extrapolated to now, or NaN if its news is older than ``timeout_s``.

    Full-rate news is aged by its local arrival time (``now_s``, monotonic); a neighbour not
    subscribed yet (just re-linked) counts by its roster entry if that is recent enough.
    """
    if agent_id == own_id:
        return math.nan
    latest = link.latest.get(agent_id)
    if latest is not None and now_s - latest.rx_mono_s <= timeout_s:
        st = latest.state
        return extrapolate_phase(st.phase_rad, st.phase_rate_rad_s, st.time_s, unix_s,
                                 timeout_s)
    roster = link.roster.get(agent_id)
    if roster is not None and unix_s - roster.time_s <= timeout_s:
        return phases[agent_id]
    return math.nan
