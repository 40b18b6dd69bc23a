"""An in-memory swarm network for unit tests: key-expression pub/sub, liveliness, loss, delay.

:class:`FakeNeighbourLink` and :class:`FakeRosterWatcher` are what
:class:`~companion.link.swarm.zenoh_link.ZenohNeighbourLink` and
:class:`~companion.link.swarm.zenoh_link.RosterWatcher` are on Zenoh: same keys, same encoded bytes,
same :class:`~companion.link.swarm.store.LinkStore` — only the transport is a Python heap of due
messages driven by the test's clock.
"""

from __future__ import annotations

import functools
import heapq
import random
import secrets
import time
from collections.abc import Callable

from companion.errors import LinkError
from companion.link.swarm.key_exprs import SwarmKeys, check_id
from companion.link.swarm.store import (
    LinkCounters,
    LinkSnapshot,
    LinkStore,
    Received,
    check_own_state,
)
from companion.link.swarm.wire import (
    AgentState,
    OperatorCommand,
    encode_command,
    encode_roster,
    encode_state,
)

__all__ = ["FakeNeighbourLink", "FakeRosterWatcher", "InMemoryBus"]


def _matches(pattern: str, key: str) -> bool:
    """Zenoh-like match for the patterns used here: ``*`` is exactly one chunk."""
    pp, kk = pattern.split("/"), key.split("/")
    return len(pp) == len(kk) and all(p in ("*", k) for p, k in zip(pp, kk, strict=True))


_Sub = Callable[[str, bytes], None]
_AliveSub = Callable[[str, bool], None]


class InMemoryBus:
    """A pretend network for :class:`FakeNeighbourLink` s: key-expression pub/sub + liveliness.

    Deterministic: ``loss`` (probability per message and receiver), ``delay_s`` and
    ``jitter_s`` (uniform extra delay) are drawn from ``random.Random(seed)``. Delayed messages
    are delivered when anybody reads or publishes after ``clock()`` has passed their due time,
    so a test may drive ``clock`` by hand. Liveliness is never lost (as in Zenoh, where it rides
    the reliable control channel) but goes through the same delay.

    Failure injection: :meth:`crash` (the agent stops; its token goes after ``lease_s``),
    :meth:`drop_liveliness` / :meth:`restore_liveliness` (token goes, the agent keeps talking),
    :meth:`set_loss` (per sender), :meth:`inject` (raw bytes on any key).
    """

    def __init__(
        self,
        *,
        seed: int = 0,
        loss: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._rng = random.Random(seed)
        self._loss = loss
        self._loss_from: dict[int, float] = {}
        self._delay_s = delay_s
        self._jitter_s = jitter_s
        self.clock = clock
        self._subs: dict[int, tuple[str, _Sub]] = {}
        self._alive_subs: dict[int, tuple[str, _AliveSub]] = {}
        self._tokens: set[str] = set()
        self._next_handle = 0
        self._queue: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = 0
        self._crashed: set[int] = set()
        self._owner: dict[int, int | None] = {}  # subscription handle → receiving agent
        self._split: tuple[frozenset[int], frozenset[int]] | None = None
        self.sent = 0
        self.lost = 0

    # ---- for links

    def subscribe(self, pattern: str, cb: _Sub, owner: int | None = None) -> int:
        self._next_handle += 1
        self._subs[self._next_handle] = (pattern, cb)
        self._owner[self._next_handle] = owner
        return self._next_handle

    def unsubscribe(self, handle: int) -> None:
        self._subs.pop(handle, None)
        self._alive_subs.pop(handle, None)

    def subscribe_alive(self, pattern: str, cb: _AliveSub, owner: int | None = None) -> int:
        """Subscribe to liveliness with history: current tokens are reported at once."""
        self._next_handle += 1
        self._alive_subs[self._next_handle] = (pattern, cb)
        self._owner[self._next_handle] = owner
        for tok in sorted(self._tokens):
            if _matches(pattern, tok) and not self._cut(_token_id(tok), owner):
                cb(tok, True)
        return self._next_handle

    def put(self, key: str, payload: bytes, sender: int | None = None) -> None:
        if sender is not None and sender in self._crashed:
            return
        self.pump()
        loss = self._loss_from.get(sender, self._loss) if sender is not None else self._loss
        for handle, (pattern, _) in list(self._subs.items()):
            if not _matches(pattern, key) or self._cut(sender, self._owner.get(handle)):
                continue
            self.sent += 1
            if loss > 0.0 and self._rng.random() < loss:
                self.lost += 1
                continue
            self._schedule(self._due(), functools.partial(self._deliver, handle, key, payload))
        self.pump()

    def declare_token(self, key: str) -> None:
        self._schedule(self._due(0.0), lambda: self._set_token(key, True))
        self.pump()

    def undeclare_token(self, key: str, after_s: float = 0.0) -> None:
        self._schedule(self._due(after_s), lambda: self._set_token(key, False))
        self.pump()

    def pump(self) -> None:
        """Deliver every message whose due time has come."""
        now = self.clock()
        while self._queue and self._queue[0][0] <= now:
            _, _, deliver = heapq.heappop(self._queue)
            deliver()

    # ---- for tests

    def link(self, swarm: str, agent_id: int, instance: int | None = None
             ) -> FakeNeighbourLink:
        """A link of a process of ``agent_id``'s, started now: one that crashed before
        (:meth:`crash`) is heard again from it."""
        self._crashed.discard(agent_id)
        return FakeNeighbourLink(self, swarm, agent_id, instance)

    def watcher(self, swarm: str) -> FakeRosterWatcher:
        return FakeRosterWatcher(self, swarm)

    def send_command(self, swarm: str, command: OperatorCommand) -> None:
        """What ``zenoh_link.send_command`` does, on this bus."""
        self.put(SwarmKeys(swarm).cmd(command.target_id), encode_command(command))

    def inject(self, key: str, payload: bytes) -> None:
        """Put raw bytes on ``key`` (e.g. a malformed message)."""
        self.put(key, payload)

    def set_loss(self, loss: float, sender: int | None = None) -> None:
        """Loss probability for everything, or for messages from ``sender`` only."""
        if sender is None:
            self._loss = loss
        else:
            self._loss_from[sender] = loss

    def crash(self, swarm: str, agent_id: int, lease_s: float = 0.0) -> None:
        """The agent stops dead: nothing more from it; its token goes after ``lease_s``."""
        self._crashed.add(agent_id)
        self.undeclare_token(SwarmKeys(swarm).alive(agent_id), after_s=lease_s)

    def drop_liveliness(self, swarm: str, agent_id: int) -> None:
        """The agent's token disappears (as after a lease expiry) while it keeps publishing."""
        self.undeclare_token(SwarmKeys(swarm).alive(agent_id))

    def restore_liveliness(self, swarm: str, agent_id: int) -> None:
        self.declare_token(SwarmKeys(swarm).alive(agent_id))

    def partition(self, side_a: set[int], side_b: set[int], swarm: str) -> None:
        """Split the network: nothing passes between the two sides, and each side sees the
        other's liveliness tokens go (as when their leases expire)."""
        self._split = (frozenset(side_a), frozenset(side_b))
        self._announce(swarm, present=False)

    def heal(self, swarm: str) -> None:
        """Join the two sides again: the tokens still declared come back on each side."""
        if self._split is not None:
            self._announce(swarm, present=True)
            self._split = None

    def _cut(self, sender: int | None, receiver: int | None) -> bool:
        if self._split is None or sender is None or receiver is None:
            return False
        a, b = self._split
        return (sender in a and receiver in b) or (sender in b and receiver in a)

    def _announce(self, swarm: str, present: bool) -> None:
        assert self._split is not None
        keys = SwarmKeys(swarm)
        for handle, (pattern, cb) in list(self._alive_subs.items()):
            owner = self._owner.get(handle)
            for tok in sorted(self._tokens):
                sender = _token_id(tok)
                if _matches(pattern, tok) and tok.startswith(keys.prefix) and (
                        self._cut(sender, owner)):
                    cb(tok, present)

    def is_crashed(self, agent_id: int) -> bool:
        return agent_id in self._crashed

    # ---- internals

    def _due(self, extra_s: float | None = None) -> float:
        if extra_s is not None:
            return self.clock() + self._delay_s + extra_s
        jitter = self._rng.uniform(0.0, self._jitter_s) if self._jitter_s > 0.0 else 0.0
        return self.clock() + self._delay_s + jitter

    def _schedule(self, due: float, deliver: Callable[[], None]) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (due, self._seq, deliver))

    def _deliver(self, handle: int, key: str, payload: bytes) -> None:
        sub = self._subs.get(handle)
        if sub is not None:  # still subscribed when the message arrives
            sub[1](key, payload)

    def _set_token(self, key: str, present: bool) -> None:
        if present == (key in self._tokens):
            return
        if present:
            self._tokens.add(key)
        else:
            self._tokens.discard(key)
        sender = _token_id(key)
        for handle, (pattern, cb) in list(self._alive_subs.items()):
            if _matches(pattern, key) and not self._cut(sender, self._owner.get(handle)):
                cb(key, present)


def _token_id(key: str) -> int | None:
    """The agent id at the end of a liveliness key ``swarm/<s>/alive/<id>``."""
    tail = key.rsplit("/", 1)[-1]
    return int(tail) if tail.isdigit() else None


class _Member:
    """What watchers and links share on the bus: keys, a store, liveliness + roster handles."""

    def __init__(self, bus: InMemoryBus, swarm: str, own_id: int | None,
                 instance: int | None = None) -> None:
        self.bus = bus
        self.keys = SwarmKeys(swarm)
        self.store = LinkStore(self.keys, own_id, clock=bus.clock, own_instance=instance)
        self.handles = [
            bus.subscribe_alive(self.keys.alive_all, self.store.on_alive, own_id),
            bus.subscribe(self.keys.roster_all, self.store.on_roster, own_id),
        ]
        self.closed = False

    def read(self) -> LinkStore:
        """The store, after delivering every message that is due."""
        self.bus.pump()
        return self.store

    def close(self) -> bool:
        """Unsubscribe everything; ``False`` if it was closed already."""
        if self.closed:
            return False
        self.closed = True
        for h in self.handles:
            self.bus.unsubscribe(h)
        return True


class FakeRosterWatcher:
    """A read-only observer on an :class:`InMemoryBus` (what ``RosterWatcher`` is on Zenoh)."""

    def __init__(self, bus: InMemoryBus, swarm: str) -> None:
        self._m = _Member(bus, swarm, None)
        self.keys = self._m.keys

    def live_ids(self) -> frozenset[int]:
        return self._m.read().live_ids()

    def roster(self) -> dict[int, AgentState]:
        return self._m.read().roster()

    def roster_received(self) -> dict[int, Received]:
        return self._m.read().roster_received()

    def counters(self) -> LinkCounters:
        return self._m.read().counters()

    def close(self) -> None:
        self._m.close()


class FakeNeighbourLink:
    """:class:`~companion.link.swarm.neighbours.NeighbourLink` on an :class:`InMemoryBus`."""

    def __init__(self, bus: InMemoryBus, swarm: str, agent_id: int,
                 instance: int | None = None) -> None:
        self._id = check_id(agent_id)
        self.instance = secrets.randbits(32) if instance is None else instance
        self._m = m = _Member(bus, swarm, agent_id, self.instance)
        self.keys = m.keys
        m.handles += [
            bus.subscribe(self.keys.cmd(None), m.store.on_command, agent_id),
            bus.subscribe(self.keys.cmd(agent_id), m.store.on_command, agent_id),
        ]
        self._state_subs: dict[int, int] = {}
        bus.declare_token(self.keys.alive(agent_id))

    @property
    def agent_id(self) -> int:
        return self._id

    def publish_state(self, state: AgentState) -> None:
        check_own_state(self._id, self._m.closed, state)
        self._m.bus.put(self.keys.state(self._id), encode_state(state), sender=self._id)

    def publish_roster(self, state: AgentState) -> None:
        check_own_state(self._id, self._m.closed, state)
        self._m.bus.put(self.keys.roster(self._id),
                        encode_roster(state, self._m.store.live_ids()), sender=self._id)

    def set_neighbours(self, lead_id: int | None, lag_id: int | None) -> None:
        m = self._m
        if m.closed:
            raise LinkError("link is closed")
        want = frozenset(i for i in (lead_id, lag_id) if i is not None and i != self._id)
        for i in [i for i in self._state_subs if i not in want]:
            m.bus.unsubscribe(self._state_subs.pop(i))
        m.store.set_wanted(want)
        for i in want - self._state_subs.keys():
            self._state_subs[i] = m.bus.subscribe(self.keys.state(i), m.store.on_state,
                                                  self._id)

    def neighbours(self) -> frozenset[int]:
        return frozenset(self._state_subs)

    def live_ids(self) -> frozenset[int]:
        return self._m.read().live_ids()

    def roster(self) -> dict[int, AgentState]:
        return self._m.read().roster()

    def roster_received(self) -> dict[int, Received]:
        return self._m.read().roster_received()

    def latest(self, agent_id: int) -> Received | None:
        return self._m.read().latest(agent_id)

    def poll_commands(self) -> list[OperatorCommand]:
        return self._m.read().poll_commands()

    def snapshot(self) -> LinkSnapshot:
        return self._m.read().snapshot()

    def counters(self) -> LinkCounters:
        return self._m.read().counters()

    def close(self) -> None:
        bus = self._m.bus
        for h in self._state_subs.values():
            bus.unsubscribe(h)
        self._state_subs.clear()
        if self._m.close() and not bus.is_crashed(self._id):
            bus.undeclare_token(self.keys.alive(self._id))
