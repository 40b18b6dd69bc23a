"""The neighbour link over Eclipse Zenoh: the only module in the project that imports zenoh.

:class:`ZenohNeighbourLink` implements :class:`~companion.link.neighbours.NeighbourLink`;
:class:`RosterWatcher` is a read-only observer for ``companion status``; :func:`send_command`
is what ``companion swarm <command>`` does. Keys, validation and counters are those of
:mod:`companion.link.neighbours` (:class:`LinkStore`): Zenoh callbacks run on Zenoh threads,
decode there and store under a lock; the app polls. Nothing here touches an event loop.

QoS: the full-rate state is published with ``CongestionControl.DROP``, ``Priority.REAL_TIME``,
``express=True`` (a late phase is worthless, never queue it). The roster uses ``DROP`` at
``Priority.DATA``; operator commands use ``BLOCK`` at ``Priority.INTERACTIVE_HIGH``.

Loopback discovery (:func:`loopback_config`)
--------------------------------------------
For N peers on one machine (the SITL demo and the tests). Agent ``i`` listens on
``tcp/127.0.0.1:<port_base + i>`` and connects to **every lower id in the span**
(``port_base + 0 .. port_base + min(i, span) - 1``); multicast scouting is off, gossip is on,
``connect/retry`` starts at 100 ms (capped at 500 ms), ``scouting/delay`` is 200 ms and the lease
is ``lease_ms`` (500 ms: a frozen or cut-off drone disappears from the others in ~0.5-1 s).
``transport/unicast/open_timeout`` and ``accept_timeout`` are 1 s instead of 10 s: a *frozen*
process (SIGSTOP, hung) still completes TCP connects in its kernel but never answers the Zenoh
handshake, and with the default a peer redialling it needed ~9 s to ``close()`` (measured).

Why not "connect to the first one or two seeds" (zenoh.md's recipe): if the seed drones are not
running (drones 3, 4 and 5 started alone), nobody would ever meet. With "all lower ids", every
running agent except the lowest one dials the lowest running one, so the running agents always
form one connected graph, whichever ids are up and in whatever order they start; gossip (and the
direct dials) make it a full mesh. An absent id costs one refused loopback connect per 500 ms.
A lower id that starts late is dialled by the higher ones within the 500 ms retry cap.

``agent_id=None`` (tools: status, swarm commands) does not listen at all and dials every port of
the span, so it sees whichever agents are up. Agents with ``id >= span`` dial the whole span and
need at least one agent of the span to be running (or gossip from one that is). Opening a
session never waits more than ``scouting/delay`` (200 ms) for absent endpoints.
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from companion.link.neighbours import (
    LinkCounters,
    LinkError,
    LinkStore,
    OwnStateChecks,
    Received,
    SwarmKeys,
)
from companion.link.wire import (
    MAX_AGENT_ID,
    AgentState,
    OperatorCommand,
    encode_command,
    encode_state,
)

__all__ = [
    "RosterWatcher",
    "ZenohNeighbourLink",
    "loopback_config",
    "new_nonce",
    "send_command",
]


_log = logging.getLogger(__name__)


def loopback_config(
    agent_id: int | None, port_base: int, span: int = 16, lease_ms: int = 500
) -> str:
    """A Zenoh JSON5 config for agent ``agent_id`` (``None`` = a tool) of a loopback swarm.

    See the module docstring for the recipe. ``span`` is how many consecutive ids (from 0) the
    swarm may use for discovery; ports ``port_base .. port_base + span - 1`` are the swarm's.
    """
    if span < 1:
        raise ValueError(f"span must be >= 1, got {span}")
    if lease_ms < 100:
        raise ValueError(f"lease_ms must be >= 100, got {lease_ms}")
    if agent_id is not None and not 0 <= agent_id <= MAX_AGENT_ID:
        raise ValueError(f"agent_id must be in [0, {MAX_AGENT_ID}], got {agent_id}")
    top = port_base + max(span, 0 if agent_id is None else agent_id + 1) - 1
    if port_base < 1024 or top > 65535:
        raise ValueError(f"ports {port_base}..{top} are not all in 1024..65535")
    if agent_id is None:
        listen: list[str] = []
        dial = range(span)
    else:
        listen = [f"tcp/127.0.0.1:{port_base + agent_id}"]
        dial = range(min(agent_id, span))
    cfg: dict[str, Any] = {
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {
            "endpoints": [f"tcp/127.0.0.1:{port_base + i}" for i in dial],
            "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2},
        },
        "scouting": {
            "delay": 200,
            "multicast": {"enabled": False},
            "gossip": {"enabled": True},
        },
        "transport": {
            "unicast": {"open_timeout": 1000, "accept_timeout": 1000},
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4}},
        },
    }
    return json.dumps(cfg, indent=2)


def new_nonce() -> int:
    """A random 64-bit command nonce."""
    return secrets.randbits(64)


def _open(zenoh_config_json5: str) -> zenoh.Session:
    try:
        return zenoh.open(zenoh.Config.from_json5(zenoh_config_json5))
    except zenoh.ZError as e:
        raise LinkError(f"cannot open the Zenoh session: {e}") from e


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


class RosterWatcher:
    """Read-only swarm observer: liveliness + roster, no token of its own (for ``status``).

    Implements :class:`~companion.link.neighbours.RosterView`. Close it (or use ``with``).
    """

    def __init__(
        self,
        zenoh_config_json5: str,
        swarm: str,
        *,
        clock: Callable[[], float] = time.monotonic,
        _own_id: int | None = None,
    ) -> None:
        self.keys = SwarmKeys(swarm)
        self._store = LinkStore(self.keys, _own_id, clock=clock)
        self._closed = False
        self._session = _open(zenoh_config_json5)
        try:
            self._subs: list[Any] = [
                self._session.liveliness().declare_subscriber(
                    self.keys.alive_all, _alive_cb(self._store.on_alive), history=True
                ),
                self._session.declare_subscriber(
                    self.keys.roster_all, _sample_cb(self._store.on_roster)
                ),
            ]
        except BaseException:
            _close(self._session)
            raise

    def __enter__(self) -> RosterWatcher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def live_ids(self) -> frozenset[int]:
        return self._store.live_ids()

    def roster(self) -> dict[int, AgentState]:
        return self._store.roster()

    def counters(self) -> LinkCounters:
        return self._store.counters()

    def close(self) -> None:
        """Close the session (idempotent). Its liveliness token, if any, goes with it."""
        if self._closed:
            return
        self._closed = True
        _close(self._session)


class ZenohNeighbourLink(OwnStateChecks, RosterWatcher):
    """:class:`~companion.link.neighbours.NeighbourLink` over a real Zenoh session.

    Opening it declares the liveliness token ``alive/<id>``, subscribes to liveliness (with
    history), to the roster and to ``cmd/all`` + ``cmd/<id>``. Full-rate state subscriptions
    follow :meth:`set_neighbours`. Raises :class:`LinkError` if the session cannot be opened.
    ``clock`` stamps arrivals (:attr:`Received.rx_mono_s`); keep the default outside benchmarks.
    """

    def __init__(
        self,
        zenoh_config_json5: str,
        swarm: str,
        agent_id: int,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.keys = SwarmKeys(swarm)
        self.keys.alive(agent_id)  # validates the id
        self._id = agent_id
        self._lock = threading.Lock()  # serialises set_neighbours / close
        self._state_subs: dict[int, Any] = {}
        super().__init__(zenoh_config_json5, swarm, clock=clock, _own_id=agent_id)
        s = self._session
        try:
            self._state_pub = s.declare_publisher(
                self.keys.state(agent_id),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._roster_pub = s.declare_publisher(
                self.keys.roster(agent_id),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
            )
            self._subs += [
                s.declare_subscriber(self.keys.cmd(None), _sample_cb(self._store.on_command)),
                s.declare_subscriber(self.keys.cmd(agent_id), _sample_cb(self._store.on_command)),
            ]
            self._token = s.liveliness().declare_token(self.keys.alive(agent_id))
        except BaseException:
            self.close()
            raise


    def publish_state(self, state: AgentState) -> None:
        self._put(self._state_pub, state)

    def publish_roster(self, state: AgentState) -> None:
        self._put(self._roster_pub, state)

    def _put(self, pub: zenoh.Publisher, state: AgentState) -> None:
        self._check_publish(state)
        payload = encode_state(state)
        try:
            pub.put(payload)
        except zenoh.ZError as e:  # closed by another thread between the check and the put
            raise LinkError(f"publish failed: {e}") from e

    def set_neighbours(self, lead_id: int | None, lag_id: int | None) -> None:
        want = frozenset(i for i in (lead_id, lag_id) if i is not None and i != self._id)
        with self._lock:
            if self._closed:
                raise LinkError("link is closed")
            if want == self._state_subs.keys():
                return
            self._store.set_wanted(want)
            for i in [i for i in self._state_subs if i not in want]:
                self._state_subs.pop(i).undeclare()
            for i in sorted(want - self._state_subs.keys()):
                self._state_subs[i] = self._session.declare_subscriber(
                    self.keys.state(i), _sample_cb(self._store.on_state)
                )

    def neighbours(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._state_subs)

    def latest(self, agent_id: int) -> Received | None:
        return self._store.latest(agent_id)

    def poll_commands(self) -> list[OperatorCommand]:
        return self._store.poll_commands()

    def close(self) -> None:
        with self._lock:
            self._state_subs.clear()
            super().close()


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
    (receivers drop repeats by nonce), so drones whose routes arrive a little later still get it.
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
