"""Is a neighbour's new state believable after the one held? Pure checks, no I/O.

A state that decodes can still be impossible: a sender time that leaps ahead of the time that
passed here (a forged or far-future timestamp would otherwise make the real drone's messages
look out of order), or a position that moved faster than any drone flies (a forged or jumped
position would otherwise shove the separation guard). Such a state is rejected and counted.
While the held state is older than :data:`STALE_REPLACE_S` (locally), any decodable state is
taken, so a sender whose clock or estimate really stepped recovers within that time.
"""

from __future__ import annotations

import math

from companion.link.swarm.wire import AgentState

#: A held state older than this (by local arrival) is replaced by anything that decodes.
STALE_REPLACE_S = 0.5
#: How far a sender's time may run ahead of the local time that passed between two states.
CLOCK_SLACK_S = 0.25
#: Faster than this between two states is not a drone (m/s), plus :data:`POSITION_SLACK_M`.
MAX_SPEED_M_S = 30.0
POSITION_SLACK_M = 0.5


def verdict(held: AgentState | None, held_rx_s: float, new: AgentState, now_s: float
            ) -> str | None:
    """``None`` if ``new`` may replace ``held``; else why not: ``out_of_order``/``implausible``."""
    if held is None:
        return None
    dt = now_s - held_rx_s
    if dt >= STALE_REPLACE_S:
        return None
    if new.time_s < held.time_s:
        return "out_of_order"
    if new.time_s - held.time_s > dt + CLOCK_SLACK_S:
        return "implausible"
    moved = math.dist(held.pos_ned_m, new.pos_ned_m)
    if moved > MAX_SPEED_M_S * max(dt, 0.0) + POSITION_SLACK_M:  # NaN (unknown) passes
        return "implausible"
    return None
