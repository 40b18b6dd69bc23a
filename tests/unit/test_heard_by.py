"""A drone the others do not hear does not take off, and says why: each roster entry lists the
ids its sender hears (wire.encode_roster), and a drone missing from a live drone's list is
invisible to that drone's holds and guard."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from companion.config.load import parse_config
from companion.flight.machine import State
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.store import LinkStore
from companion.link.swarm.wire import (
    MAX_HEARD,
    AgentState,
    WireError,
    decode_roster,
    encode_roster,
    encode_state,
)
from companion.testing.fake_swarm import SWARM, FakeSwarm

STATE = AgentState(agent_id=2, seq=1, time_s=1.7e9, phase_rad=0.5, phase_rate_rad_s=0.2,
                   flight_state=int(State.READY), n_live=2, pos_error_m=0.0,
                   pos_ned_m=(0.0, 0.0, -5.0))


def test_a_roster_entry_carries_whom_its_sender_hears() -> None:
    assert decode_roster(encode_roster(STATE, {3, 1, 2})) == (STATE, frozenset({1, 2, 3}))
    assert decode_roster(encode_state(STATE)) == (STATE, None)  # a bare state says nothing
    full = encode_state(STATE)
    for tail in (b"\x01", b"\x02\x00\x01\x00", b"\x01\x00\x01\x00", b"\xff\xff",
                 bytes(2 * (MAX_HEARD + 1))):
        with pytest.raises(WireError):
            decode_roster(full + tail)
    assert len(decode_roster(encode_roster(STATE, set(range(1, 2000))))[1] or ()) == MAX_HEARD


def test_the_store_names_the_live_drones_that_do_not_hear_it() -> None:
    keys = SwarmKeys("t")
    now = [10.0]
    store = LinkStore(keys, 1, clock=lambda: now[0])
    for i in (1, 2):
        store.on_alive(keys.alive(i), True)
    store.on_roster(keys.roster(2), encode_roster(STATE, {2}))
    assert store.snapshot().deaf_to(1) == {2}
    now[0] += 0.5
    store.on_roster(keys.roster(2), encode_roster(replace(STATE, seq=2, time_s=1.7e9 + 0.5),
                                                  {1, 2}))
    assert store.snapshot().deaf_to(1) == frozenset()
    store.on_alive(keys.alive(2), False)
    assert store.snapshot().hears == {}


def test_a_drone_the_others_do_not_hear_stays_on_the_ground_and_says_so() -> None:
    """Drone 3 as under a certificate the others' access rules refuse: its token and messages
    never reach drones 1 and 2, which hear nobody missing with min_members = 2 and fly; drone 3
    hears all three, and without the others' lists it would fly alone (1.6 s of start)."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0},
                        "swarm": {"drones": [1, 2, 3], "min_members": 2}})
    s = FakeSwarm(cfg, 3, autostart=False)

    async def scenario(s: FakeSwarm) -> None:
        s.bus.set_loss(1.0, sender=3)
        s.bus.drop_liveliness(SWARM, 3)
        await s.wait(2.5)
        s.command("start")
        assert await s.until(lambda: s.drones[1].state is State.JOINING, 10.0)
        await s.wait(2.0)

    s.play(scenario)
    lone = s.drones[3]
    assert lone.state is State.READY and not lone.autopilot.armed, lone.lines[-5:]
    assert any(x.startswith("start refused: not heard by drones [1, 2]: their roster entries "
                            "do not list drone 3") for x in lone.lines), lone.lines
    said = [x for x in lone.lines if x.startswith("swarm link: drone 3 hears drones [1, 2, 3] "
                                                  "but is not heard by [1, 2]")]
    assert len(said) == 1, lone.lines
    assert s.drones[2].autopilot.armed and math.isfinite(s.drones[1].log.rows[-1].phase_rad)
