"""The in-memory neighbour link's own behaviour: its failure injection (dropped tokens, crashes,
delay, jitter, seeded loss) and its exact tallies. What every neighbour link does, the fake
included, is the contract: ``tests/unit/test_neighbour_link_contract_fake.py``."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.store import LinkStore
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_command, encode_state
from companion.testing.fake_bus import FakeNeighbourLink, InMemoryBus
from companion.testing.manual_clock import ManualClock

SWARM = "unit"


def st(i: int, seq: int = 0, t: float = 1.0, phase: float = 0.0) -> AgentState:
    return AgentState(agent_id=i, seq=seq, time_s=t, phase_rad=phase, phase_rate_rad_s=0.5,
                      flight_state=1, n_live=3)


def ring(bus: InMemoryBus, n: int) -> list[FakeNeighbourLink]:
    return [bus.link(SWARM, i) for i in range(n)]


def test_a_dropped_token_takes_the_roster_entry_until_the_next_roster_message() -> None:
    bus = InMemoryBus()
    links = ring(bus, 3)
    watcher = bus.watcher(SWARM)
    for link in links:
        link.publish_roster(replace(st(link.agent_id, phase=link.agent_id),
                                    instance=link.instance))
    assert set(watcher.roster()) == {0, 1, 2}
    bus.drop_liveliness(SWARM, 2)
    assert set(watcher.roster()) == {0, 1} and watcher.live_ids() == {0, 1}
    bus.restore_liveliness(SWARM, 2)
    assert watcher.live_ids() == {0, 1, 2}
    assert set(watcher.roster()) == {0, 1}  # entry comes back with its next roster message
    links[2].publish_roster(st(2))
    assert set(watcher.roster()) == {0, 1, 2}


def test_malformed_messages_are_rejected_and_counted() -> None:
    bus = InMemoryBus()
    me, other = ring(bus, 2)
    me.set_neighbours(1, 1)
    keys = SwarmKeys(SWARM)
    bus.inject(keys.state(1), b"garbage")
    bus.inject(keys.state(1), encode_state(st(0)))  # id contradicts the key
    bus.inject(keys.roster(1), b"\x53\x01")
    bus.inject(keys.cmd(0), encode_command(OperatorCommand("land", None, 1, 1.0)))  # target
    bus.inject(keys.cmd(None), encode_command(OperatorCommand("land", 0, 2, 1.0)))  # target
    bus.inject(keys.cmd(0), encode_state(st(0)))
    c = me.counters()
    assert (c.state_rejected, c.roster_rejected, c.cmd_rejected) == (2, 1, 3)
    assert c.rejected == 6 and c.received == 0
    assert me.latest(1) is None and me.poll_commands() == []
    other.publish_state(st(1))
    assert me.latest(1) is not None  # still working


def test_crash_with_lease() -> None:
    clock = ManualClock(start_s=100.0)
    bus = InMemoryBus(clock=clock.monotonic)
    links = ring(bus, 3)
    links[0].set_neighbours(1, 2)
    bus.crash(SWARM, 2, lease_s=0.5)
    links[2].publish_state(st(2))  # a crashed agent says nothing
    assert links[0].latest(2) is None
    assert links[0].live_ids() == {0, 1, 2}
    clock.advance(0.6)
    assert links[0].live_ids() == {0, 1}


def test_delay_with_a_driven_clock() -> None:
    clock = ManualClock(start_s=100.0)
    bus = InMemoryBus(delay_s=0.02, clock=clock.monotonic)
    me, other = ring(bus, 2)
    me.set_neighbours(1, 1)
    other.publish_state(st(1))
    assert me.latest(1) is None
    clock.advance(0.021)
    got = me.latest(1)
    assert got is not None and got.rx_mono_s == clock.now_s


def test_jitter_reordering_keeps_the_newest() -> None:
    clock = ManualClock(start_s=100.0)
    bus = InMemoryBus(delay_s=0.01, jitter_s=0.05, seed=3, clock=clock.monotonic)
    me, other = ring(bus, 2)
    me.set_neighbours(1, None)
    for seq in range(50):
        other.publish_state(st(1, seq, t=1.0 + seq * 0.001))
    clock.advance(1.0)
    got = me.latest(1)
    assert got is not None and got.state.seq == 49
    c = me.counters()
    assert c.state_received == 50 and c.state_out_of_order > 0


def test_seeded_loss_is_deterministic_and_per_sender() -> None:
    def run(seed: int) -> tuple[int, int]:
        bus = InMemoryBus(seed=seed)
        me, a, b = ring(bus, 3)
        bus.set_loss(0.5, sender=1)
        me.set_neighbours(1, 2)
        for seq in range(200):
            a.publish_state(st(1, seq, float(seq)))
            b.publish_state(st(2, seq, float(seq)))
        c = me.counters().state_from
        return c[1], c[2]

    assert run(7) == run(7)
    from_a, from_b = run(7)
    assert 60 < from_a < 140 and from_b == 200


def test_swarm_keys() -> None:
    keys = SwarmKeys("demo-1")
    assert keys.state(3) == "swarm/demo-1/agent/3/state"
    assert keys.roster(3) == "swarm/demo-1/roster/3"
    assert keys.alive(3) == "swarm/demo-1/alive/3"
    assert keys.cmd(None) == "swarm/demo-1/cmd/all"
    assert keys.cmd(7) == "swarm/demo-1/cmd/7"
    assert keys.id_in("swarm/demo-1/agent/12/state", "state") == 12
    assert keys.id_in("swarm/other/agent/12/state", "state") is None
    assert keys.id_in("swarm/demo-1/roster/x", "roster") is None
    assert keys.id_in("swarm/demo-1/roster/99999", "roster") is None
    assert keys.id_in("swarm/demo-1/cmd/all", "cmd") is None
    for bad in ("", "a/b", "a*", "$x"):
        with pytest.raises(ValueError):
            SwarmKeys(bad)
    with pytest.raises(ValueError):
        keys.state(-1)


def test_store_ignores_unknown_alive_keys() -> None:
    store = LinkStore(SwarmKeys(SWARM), None)
    store.on_alive("swarm/unit/alive/x", True)
    store.on_alive("swarm/unit/alive/4", True)
    assert store.live_ids() == {4}
