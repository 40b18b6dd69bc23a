"""Who is in the ring, from one link snapshot: the others' newest states and phases now.

Pure functions of a :class:`~companion.link.swarm.store.LinkSnapshot` and the tick's monotonic time.
A drone knows the others two ways: everyone's low-rate roster entry (~2 Hz) and, for its two
ring neighbours, the full-rate state; the newer of the two counts (compared by the sender's own
clock, which is one clock for both). **Ages are measured by local arrival time**, never by the
sender's wall clock — drones' clocks need not agree (README "Frames, clocks and networks"):
news that arrived more than :data:`ROSTER_MAX_AGE_S` ago is dropped, and a phase is
extrapolated to now by its rate over the time since it arrived (the network's own delay, a few
ms, is not corrected: at 0.2 rad/s it is 0.001 rad).
"""

from __future__ import annotations

import math

from companion.drone.guard import UNSURE_AFTER_S
from companion.flight.machine import AIRBORNE, IN_RING, State
from companion.law.ring import extrapolate_phase, ring_neighbours
from companion.link.autopilot.protocol import Vec3
from companion.link.swarm.store import LinkSnapshot, Received

#: Others' news that arrived longer ago than this is dropped from ring and guard.
ROSTER_MAX_AGE_S = 3.0
RING_CODES = frozenset(int(s) for s in IN_RING)
AIRBORNE_CODES = frozenset(int(s) for s in AIRBORNE)
JOINING_CODE = int(State.JOINING)


def states_of(others: dict[int, Received]) -> dict[int, tuple[int, Vec3]]:
    """Each other's flight-state code and position: id → (state, position)."""
    return {i: (rx.state.flight_state, rx.state.pos_ned_m) for i, rx in others.items()}


def newest_others(link: LinkSnapshot, own_id: int, now_s: float) -> dict[int, Received]:
    """Every other live drone's newest news (full-rate if newer than the roster's)."""
    newest = {}
    for agent_id, rx in link.roster.items():
        if agent_id == own_id:
            continue
        latest = link.latest.get(agent_id)
        if latest is not None and latest.state.time_s > rx.state.time_s:
            rx = latest
        if now_s - rx.rx_mono_s <= ROSTER_MAX_AGE_S:
            newest[agent_id] = rx
    return newest


def phase_now(rx: Received, now_s: float, max_age_s: float) -> float:
    """The phase of ``rx`` extrapolated to ``now_s`` by its rate (NaN if older than the max)."""
    st = rx.state
    return extrapolate_phase(st.phase_rad, st.phase_rate_rad_s, rx.rx_mono_s, now_s, max_age_s)


def ring_phases(others: dict[int, Received], now_s: float) -> dict[int, float]:
    """Phases now of the other drones that take part in the ring."""
    return {agent_id: phase_now(rx, now_s, ROSTER_MAX_AGE_S)
            for agent_id, rx in others.items() if rx.state.flight_state in RING_CODES}


def airborne_positions(others: dict[int, Received]) -> list[tuple[int, Vec3]]:
    """``(id, swarm-frame NED position)`` of the others that are in the air."""
    return [(i, rx.state.pos_ned_m) for i, rx in others.items()
            if rx.state.flight_state in AIRBORNE_CODES]


def doubtful(others: dict[int, Received], now_s: float) -> tuple[list[Vec3], list[Vec3]]:
    """The swarm-frame positions of the airborne others last heard longer than
    :data:`~companion.drone.guard.UNSURE_AFTER_S` ago, and of the others joining heard since
    (guard.py)."""
    unsure, joining = [], []
    for rx in others.values():
        if rx.state.flight_state not in AIRBORNE_CODES:
            continue
        if now_s - rx.rx_mono_s > UNSURE_AFTER_S:
            unsure.append(rx.state.pos_ned_m)
        elif rx.state.flight_state == JOINING_CODE:
            joining.append(rx.state.pos_ned_m)
    return unsure, joining


def fresh_phase(link: LinkSnapshot, agent_id: int, own_id: int, now_s: float,
                timeout_s: float, phases: dict[int, float]) -> float:
    """A neighbour's phase now, or NaN if its news arrived longer than ``timeout_s`` ago.

    Its full-rate state counts first; a neighbour not subscribed yet (just re-linked) counts by
    its roster entry if that is recent enough.
    """
    if agent_id == own_id:
        return math.nan
    latest = link.latest.get(agent_id)
    if latest is not None and now_s - latest.rx_mono_s <= timeout_s:
        return phase_now(latest, now_s, timeout_s)
    roster = link.roster.get(agent_id)
    if roster is not None and now_s - roster.rx_mono_s <= timeout_s:
        return phases[agent_id]
    return math.nan


#: My ring neighbours and their phases now: lead id, lag id, lead phase, lag phase (rad; NaN:
#: fly at the nominal rate).
Ring = tuple[int | None, int | None, float, float]


def ring_of(link: LinkSnapshot, others: dict[int, Received], own_id: int, phase_rad: float,
            in_ring: bool, now_s: float, timeout_s: float) -> tuple[int, Ring]:
    """How many are in the ring (this drone too when ``in_ring``), and its neighbours there."""
    phases = ring_phases(others, now_s)
    n_live = len(phases) + (1 if in_ring else 0)
    if not (in_ring and phases):
        return n_live, (None, None, math.nan, math.nan)
    lead_id, lag_id = ring_neighbours(own_id, phase_rad, phases)
    lead_ph, lag_ph = (fresh_phase(link, i, own_id, now_s, timeout_s, phases)
                       for i in (lead_id, lag_id))
    if math.isnan(lead_ph) or math.isnan(lag_ph):
        lead_ph = lag_ph = math.nan  # half a ring is no ring: fly at the nominal rate
    return n_live, (lead_id, lag_id, lead_ph, lag_ph)
