"""Where incoming swarm messages land: a thread-safe store, and the values read out of it.

The real link (:mod:`companion.link.zenoh_link`) delivers samples on Zenoh-owned threads into a
:class:`LinkStore` (everything behind one ``threading.Lock``); the in-memory fake
(:mod:`companion.testing.bus`) feeds the very same store with the same encoded bytes, so
validation, counters and membership behave identically in unit tests. The drone's control loop
reads the store once per tick as one immutable :class:`LinkSnapshot`.

A message is **rejected** (counted, dropped, never raised) when it does not decode, or when its
content contradicts its key (a state on ``agent/3/state`` claiming ``agent_id`` 4; a command on
``cmd/all`` with a target). Operator commands are de-duplicated by nonce, so a sender may
repeat a command to make up for a route that was not ready yet.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from companion.errors import LinkError
from companion.link.keys import SwarmKeys
from companion.link.wire import (
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_state,
)

#: A newer-looking sample replaces an older one only if its sender time is not earlier, unless
#: the one held is older than this (locally): then a sender whose clock stepped back recovers.
STALE_REPLACE_S = 0.5
#: Operator commands held between two reads (one control tick); older ones are dropped first.
MAX_PENDING_COMMANDS = 64
#: Command nonces remembered for de-duplication.
NONCE_MEMORY = 256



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


@dataclass(frozen=True, slots=True)
class LinkSnapshot:
    """Everything one control tick needs from the swarm link, read at once under one lock.

    ``live`` includes the drone itself; ``roster`` holds the newest low-rate entry of each
    live id; ``latest`` the newest full-rate state of each subscribed neighbour with its local
    arrival time; ``commands`` the operator commands received since the previous snapshot.
    """

    live: frozenset[int] = frozenset()
    roster: Mapping[int, AgentState] = field(default_factory=dict)
    latest: Mapping[int, Received] = field(default_factory=dict)
    commands: tuple[OperatorCommand, ...] = ()


def check_own_state(own_id: int, closed: bool, state: AgentState) -> None:
    """What every link checks before publishing: still open, and my own state only."""
    if closed:
        raise LinkError("link is closed")
    if state.agent_id != own_id:
        raise ValueError(f"link {own_id} cannot publish agent {state.agent_id}'s state")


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
        self._commands: deque[OperatorCommand] = deque(maxlen=MAX_PENDING_COMMANDS)
        self._nonces: deque[int] = deque(maxlen=NONCE_MEMORY)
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

    def snapshot(self) -> LinkSnapshot:
        """Live ids, roster, neighbours' newest states and the pending commands (drained)."""
        with self._lock:
            live = frozenset(self._live if self._own is None else self._live | {self._own})
            snap = LinkSnapshot(
                live,
                MappingProxyType({i: s for i, s in self._roster.items() if i in live}),
                MappingProxyType(dict(self._latest)),
                tuple(self._commands),
            )
            self._commands.clear()
            return snap

    def counters(self) -> LinkCounters:
        with self._lock:
            return LinkCounters(**self._c, state_from=dict(self._state_from))
