"""Where incoming swarm messages land: a thread-safe store, and the values read out of it.

The real link (:mod:`companion.link.swarm.zenoh_link`) delivers samples on Zenoh-owned threads into
a
:class:`LinkStore` (everything behind one ``threading.Lock``); the in-memory fake
(:mod:`companion.testing.fake_bus`) feeds the very same store with the same encoded bytes, so
validation, counters and membership behave identically in unit tests. The drone's control loop
reads the store once per tick as one immutable :class:`LinkSnapshot`.

A message is **rejected** (counted, dropped, never raised) when it does not decode, when its
content contradicts its key (a state on ``agent/3/state`` claiming ``agent_id`` 4; a command on
``cmd/all`` with a target), when it is not believable after the one held
(:mod:`companion.link.swarm.plausible`), or — a roster entry — when its sender is not live. Operator
commands pass the :class:`~companion.link.swarm.command_gate.CommandGate`: repeats merged, replays
rejected, one pending slot per command kind.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from companion.errors import LinkError
from companion.link.swarm.command_gate import CommandGate
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.plausible import verdict
from companion.link.swarm.wire import (
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_roster,
    decode_state,
)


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
    state_implausible: int = 0
    roster_received: int = 0
    roster_rejected: int = 0
    roster_not_live: int = 0
    roster_out_of_order: int = 0
    roster_implausible: int = 0
    roster_duplicate_id: int = 0
    cmd_received: int = 0
    cmd_rejected: int = 0
    cmd_duplicate: int = 0
    cmd_replayed: int = 0
    #: full-rate states accepted per sender id (who this drone actually hears at full rate)
    state_from: dict[int, int] = field(default_factory=dict, hash=False)

    @property
    def received(self) -> int:
        return self.state_received + self.roster_received + self.cmd_received

    @property
    def rejected(self) -> int:
        """Malformed, contradictory, implausible, from a non-member, or replayed."""
        return (self.state_rejected + self.state_implausible + self.roster_rejected
                + self.roster_not_live + self.roster_implausible + self.cmd_rejected
                + self.cmd_replayed)

    @property
    def cmd_accepted(self) -> int:
        """Operator commands taken (each once, repeats not counted)."""
        return self.cmd_received - self.cmd_duplicate - self.cmd_replayed

    @property
    def cmd_refused(self) -> int:
        """Operator commands refused: malformed, not for this drone, or replayed."""
        return self.cmd_rejected + self.cmd_replayed


@dataclass(frozen=True, slots=True)
class LinkSnapshot:
    """Everything one control tick needs from the swarm link, read at once under one lock.

    ``live`` includes the drone itself; ``roster`` holds the newest low-rate entry of each
    live id, with its local arrival time (ages are measured by arrival, never by the sender's
    clock); ``latest`` the newest full-rate state of each subscribed neighbour with its local
    arrival time; ``commands`` the operator commands received since the previous snapshot.
    """

    live: frozenset[int] = frozenset()
    roster: Mapping[int, Received] = field(default_factory=dict)
    latest: Mapping[int, Received] = field(default_factory=dict)
    commands: tuple[OperatorCommand, ...] = ()
    cmd_accepted: int = 0
    cmd_refused: int = 0
    #: the newest state of *another* process announcing this drone's id, if any was heard
    duplicate: Received | None = None
    #: the last news of drones whose liveliness went away (kept until they come back)
    lost: Mapping[int, Received] = field(default_factory=dict)
    #: whom each live drone hears (the ids in its newest roster entry), for those that say
    hears: Mapping[int, frozenset[int]] = field(default_factory=dict)

    def deaf_to(self, own_id: int) -> frozenset[int]:
        """The live drones whose newest roster entry does not list ``own_id``: they do not
        hear it (its liveliness is not reaching them, or their access rules drop it)."""
        return frozenset(j for j, ids in self.hears.items()
                         if j != own_id and j in self.live and own_id not in ids)


def check_own_state(own_id: int, closed: bool, state: AgentState) -> None:
    """What every link checks before publishing: still open, and my own state only."""
    if closed:
        raise LinkError("link is closed")
    if state.agent_id != own_id:
        raise ValueError(f"link {own_id} cannot publish agent {state.agent_id}'s state")


#: Lost drones remembered at most (the oldest forgotten first).
MAX_LOST = 1000

_COUNTERS = (
    "state_received", "state_rejected", "state_out_of_order", "state_implausible",
    "roster_received", "roster_rejected", "roster_not_live", "roster_out_of_order",
    "roster_duplicate_id",
    "roster_implausible", "cmd_received", "cmd_rejected", "cmd_duplicate", "cmd_replayed",
)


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
        own_instance: int | None = None,
        *,
        all_states: bool = False,
    ) -> None:
        self._keys = keys
        self._all_states = all_states  # an observer taking every drone's full-rate state
        self._own = own_id
        self._own_instance = own_instance
        self._duplicate: Received | None = None
        self._lost: dict[int, Received] = {}
        self._clock = clock
        self._lock = threading.Lock()
        self._wanted: frozenset[int] = frozenset()
        self._latest: dict[int, Received] = {}
        self._live: set[int] = set()
        self._roster: dict[int, Received] = {}
        self._hears: dict[int, frozenset[int]] = {}
        self._gate = CommandGate()
        self._c: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self._state_from: dict[int, int] = {}

    # ---- ingest (any thread)

    def on_state(self, key: str, payload: bytes) -> None:
        key_id, s = self._decode_state(key, payload, "state")
        now = self._clock()
        with self._lock:
            if s is None or key_id is None:
                self._c["state_rejected"] += 1
                return
            if key_id not in self._wanted and not self._all_states:
                return  # in flight while we undeclared: not ours any more
            self._c["state_received"] += 1
            self._state_from[key_id] = self._state_from.get(key_id, 0) + 1
            self._keep(self._latest, "state", key_id, s, now)

    def on_roster(self, key: str, payload: bytes) -> None:
        key_id = self._keys.id_in(key, "roster")
        try:
            s, hears = decode_roster(payload)
        except WireError:
            s, hears = None, None
        if s is not None and s.agent_id != key_id:
            s = None
        now = self._clock()
        with self._lock:
            if s is None or key_id is None:
                self._c["roster_rejected"] += 1
                return
            if (key_id == self._own and self._own_instance is not None
                    and s.instance != self._own_instance):  # another process with my id
                self._c["roster_duplicate_id"] += 1
                self._duplicate = Received(s, now)
                return
            if key_id not in self._live and key_id != self._own:
                self._c["roster_not_live"] += 1
                return
            self._c["roster_received"] += 1
            if self._keep(self._roster, "roster", key_id, s, now) and hears is not None:
                self._hears[key_id] = hears

    def _decode_state(self, key: str, payload: bytes, kind: str
                      ) -> tuple[int | None, AgentState | None]:
        """The key's id and the state, or ``None`` for what does not decode or match the key."""
        key_id = self._keys.id_in(key, kind)
        try:
            s = decode_state(payload)
        except WireError:
            return key_id, None
        return key_id, s if s.agent_id == key_id else None

    def _keep(self, table: dict[int, Received], kind: str, key_id: int, s: AgentState,
              now: float) -> bool:
        """Hold ``s`` unless it is not believable after the one held (counted by reason)."""
        old = table.get(key_id)
        why = verdict(old.state, old.rx_mono_s, s, now) if old else None
        if why is None:
            table[key_id] = Received(s, now)
            return True
        self._c[f"{kind}_{why}"] += 1
        return False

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
            outcome = self._gate.offer(c)
            if outcome != "accepted":
                self._c[f"cmd_{outcome}"] += 1

    def on_alive(self, key: str, present: bool) -> None:
        key_id = self._keys.id_in(key, "alive")
        if key_id is None:
            return
        with self._lock:
            if present:
                self._live.add(key_id)
                self._lost.pop(key_id, None)
            else:
                self._live.discard(key_id)
                self._hears.pop(key_id, None)
                last = self._roster.pop(key_id, None)
                latest = self._latest.get(key_id)
                if latest is not None and (last is None or latest.state.time_s > last.state.time_s):
                    last = latest
                if last is not None and key_id != self._own:
                    self._lost[key_id] = last
                    while len(self._lost) > MAX_LOST:
                        del self._lost[next(iter(self._lost))]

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

    def latest_received(self) -> dict[int, Received]:
        """The newest full-rate state of each live id held, with its arrival time."""
        with self._lock:
            return {i: r for i, r in self._latest.items() if i in self._live}

    def live_ids(self) -> frozenset[int]:
        with self._lock:
            live = frozenset(self._live)
        return live if self._own is None else live | {self._own}

    def roster_received(self) -> dict[int, Received]:
        """Like :meth:`roster`, with each entry's local arrival time."""
        with self._lock:
            live = self._live if self._own is None else self._live | {self._own}
            return {i: r for i, r in self._roster.items() if i in live}

    def roster(self) -> dict[int, AgentState]:
        with self._lock:
            live = self._live if self._own is None else self._live | {self._own}
            return {i: r.state for i, r in self._roster.items() if i in live}

    def poll_commands(self) -> list[OperatorCommand]:
        with self._lock:
            return list(self._gate.drain())

    def snapshot(self) -> LinkSnapshot:
        """Live ids, roster, neighbours' newest states and the pending commands (drained)."""
        with self._lock:
            live = frozenset(self._live if self._own is None else self._live | {self._own})
            snap = LinkSnapshot(
                live=live,
                roster=MappingProxyType({i: r for i, r in self._roster.items() if i in live}),
                latest=MappingProxyType(dict(self._latest)),
                commands=self._gate.drain(),
                cmd_accepted=(self._c["cmd_received"] - self._c["cmd_duplicate"]
                              - self._c["cmd_replayed"]),
                cmd_refused=self._c["cmd_rejected"] + self._c["cmd_replayed"],
                duplicate=self._duplicate,
                lost=MappingProxyType(dict(self._lost)),
                hears=MappingProxyType({i: h for i, h in self._hears.items() if i in live}),
            )
            return snap

    def counters(self) -> LinkCounters:
        with self._lock:
            return LinkCounters(**self._c, state_from=dict(self._state_from))
