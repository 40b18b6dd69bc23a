"""The in-memory neighbour link: the Protocol's behaviour, without sockets."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.errors import LinkError
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.neighbours import NeighbourLink, RosterView
from companion.link.swarm.store import LinkStore
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_command, encode_state
from companion.testing.fake_bus import FakeNeighbourLink, InMemoryBus

SWARM = "unit"


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def st(i: int, seq: int = 0, t: float = 1.0, phase: float = 0.0) -> AgentState:
    return AgentState(agent_id=i, seq=seq, time_s=t, phase_rad=phase, phase_rate_rad_s=0.5,
                      flight_state=1, n_live=3)


def ring(bus: InMemoryBus, n: int) -> list[FakeNeighbourLink]:
    return [bus.link(SWARM, i) for i in range(n)]


def test_fake_implements_the_protocols() -> None:
    bus = InMemoryBus()
    link = bus.link(SWARM, 0)
    assert isinstance(link, NeighbourLink)
    assert isinstance(bus.watcher(SWARM), RosterView)


def test_links_see_each_other_live_including_self() -> None:
    bus = InMemoryBus()
    links = ring(bus, 4)
    for link in links:
        assert link.live_ids() == {0, 1, 2, 3}
    links[3].close()
    assert links[0].live_ids() == {0, 1, 2}


def test_only_neighbours_streams_arrive() -> None:
    bus = InMemoryBus()
    links = ring(bus, 5)
    links[0].set_neighbours(1, 4)
    for seq in range(10):
        for link in links:
            link.publish_state(st(link.agent_id, seq, t=1.0 + seq * 0.02))  # 50 Hz
    c = links[0].counters()
    assert c.state_from == {1: 10, 4: 10}
    assert links[0].latest(1) is not None and links[0].latest(1).state.seq == 9  # type: ignore[union-attr]
    assert links[0].latest(2) is None
    assert links[0].neighbours() == {1, 4}


def test_set_neighbours_relinks_and_forgets_old() -> None:
    bus = InMemoryBus()
    links = ring(bus, 4)
    me = links[0]
    me.set_neighbours(1, 2)
    links[1].publish_state(st(1))
    links[2].publish_state(st(2))
    me.set_neighbours(2, 3)
    assert me.latest(1) is None and me.latest(2) is not None
    links[1].publish_state(st(1, 1, 2.0))
    links[3].publish_state(st(3, 1, 2.0))
    assert me.counters().state_from == {1: 1, 2: 1, 3: 1}
    assert me.latest(3) is not None


def test_self_and_none_are_not_subscribed() -> None:
    bus = InMemoryBus()
    me = bus.link(SWARM, 0)
    me.set_neighbours(0, None)
    assert me.neighbours() == frozenset()
    me.publish_state(st(0))
    assert me.latest(0) is None


def test_roster_shows_everyone_live_and_drops_the_gone() -> None:
    bus = InMemoryBus()
    links = ring(bus, 3)
    watcher = bus.watcher(SWARM)
    for link in links:
        link.publish_roster(replace(st(link.agent_id, phase=link.agent_id),
                                    instance=link.instance))
    assert set(links[0].roster()) == {0, 1, 2}  # its own entry too (same instance)
    assert set(watcher.roster()) == {0, 1, 2}
    assert watcher.live_ids() == {0, 1, 2}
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


def test_commands_to_one_and_to_all_drained_and_deduplicated() -> None:
    bus = InMemoryBus()
    links = ring(bus, 3)
    land1 = OperatorCommand("land", 1, 11, 1.0)
    hold = OperatorCommand("hold", None, 12, 1.0)
    for c in (land1, land1, hold, hold):
        bus.send_command(SWARM, c)
    assert links[1].poll_commands() == [land1, hold]
    assert links[1].poll_commands() == []
    assert links[0].poll_commands() == [hold]
    assert links[1].counters().cmd_duplicate == 2


def test_crash_with_lease() -> None:
    clock = Clock()
    bus = InMemoryBus(clock=clock)
    links = ring(bus, 3)
    links[0].set_neighbours(1, 2)
    bus.crash(SWARM, 2, lease_s=0.5)
    links[2].publish_state(st(2))  # a crashed agent says nothing
    assert links[0].latest(2) is None
    assert links[0].live_ids() == {0, 1, 2}
    clock.t += 0.6
    assert links[0].live_ids() == {0, 1}


def test_delay_with_a_driven_clock() -> None:
    clock = Clock()
    bus = InMemoryBus(delay_s=0.02, clock=clock)
    me, other = ring(bus, 2)
    me.set_neighbours(1, 1)
    other.publish_state(st(1))
    assert me.latest(1) is None
    clock.t += 0.021
    got = me.latest(1)
    assert got is not None and got.rx_mono_s == clock.t


def test_jitter_reordering_keeps_the_newest() -> None:
    clock = Clock()
    bus = InMemoryBus(delay_s=0.01, jitter_s=0.05, seed=3, clock=clock)
    me, other = ring(bus, 2)
    me.set_neighbours(1, None)
    for seq in range(50):
        other.publish_state(st(1, seq, t=1.0 + seq * 0.001))
    clock.t += 1.0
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


def test_publishing_misuse() -> None:
    bus = InMemoryBus()
    me = bus.link(SWARM, 0)
    with pytest.raises(ValueError, match="cannot publish"):
        me.publish_state(st(1))
    me.close()
    me.close()  # idempotent
    with pytest.raises(LinkError):
        me.publish_state(st(0))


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
