"""An orphan live again is back only once its news says where its vehicle is
(companion/drone/obstacles.py, ``tells_where``): a companion restarted on a vehicle hovering
where it was lost is live before it knows that vehicle."""

from __future__ import annotations

import math

from companion.drone.obstacles import ObstacleWatch
from companion.flight.machine import State
from companion.link.swarm.store import LinkSnapshot, Received
from companion.link.swarm.wire import AP_ARMED, AP_IN_AIR, AgentState

LOST_AT = (1.0, 2.0, -5.0)


def state(flight_state: State, flags: int = 0, pos=LOST_AT) -> AgentState:
    return AgentState(agent_id=2, seq=1, time_s=0.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                      flight_state=int(flight_state), n_live=4, pos_ned_m=pos,
                      autopilot_flags=flags)


def lost_drone_2() -> ObstacleWatch:
    watch = ObstacleWatch(20.0, own_id=1)
    lost = Received(state(State.FORMATION, AP_ARMED | AP_IN_AIR), 10.0)
    _, notes = watch.update(LinkSnapshot(live=frozenset({1}), lost={2: lost}), {}, 10.5)
    assert notes == ["obstacle: drone 2 lost in the air at (1.0, 2.0, -5.0) m; the formation "
                     "holds"]
    return watch


def live_again(watch: ObstacleWatch, news: Received | None, now_s: float):
    roster = {} if news is None else {2: news}
    return watch.update(LinkSnapshot(live=frozenset({1, 2}), roster=roster), dict(roster), now_s)


def test_liveliness_alone_or_a_companion_that_does_not_know_its_vehicle_yet_is_not_back():
    watch = lost_drone_2()
    unknown = (math.nan, math.nan, math.nan)
    for now, news in ((12.0, None),  # its new session's token, no news yet
                      (12.5, Received(state(State.CONNECTING, 0, unknown), 12.4)),
                      (13.0, Received(state(State.PREFLIGHT, 0), 12.9))):
        pic, notes = live_again(watch, news, now)
        assert 2 in watch.orphans and notes == [], notes
        assert pic.hold_reason == "drone 2 lost in the air (an obstacle)"
        assert LOST_AT in pic.positions
    pic, notes = live_again(watch, Received(state(State.PREFLIGHT, AP_ARMED | AP_IN_AIR), 13.4),
                            13.5)  # it knows: in the air, outside the flying states
    assert notes == ["obstacle: drone 2 is back"] and 2 not in watch.orphans
    assert pic.hold_reason == "drone 2 is out of formation in the air"


def test_one_that_says_it_is_on_the_ground_or_flying_is_back():
    for news in (state(State.READY, 0), state(State.JOINING, AP_ARMED | AP_IN_AIR)):
        watch = lost_drone_2()
        _, notes = live_again(watch, Received(news, 13.0), 13.1)
        assert notes == ["obstacle: drone 2 is back"], (news.flight_state, notes)


def test_news_older_than_the_loss_does_not_bring_it_back():
    watch = lost_drone_2()
    _, notes = live_again(watch, Received(state(State.FORMATION, AP_IN_AIR), 9.0), 12.0)
    assert notes == [] and 2 in watch.orphans
