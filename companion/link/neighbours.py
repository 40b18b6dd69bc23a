"""The neighbour link seam: what a drone needs from the swarm network, and an in-memory fake.

No event loop here, and no zenoh: the real implementation (``zenoh_link``) delivers samples on
Zenoh-owned threads into a :class:`LinkStore` (everything behind one ``threading.Lock``), and
the app *polls* it from its control loop. The fake (:class:`InMemoryBus` +
:class:`FakeNeighbourLink`) feeds the very same :class:`LinkStore` with the same encoded bytes,
so validation, counters and membership behave identically in unit tests.

Key expressions (``<swarm>`` is one key chunk, ``<id>`` a decimal agent id)::

    swarm/<swarm>/agent/<id>/state   full-rate AgentState (control rate); a drone subscribes
                                     only to its two ring neighbours' keys
    swarm/<swarm>/roster/<id>        low-rate AgentState (~1-2 Hz); everybody subscribes to
                                     swarm/<swarm>/roster/*
    swarm/<swarm>/alive/<id>         liveliness token of a running companion
    swarm/<swarm>/cmd/all            OperatorCommand for the whole swarm (target_id None)
    swarm/<swarm>/cmd/<id>           OperatorCommand for one drone (target_id == id)

A message is **rejected** (counted, dropped, never raised) when it does not decode, or when its
content contradicts its key (a state on ``agent/3/state`` claiming ``agent_id`` 4; a command on
``cmd/all`` with a target). Operator commands are de-duplicated by nonce, so a sender may
repeat a command to make up for a route that was not ready yet.
"""

from __future__ import annotations

import functools
import heapq
import random
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from companion.errors import LinkError
from companion.link.wire import (
    MAX_AGENT_ID,
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_state,
    encode_command,
    encode_state,
)

__all__ = [
    "FakeNeighbourLink",
    "FakeRosterWatcher",
    "InMemoryBus",
    "LinkCounters",
    "LinkError",
    "LinkStore",
    "NeighbourLink",
    "Received",
    "RosterView",
    "SwarmKeys",
]

#: A newer-looking sample replaces an older one only if its sender time is not earlier, unless
#: the one held is older than this (locally): then a sender whose clock stepped back recovers.
STALE_REPLACE_S = 0.5
_MAX_COMMANDS = 64
_NONCE_MEMORY = 256
_CHUNK_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


# --------------------------------------------------------------------------- keys


@dataclass(frozen=True, slots=True)
class SwarmKeys:
    """The key expressions of one swarm (see the module docstring)."""

    swarm: str

    def __post_init__(self) -> None:
        if not _CHUNK_RE.match(self.swarm):
            raise ValueError(
                f"swarm name must be one key chunk of letters, digits, '_', '-', '.';"
                f" got {self.swarm!r}"
            )

    @property
    def prefix(self) -> str:
        return f"swarm/{self.swarm}"

    def state(self, agent_id: int) -> str:
        return f"{self.prefix}/agent/{_check_id(agent_id)}/state"

    def roster(self, agent_id: int) -> str:
        return f"{self.prefix}/roster/{_check_id(agent_id)}"

    @property
    def roster_all(self) -> str:
        return f"{self.prefix}/roster/*"

    def alive(self, agent_id: int) -> str:
        return f"{self.prefix}/alive/{_check_id(agent_id)}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"

    def cmd(self, target_id: int | None) -> str:
        return f"{self.prefix}/cmd/{'all' if target_id is None else _check_id(target_id)}"

    def id_in(self, key: str, kind: str) -> int | None:
        """The agent id in ``key`` if it is a ``kind`` key of this swarm, else ``None``.

        ``kind`` is ``"state"``, ``"roster"``, ``"alive"`` or ``"cmd"`` (``cmd/all`` → None).
        """
        p = self.prefix + "/"
        if not key.startswith(p):
            return None
        parts = key[len(p) :].split("/")
        is_state = len(parts) == 3 and parts[0] == "agent" and parts[2] == "state"
        is_flat = len(parts) == 2 and parts[0] == kind
        if not (is_state if kind == "state" else is_flat and kind in ("roster", "alive", "cmd")):
            return None
        chunk = parts[1]
        if not chunk.isdigit() or len(chunk) > 5:
            return None
        agent_id = int(chunk)
        return agent_id if agent_id <= MAX_AGENT_ID else None


def _check_id(agent_id: int) -> int:
    if isinstance(agent_id, bool) or not isinstance(agent_id, int):
        raise ValueError(f"agent id must be an int, got {agent_id!r}")
    if not 0 <= agent_id <= MAX_AGENT_ID:
        raise ValueError(f"agent id must be in [0, {MAX_AGENT_ID}], got {agent_id}")
    return agent_id


# --------------------------------------------------------------------------- values


@dataclass(frozen=True, slots=True)
class Received:
    """A neighbour's latest state and when it arrived (local ``time.monotonic()``, s)."""

    state: AgentState
    rx_mono_s: float


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """Message counts since the link opened. ``*_rejected`` are malformed or contradictory."""

    state_received: int = 0
    state_rejected: int = 0
    state_out_of_order: int = 0
    roster_received: int = 0
    roster_rejected: int = 0
    cmd_received: int = 0
    cmd_rejected: int = 0
    cmd_duplicate: int = 0
    #: full-rate states accepted per sender id (who this drone actually hears at full rate)
    state_from: dict[int, int] = field(default_factory=dict, hash=False)

    @property
    def received(self) -> int:
        return self.state_received + self.roster_received + self.cmd_received

    @property
    def rejected(self) -> int:
        return self.state_rejected + self.roster_rejected + self.cmd_rejected


# --------------------------------------------------------------------------- protocols


@runtime_checkable
class RosterView(Protocol):
    """Read-only membership: who is alive, and everyone's latest low-rate roster entry."""

    def live_ids(self) -> frozenset[int]:
        """Ids whose liveliness token is up."""
        ...

    def roster(self) -> dict[int, AgentState]:
        """Latest roster entry per *live* id (ids without an entry yet are absent)."""
        ...

    def counters(self) -> LinkCounters: ...

    def close(self) -> None: ...


@runtime_checkable
class NeighbourLink(RosterView, Protocol):
    """One drone's link to the swarm. Non-blocking, thread-safe, no event loop.

    ``publish_*`` encode and send (raise :class:`~companion.link.wire.WireError` for a state
    that cannot be encoded, ``ValueError`` for another agent's state, :class:`LinkError` after
    :meth:`close`). Reads return snapshots; :meth:`poll_commands` drains.
    """

    @property
    def agent_id(self) -> int: ...

    def publish_state(self, state: AgentState) -> None:
        """Send my full-rate state on ``agent/<me>/state`` (call at the control rate)."""
        ...

    def publish_roster(self, state: AgentState) -> None:
        """Send my roster entry on ``roster/<me>`` (call at ~1-2 Hz)."""
        ...

    def set_neighbours(self, lead_id: int | None, lag_id: int | None) -> None:
        """Subscribe at full rate to exactly these ids (me and ``None`` are skipped).

        Subscriptions to ids no longer named are undeclared and their latest state forgotten.
        Calling it again with the same ids is cheap (no re-declaration).
        """
        ...

    def neighbours(self) -> frozenset[int]:
        """Ids currently subscribed at full rate."""
        ...

    def latest(self, agent_id: int) -> Received | None:
        """Latest full-rate state of a current neighbour, or ``None``."""
        ...

    def poll_commands(self) -> list[OperatorCommand]:
        """Operator commands for me or for all, oldest first, each nonce once; drains."""
        ...


# --------------------------------------------------------------------------- the store


class LinkStore:
    """Thread-safe landing place for incoming samples; shared by the real link and the fake.

    ``on_*`` may be called from any thread (Zenoh callbacks): each decodes, validates against
    the key, and stores under the lock. ``own_id`` is ``None`` for a read-only observer.
    """

    def __init__(
        self,
        keys: SwarmKeys,
        own_id: int | None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._keys = keys
        self._own = own_id
        self._clock = clock
        self._lock = threading.Lock()
        self._wanted: frozenset[int] = frozenset()
        self._latest: dict[int, Received] = {}
        self._live: set[int] = set()
        self._roster: dict[int, AgentState] = {}
        self._commands: deque[OperatorCommand] = deque(maxlen=_MAX_COMMANDS)
        self._nonces: deque[int] = deque(maxlen=_NONCE_MEMORY)
        self._c: dict[str, int] = dict.fromkeys(
            (
                "state_received",
                "state_rejected",
                "state_out_of_order",
                "roster_received",
                "roster_rejected",
                "cmd_received",
                "cmd_rejected",
                "cmd_duplicate",
            ),
            0,
        )
        self._state_from: dict[int, int] = {}

    # ---- ingest (any thread)

    def on_state(self, key: str, payload: bytes) -> None:
        key_id = self._keys.id_in(key, "state")
        try:
            s = decode_state(payload)
        except WireError:
            s = None
        now = self._clock()
        with self._lock:
            if s is None or key_id is None or s.agent_id != key_id:
                self._c["state_rejected"] += 1
                return
            if key_id not in self._wanted:
                return  # in flight while we undeclared: not ours any more
            self._c["state_received"] += 1
            self._state_from[key_id] = self._state_from.get(key_id, 0) + 1
            old = self._latest.get(key_id)
            older = old is not None and s.time_s < old.state.time_s
            if older and old is not None and now - old.rx_mono_s < STALE_REPLACE_S:
                self._c["state_out_of_order"] += 1
                return
            self._latest[key_id] = Received(s, now)

    def on_roster(self, key: str, payload: bytes) -> None:
        key_id = self._keys.id_in(key, "roster")
        try:
            s = decode_state(payload)
        except WireError:
            s = None
        with self._lock:
            if s is None or key_id is None or s.agent_id != key_id:
                self._c["roster_rejected"] += 1
                return
            self._c["roster_received"] += 1
            self._roster[key_id] = s  # low rate, one ordered stream per sender: last wins

    def on_command(self, key: str, payload: bytes) -> None:
        p = self._keys.prefix + "/cmd/"
        key_id = self._keys.id_in(key, "cmd")
        key_ok = key == p + "all" or key_id is not None
        try:
            c = decode_command(payload)
        except WireError:
            c = None
        with self._lock:
            if c is None or not key_ok or c.target_id != key_id:
                self._c["cmd_rejected"] += 1
                return
            if c.target_id is not None and self._own is not None and c.target_id != self._own:
                self._c["cmd_rejected"] += 1
                return
            self._c["cmd_received"] += 1
            if c.nonce in self._nonces:
                self._c["cmd_duplicate"] += 1
                return
            self._nonces.append(c.nonce)
            self._commands.append(c)

    def on_alive(self, key: str, present: bool) -> None:
        key_id = self._keys.id_in(key, "alive")
        if key_id is None:
            return
        with self._lock:
            if present:
                self._live.add(key_id)
            else:
                self._live.discard(key_id)
                self._roster.pop(key_id, None)

    def set_wanted(self, ids: frozenset[int]) -> None:
        with self._lock:
            self._wanted = ids
            for i in list(self._latest):
                if i not in ids:
                    del self._latest[i]

    # ---- reads (the app's thread)

    def wanted(self) -> frozenset[int]:
        with self._lock:
            return self._wanted

    def latest(self, agent_id: int) -> Received | None:
        with self._lock:
            return self._latest.get(agent_id)

    def live_ids(self) -> frozenset[int]:
        with self._lock:
            live = frozenset(self._live)
        return live if self._own is None else live | {self._own}

    def roster(self) -> dict[int, AgentState]:
        with self._lock:
            live = self._live if self._own is None else self._live | {self._own}
            return {i: s for i, s in self._roster.items() if i in live}

    def poll_commands(self) -> list[OperatorCommand]:
        with self._lock:
            out = list(self._commands)
            self._commands.clear()
            return out

    def counters(self) -> LinkCounters:
        with self._lock:
            return LinkCounters(**self._c, state_from=dict(self._state_from))


# --------------------------------------------------------------------------- the fake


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
        self.sent = 0
        self.lost = 0

    # ---- for links

    def subscribe(self, pattern: str, cb: _Sub) -> int:
        self._next_handle += 1
        self._subs[self._next_handle] = (pattern, cb)
        return self._next_handle

    def unsubscribe(self, handle: int) -> None:
        self._subs.pop(handle, None)
        self._alive_subs.pop(handle, None)

    def subscribe_alive(self, pattern: str, cb: _AliveSub) -> int:
        """Subscribe to liveliness with history: current tokens are reported at once."""
        self._next_handle += 1
        self._alive_subs[self._next_handle] = (pattern, cb)
        for tok in sorted(self._tokens):
            if _matches(pattern, tok):
                cb(tok, True)
        return self._next_handle

    def put(self, key: str, payload: bytes, sender: int | None = None) -> None:
        if sender is not None and sender in self._crashed:
            return
        self.pump()
        loss = self._loss_from.get(sender, self._loss) if sender is not None else self._loss
        for handle, (pattern, _) in list(self._subs.items()):
            if not _matches(pattern, key):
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

    def link(self, swarm: str, agent_id: int) -> FakeNeighbourLink:
        return FakeNeighbourLink(self, swarm, agent_id)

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
        for pattern, cb in list(self._alive_subs.values()):
            if _matches(pattern, key):
                cb(key, present)


class FakeRosterWatcher:
    """A read-only observer on an :class:`InMemoryBus` (what ``RosterWatcher`` is on Zenoh)."""

    def __init__(self, bus: InMemoryBus, swarm: str, own_id: int | None = None) -> None:
        self._bus = bus
        self.keys = SwarmKeys(swarm)
        self._store = LinkStore(self.keys, own_id, clock=bus.clock)
        self._handles = [
            bus.subscribe_alive(self.keys.alive_all, self._store.on_alive),
            bus.subscribe(self.keys.roster_all, self._store.on_roster),
        ]
        self._closed = False

    def live_ids(self) -> frozenset[int]:
        self._bus.pump()
        return self._store.live_ids()

    def roster(self) -> dict[int, AgentState]:
        self._bus.pump()
        return self._store.roster()

    def counters(self) -> LinkCounters:
        self._bus.pump()
        return self._store.counters()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for h in self._handles:
            self._bus.unsubscribe(h)


class OwnStateChecks:
    """What both links check before publishing: open, and my own state only."""

    _id: int
    _closed: bool

    @property
    def agent_id(self) -> int:
        return self._id

    def _check_publish(self, state: AgentState) -> None:
        if self._closed:
            raise LinkError("link is closed")
        if state.agent_id != self._id:
            raise ValueError(f"link {self._id} cannot publish agent {state.agent_id}'s state")


class FakeNeighbourLink(OwnStateChecks, FakeRosterWatcher):
    """:class:`NeighbourLink` on an :class:`InMemoryBus`; same keys, bytes and store as Zenoh."""

    def __init__(self, bus: InMemoryBus, swarm: str, agent_id: int) -> None:
        _check_id(agent_id)
        super().__init__(bus, swarm, own_id=agent_id)
        self._id = agent_id
        self._handles += [
            bus.subscribe(self.keys.cmd(None), self._store.on_command),
            bus.subscribe(self.keys.cmd(agent_id), self._store.on_command),
        ]
        self._state_subs: dict[int, int] = {}
        bus.declare_token(self.keys.alive(agent_id))


    def publish_state(self, state: AgentState) -> None:
        self._check_publish(state)
        self._bus.put(self.keys.state(self._id), encode_state(state), sender=self._id)

    def publish_roster(self, state: AgentState) -> None:
        self._check_publish(state)
        self._bus.put(self.keys.roster(self._id), encode_state(state), sender=self._id)

    def set_neighbours(self, lead_id: int | None, lag_id: int | None) -> None:
        if self._closed:
            raise LinkError("link is closed")
        want = frozenset(i for i in (lead_id, lag_id) if i is not None and i != self._id)
        for i in [i for i in self._state_subs if i not in want]:
            self._bus.unsubscribe(self._state_subs.pop(i))
        self._store.set_wanted(want)
        for i in want - self._state_subs.keys():
            self._state_subs[i] = self._bus.subscribe(self.keys.state(i), self._store.on_state)

    def neighbours(self) -> frozenset[int]:
        return frozenset(self._state_subs)

    def latest(self, agent_id: int) -> Received | None:
        self._bus.pump()
        return self._store.latest(agent_id)

    def poll_commands(self) -> list[OperatorCommand]:
        self._bus.pump()
        return self._store.poll_commands()

    def close(self) -> None:
        if self._closed:
            return
        for h in self._state_subs.values():
            self._bus.unsubscribe(h)
        self._state_subs.clear()
        super().close()
        if not self._bus.is_crashed(self._id):
            self._bus.undeclare_token(self.keys.alive(self._id))
