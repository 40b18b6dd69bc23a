"""The contract of the neighbour-link seam (:mod:`companion.link.swarm.neighbours`), written once.

Each ``check_*`` states one thing every :class:`~companion.link.swarm.neighbours.NeighbourLink`
does, whatever carries it, and takes a :class:`LinkRig`: a swarm of its own in which to open
links, a roster watcher and an operator's tool, and the rig's notion of waiting. The unit tests
run every check against :class:`companion.testing.fake_bus.FakeNeighbourLink` on an
:class:`~companion.testing.fake_bus.InMemoryBus`
(``tests/unit/test_neighbour_link_contract_fake.py``), the integration tests against
:class:`companion.link.swarm.zenoh_link.ZenohNeighbourLink` on real Zenoh sessions on loopback
(``tests/integration/test_neighbour_link_contract_zenoh.py``), as trio runs one
``check_two_way_stream`` against its memory and SSL streams. What only one of them does (seeded
loss, leases, subprocesses, config) stays in that one's own tests.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import replace
from typing import Protocol

import pytest

from companion.errors import LinkError
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.neighbours import NeighbourLink, RosterView
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_state


class LinkRig(Protocol):
    """A swarm of the check's own, on one transport (the fake bus or Zenoh)."""

    swarm: str

    def link(self, agent_id: int) -> NeighbourLink:
        """A link of drone ``agent_id`` (closed by the rig at the end, if the check did not)."""
        ...

    def watcher(self) -> RosterView:
        """A read-only roster watcher (closed by the rig at the end)."""
        ...

    def send_command(self, command: OperatorCommand) -> None:
        """What ``companion swarm <verb>`` does: put ``command`` on its key."""
        ...

    def inject(self, key: str, payload: bytes) -> None:
        """Raw bytes on ``key`` from a stranger on the network (not a link)."""
        ...

    def wait_until(self, pred: Callable[[], bool], timeout_s: float = 3.0) -> None:
        """Let the rig's time pass until ``pred()`` holds; fails the check after ``timeout_s``."""
        ...

    def settle(self) -> None:
        """Let what was sent arrive and subscriptions propagate (a fraction of a second)."""
        ...


#: A rig for one check: entered, it is a fresh swarm; left, everything it opened is closed.
RigFactory = Callable[[], AbstractContextManager[LinkRig]]


def state(i: int, seq: int = 0, phase_rad: float = 0.0, n_live: int = 1) -> AgentState:
    return AgentState(agent_id=i, seq=seq, time_s=time.time(), phase_rad=phase_rad,
                      phase_rate_rad_s=0.5, flight_state=1, n_live=n_live)


def links_up(rig: LinkRig, ids: list[int]) -> list[NeighbourLink]:
    """Links of ``ids``, once each sees all of them live."""
    links = [rig.link(i) for i in ids]
    rig.wait_until(lambda: all(link.live_ids() == set(ids) for link in links))
    return links


def check_the_links_implement_the_protocols(rig: LinkRig) -> None:
    assert isinstance(rig.link(0), NeighbourLink)
    assert isinstance(rig.watcher(), RosterView)


def check_peers_see_each_other_live_themselves_included(rig: LinkRig) -> None:
    links = links_up(rig, [0, 1, 2, 3])
    assert all(link.live_ids() == {0, 1, 2, 3} for link in links)
    watcher = rig.watcher()
    rig.wait_until(lambda: watcher.live_ids() == {0, 1, 2, 3})


def check_the_roster_shows_every_live_peer_its_own_entry_too(rig: LinkRig) -> None:
    links = links_up(rig, [0, 1, 2])
    watcher = rig.watcher()

    def all_rostered() -> bool:
        for link in links:  # with its own instance: its own entry, not a twin's
            link.publish_roster(replace(state(link.agent_id, phase_rad=link.agent_id, n_live=3),
                                        instance=link.instance))
        return all(set(x.roster()) == {0, 1, 2} for x in [*links, watcher])

    rig.wait_until(all_rostered)
    assert watcher.roster()[2].phase_rad == 2.0
    assert set(watcher.roster_received()) == {0, 1, 2}


def check_only_the_neighbours_full_rate_streams_arrive(rig: LinkRig) -> None:
    ids = [0, 1, 2, 3, 4]
    links = links_up(rig, ids)
    expected = {}
    for link in links:  # a ring: each follows the next and the previous
        lead, lag = (link.agent_id + 1) % 5, (link.agent_id - 1) % 5
        link.set_neighbours(lead, lag)
        expected[link.agent_id] = {lead, lag}
    warm = itertools.count()  # until every link hears both its neighbours: subscriptions are
    # up (a fixed wait was too short for that in a loaded test pool)

    def heard_by_all() -> bool:
        seq = next(warm)
        for link in links:
            link.publish_state(state(link.agent_id, seq, n_live=5))
        return all(set(link.counters().state_from) == expected[link.agent_id] for link in links)

    rig.wait_until(heard_by_all, timeout_s=10.0)
    rig.settle()  # the warm-up's last states land before the count starts
    before = {link.agent_id: dict(link.counters().state_from) for link in links}
    first = next(warm)
    for seq in range(first, first + 20):
        for link in links:
            link.publish_state(state(link.agent_id, seq, n_live=5))
        time.sleep(0.005)  # at a drone's pace, not one burst (a real link may drop a burst)

    def counted(link: NeighbourLink) -> dict[int, int]:
        was = before[link.agent_id]
        return {j: n - was.get(j, 0) for j, n in link.counters().state_from.items()}

    for link in links:
        rig.wait_until(lambda link=link: sum(counted(link).values()) >= 40, timeout_s=10.0)
    rig.settle()
    for link in links:
        mine = expected[link.agent_id]
        assert link.neighbours() == mine
        assert set(link.counters().state_from) == mine  # nobody else's stream, ever
        assert all(n >= 20 for n in counted(link).values()), counted(link)  # every one of them
        for j in ids:
            got = link.latest(j)
            if j in mine:
                assert got is not None and got.state.seq == first + 19
            else:
                assert got is None


def check_set_neighbours_relinks_and_forgets_the_old(rig: LinkRig) -> None:
    links = links_up(rig, [0, 1, 2, 3, 4])
    me = links[0]

    def publish_all(seq: int) -> None:
        for link in links[1:]:
            link.publish_state(state(link.agent_id, seq))

    me.set_neighbours(1, 2)
    rig.wait_until(lambda: (publish_all(0), me.latest(1) and me.latest(2))[1] is not None)
    me.set_neighbours(3, 4)
    assert me.neighbours() == {3, 4}
    assert me.latest(1) is None and me.latest(2) is None
    before = me.counters().state_from
    rig.wait_until(lambda: (publish_all(1), me.latest(3) and me.latest(4))[1] is not None)
    for seq in range(2, 12):
        publish_all(seq)
        time.sleep(0.005)  # at a drone's pace, not one burst (a real link may drop a burst)
    rig.settle()
    after = me.counters().state_from
    assert after.get(1) == before.get(1) and after.get(2) == before.get(2)
    assert after[3] >= 10 and after[4] >= 10
    assert me.latest(1) is None


def check_self_and_none_are_never_subscribed(rig: LinkRig) -> None:
    (me,) = links_up(rig, [0])
    me.set_neighbours(0, None)
    assert me.neighbours() == frozenset()
    me.publish_state(state(0))
    rig.settle()
    assert me.latest(0) is None and me.counters().state_from == {}


def check_a_closed_link_leaves_live_ids_and_the_roster(rig: LinkRig) -> None:
    links = links_up(rig, [0, 1, 2])
    rig.wait_until(lambda: (links[2].publish_roster(state(2)), 2 in links[0].roster())[1])
    links[2].close()
    rig.wait_until(lambda: links[0].live_ids() == {0, 1}, timeout_s=1.0)
    assert 2 not in links[0].roster()
    links[2].close()  # idempotent
    with pytest.raises(LinkError):
        links[2].publish_state(state(2))
    with pytest.raises(LinkError):
        links[2].publish_roster(state(2))


def check_a_link_publishes_its_own_state_only(rig: LinkRig) -> None:
    me = rig.link(0)
    with pytest.raises(ValueError, match="cannot publish"):
        me.publish_state(state(1))
    with pytest.raises(ValueError, match="cannot publish"):
        me.publish_roster(state(1))


def check_malformed_messages_are_rejected_counted_and_harmless(rig: LinkRig) -> None:
    keys = SwarmKeys(rig.swarm)
    me, other = links_up(rig, [0, 1])
    me.set_neighbours(1, 1)
    rig.settle()

    def rejected() -> bool:
        rig.inject(keys.state(1), b"\x53\x01 not a state")
        rig.inject(keys.state(1), encode_state(state(0)))  # id contradicts the key
        rig.inject(keys.roster(1), encode_state(state(0)))  # id contradicts the key
        rig.inject(keys.cmd(None), b"")
        rig.inject(keys.cmd(0), encode_state(state(0)))  # a state on a command key
        c = me.counters()
        return c.state_rejected > 0 and c.roster_rejected > 0 and c.cmd_rejected > 0

    rig.wait_until(rejected)
    c = me.counters()
    assert c.received == 0 and c.state_from == {}
    assert me.latest(1) is None and me.poll_commands() == [] and me.roster() == {}
    rig.wait_until(lambda: (other.publish_state(state(1)), me.latest(1))[1] is not None)


def check_commands_to_one_and_to_all_arrive_once_each_and_drain(rig: LinkRig) -> None:
    links = links_up(rig, [0, 1, 2])
    land1 = OperatorCommand("land", 1, 1_000, time.time())
    hold = OperatorCommand("hold", None, 1_001, time.time())
    for command in (land1, land1, hold, hold):
        rig.send_command(command)
    rig.wait_until(lambda: all(link.counters().cmd_received > 0 for link in links))
    rig.settle()
    assert links[1].poll_commands() == [land1, hold]  # oldest first, repeats merged
    assert links[1].poll_commands() == []  # drained
    assert links[0].poll_commands() == [hold]
    assert links[2].snapshot().commands == (hold,)  # a snapshot drains them too
    assert links[2].poll_commands() == []
    assert links[1].counters().cmd_duplicate >= 2


def check_a_snapshot_is_what_the_link_reads_at_once(rig: LinkRig) -> None:
    me, other = links_up(rig, [0, 1])
    me.set_neighbours(1, None)
    rig.settle()
    rig.wait_until(lambda: (other.publish_state(state(1, 7)), me.latest(1))[1] is not None)
    rig.wait_until(lambda: (other.publish_roster(state(1)), 1 in me.roster())[1])
    snap = me.snapshot()
    assert snap.live == {0, 1}
    assert set(snap.latest) == {1} and snap.latest[1].state.agent_id == 1
    assert 1 in snap.roster and snap.commands == ()


#: Every check of the contract, in the order they are run.
CHECKS: list[Callable[[LinkRig], None]] = [
    check_the_links_implement_the_protocols,
    check_peers_see_each_other_live_themselves_included,
    check_the_roster_shows_every_live_peer_its_own_entry_too,
    check_only_the_neighbours_full_rate_streams_arrive,
    check_set_neighbours_relinks_and_forgets_the_old,
    check_self_and_none_are_never_subscribed,
    check_a_closed_link_leaves_live_ids_and_the_roster,
    check_a_link_publishes_its_own_state_only,
    check_malformed_messages_are_rejected_counted_and_harmless,
    check_commands_to_one_and_to_all_arrive_once_each_and_drain,
    check_a_snapshot_is_what_the_link_reads_at_once,
]


def run(check: Callable[[LinkRig], None], rigs: RigFactory) -> None:
    """Run one check on a fresh rig."""
    with rigs() as rig:
        check(rig)


def ids(checks: list[Callable[[LinkRig], None]]) -> Iterator[str]:
    """Test ids: the checks' names without ``check_``."""
    return (c.__name__.removeprefix("check_") for c in checks)
