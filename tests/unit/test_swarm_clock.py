"""The swarm clock folds each peer's message in once, however many ticks see it."""

from __future__ import annotations

import pytest

from companion.drone.swarm_clock import SMOOTHING, SwarmClock
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AgentState


def heard(sender_unix_s: float, rx_mono_s: float) -> Received:
    return Received(AgentState(agent_id=2, seq=1, time_s=sender_unix_s, phase_rad=0.0,
                               phase_rate_rad_s=0.2, flight_state=6, n_live=2,
                               pos_error_m=0.0, pos_ned_m=(0.0, 0.0, -5.0)), rx_mono_s)


def test_a_message_seen_on_many_ticks_is_one_measurement():
    clock, unix_minus_mono = SwarmClock(), 1.7e9
    first = heard(unix_minus_mono + 10.0 + 0.30, 10.0)  # 0.30 s ahead of this drone
    clock.update({2: first}, 10.0, unix_minus_mono + 10.0)
    assert clock.peers[2] == pytest.approx(0.30)
    second = heard(unix_minus_mono + 10.5 + 0.40, 10.5)  # 0.40 s: within the jitter filter
    for k in range(20):  # the same message on twenty ticks
        now = 10.5 + 0.02 * k
        clock.update({2: second}, now, unix_minus_mono + now)
    assert clock.peers[2] == pytest.approx(0.30 + SMOOTHING * 0.10)
    third = heard(unix_minus_mono + 11.0 + 0.40, 11.0)  # a new message folds in again
    clock.update({2: third}, 11.0, unix_minus_mono + 11.0)
    assert clock.peers[2] == pytest.approx(0.32 + SMOOTHING * 0.08)
