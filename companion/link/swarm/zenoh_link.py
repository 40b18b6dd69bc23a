"""The neighbour link over Eclipse Zenoh: the only module in the project that imports zenoh.

:class:`ZenohNeighbourLink` implements :class:`~companion.link.swarm.neighbours.NeighbourLink`;
:class:`RosterWatcher` is a read-only observer for ``companion status``; :func:`send_command`
is what ``companion swarm <command>`` does. Keys, validation and counters are those of
:mod:`companion.link.swarm.key_exprs` and :mod:`companion.link.swarm.store` (:class:`LinkStore`):
Zenoh
callbacks run on Zenoh threads, decode there and store under a lock; the app polls. Nothing
here touches an event loop.

QoS: the full-rate state is published with ``CongestionControl.DROP``, ``Priority.REAL_TIME``,
``express=True`` (a late phase is worthless, never queue it). The roster uses ``DROP`` at
``Priority.DATA``; operator commands use ``BLOCK`` at ``Priority.INTERACTIVE_HIGH``.

The loopback discovery recipe is built by :func:`companion.link.swarm.zenoh_config.loopback_config`.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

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
from companion.link.swarm.zenoh_config import one_line

__all__ = ["RosterWatcher", "ZenohNeighbourLink", "next_counter", "send_command"]


_log = logging.getLogger(__name__)


_last_counter = (secrets.randbits(31) + 1) << 32  # a random, non-zero session


def next_counter() -> int:
    """This process's next command counter: its random session (high 32 bits, drawn once)
    and the command's sequence in it (low 32 bits: 1, 2, …); command_gate.py. No clock."""
    global _last_counter
    _last_counter += 1
    return _last_counter


def _open(zenoh_config_json5: str) -> zenoh.Session:
    try:
        return zenoh.open(zenoh.Config.from_json5(zenoh_config_json5))
    except zenoh.ZError as e:
        raise LinkError(f"cannot open the Zenoh session: {one_line(str(e))}") from e


def _close(session: Any) -> None:
    """Close ``session``; never raise, this runs in ``finally`` blocks and on shutdown."""
    # Any: zenoh's stub leaves close() untyped.
    try:
        session.close()
    except zenoh.ZError as e:  # e.g. "close operation timed out" with a handshake in flight
        _log.warning("Zenoh session close: %s", e)


def _sample_cb(handler: Callable[[str, bytes], None]) -> Callable[[zenoh.Sample], None]:
    def cb(sample: zenoh.Sample) -> None:
        handler(str(sample.key_expr), sample.payload.to_bytes())

    return cb


def _alive_cb(handler: Callable[[str, bool], None]) -> Callable[[zenoh.Sample], None]:
    def cb(sample: zenoh.Sample) -> None:
        handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    return cb


class _SwarmSession:
    """What watchers and links share: one session, a store, liveliness + roster subscribers."""

    def __init__(self, zenoh_config_json5: str, swarm: str, own_id: int | None,
                 clock: Callable[[], float], instance: int | None = None,
                 all_states: bool = False) -> None:
        self.keys = SwarmKeys(swarm)
        self.store = LinkStore(self.keys, own_id, clock=clock, own_instance=instance,
                               all_states=all_states)
        self.closed = False
        self.session = _open(zenoh_config_json5)
        try:
            self.subs: list[Any] = [
                self.session.liveliness().declare_subscriber(
                    self.keys.alive_all, _alive_cb(self.store.on_alive), history=True
                ),
                self.session.declare_subscriber(
                    self.keys.roster_all, _sample_cb(self.store.on_roster)
                ),
            ]
            if all_states:
                self.subs.append(self.session.declare_subscriber(
                    self.keys.state_all, _sample_cb(self.store.on_state)))
        except BaseException:
            _close(self.session)
            raise

    def close(self) -> None:
        """Close the session (idempotent); its liveliness token, if any, goes with it."""
        if not self.closed:
            self.closed = True
            _close(self.session)


class RosterWatcher:
    """Read-only swarm observer: liveliness + roster, no token of its own (for ``status``).

    ``full_rate``: also every drone's full-rate state (``agent/*/state``, for the console;
    :meth:`latest_received`). Implements :class:`~companion.link.swarm.neighbours.RosterView`.
    Close it (or use ``with``).
    """

    def __init__(self, zenoh_config_json5: str, swarm: str, *,
                 clock: Callable[[], float] = time.monotonic, full_rate: bool = False) -> None:
        self._s = _SwarmSession(zenoh_config_json5, swarm, None, clock, all_states=full_rate)
        self.keys = self._s.keys

    def __enter__(self) -> RosterWatcher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def live_ids(self) -> frozenset[int]:
        return self._s.store.live_ids()

    def roster(self) -> dict[int, AgentState]:
        return self._s.store.roster()

    def roster_received(self) -> dict[int, Received]:
        return self._s.store.roster_received()

    def latest_received(self) -> dict[int, Received]:
        """Each live drone's newest full-rate state (empty unless ``full_rate``)."""
        return self._s.store.latest_received()

    def counters(self) -> LinkCounters:
        return self._s.store.counters()

    def close(self) -> None:
        self._s.close()


class ZenohNeighbourLink:
    """:class:`~companion.link.swarm.neighbours.NeighbourLink` over a real Zenoh session.

    Opening it declares the liveliness token ``alive/<id>``, subscribes to liveliness (with
    history), to the roster and to ``cmd/all`` + ``cmd/<id>``. Full-rate state subscriptions
    follow :meth:`set_neighbours`. Raises :class:`LinkError` if the session cannot be opened.
    ``clock`` stamps arrivals (:attr:`Received.rx_mono_s`); keep the default outside benchmarks.
    """

    def __init__(self, zenoh_config_json5: str, swarm: str, agent_id: int, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._id = check_id(agent_id)
        self.instance = secrets.randbits(32)
        self._lock = threading.Lock()  # serialises set_neighbours / close
        self._state_subs: dict[int, Any] = {}
        self._s = s = _SwarmSession(zenoh_config_json5, swarm, agent_id, clock, self.instance)
        self.keys = keys = s.keys
        store = s.store
        try:
            self._state_pub = s.session.declare_publisher(
                keys.state(agent_id),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._roster_pub = s.session.declare_publisher(
                keys.roster(agent_id),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
            )
            s.subs += [
                s.session.declare_subscriber(keys.cmd(None), _sample_cb(store.on_command)),
                s.session.declare_subscriber(keys.cmd(agent_id), _sample_cb(store.on_command)),
            ]
            self._token = s.session.liveliness().declare_token(keys.alive(agent_id))
        except BaseException:
            self.close()
            raise

    @property
    def agent_id(self) -> int:
        return self._id

    def publish_state(self, state: AgentState) -> None:
        check_own_state(self._id, self._s.closed, state)
        self._put(self._state_pub, encode_state(state))

    def publish_roster(self, state: AgentState) -> None:
        """My roster entry, with the ids whose liveliness I see (wire.encode_roster)."""
        check_own_state(self._id, self._s.closed, state)
        self._put(self._roster_pub, encode_roster(state, self._s.store.live_ids()))

    def _put(self, pub: zenoh.Publisher, payload: bytes) -> None:
        try:
            pub.put(payload)
        except zenoh.ZError as e:  # closed by another thread between the check and the put
            raise LinkError(f"publish failed: {e}") from e

    def set_neighbours(self, lead_id: int | None, lag_id: int | None) -> None:
        want = frozenset(i for i in (lead_id, lag_id) if i is not None and i != self._id)
        with self._lock:
            if self._s.closed:
                raise LinkError("link is closed")
            if want == self._state_subs.keys():
                return
            self._s.store.set_wanted(want)
            for i in [i for i in self._state_subs if i not in want]:
                self._state_subs.pop(i).undeclare()
            for i in sorted(want - self._state_subs.keys()):
                self._state_subs[i] = self._s.session.declare_subscriber(
                    self.keys.state(i), _sample_cb(self._s.store.on_state)
                )

    def neighbours(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._state_subs)

    def live_ids(self) -> frozenset[int]:
        return self._s.store.live_ids()

    def roster(self) -> dict[int, AgentState]:
        return self._s.store.roster()

    def roster_received(self) -> dict[int, Received]:
        return self._s.store.roster_received()

    def latest(self, agent_id: int) -> Received | None:
        return self._s.store.latest(agent_id)

    def poll_commands(self) -> list[OperatorCommand]:
        return self._s.store.poll_commands()

    def snapshot(self) -> LinkSnapshot:
        return self._s.store.snapshot()

    def counters(self) -> LinkCounters:
        return self._s.store.counters()

    def close(self) -> None:
        with self._lock:
            self._state_subs.clear()
            self._s.close()


def _matching(pub: zenoh.Publisher) -> bool:
    # The 1.10 stub says bool; the binding returns a MatchingStatus. Accept both.
    status: Any = pub.matching_status
    return bool(getattr(status, "matching", status))


def send_command(
    zenoh_config_json5: str,
    swarm: str,
    command: OperatorCommand,
    *,
    route_timeout_s: float = 2.0,
    repeats: int = 3,
    interval_s: float = 0.1,
) -> bool:
    """Send ``command`` to ``command.target_id`` (or the whole swarm) and close the session.

    Waits up to ``route_timeout_s`` for a subscriber of the command key to be known (the
    publisher's matching status), then puts the command ``repeats`` times ``interval_s`` apart
    (receivers take the counter once), so drones whose routes arrive a little later still get it.
    Returns whether any receiver was seen; the command is sent either way.
    """
    keys = SwarmKeys(swarm)
    session = _open(zenoh_config_json5)
    try:
        pub = session.declare_publisher(
            keys.cmd(command.target_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        deadline = time.monotonic() + route_timeout_s
        matched = _matching(pub)
        while not matched and time.monotonic() < deadline:
            time.sleep(0.01)
            matched = _matching(pub)
        payload = encode_command(command)
        for k in range(max(repeats, 1)):
            if k:
                time.sleep(interval_s)
            pub.put(payload)
        time.sleep(0.05)  # let the last put leave before the session closes
        return matched
    finally:
        _close(session)
