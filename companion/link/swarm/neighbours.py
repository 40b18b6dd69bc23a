"""The neighbour-link seam: what a drone needs from the swarm network, as small Protocols.

Two implementations: :class:`companion.link.swarm.zenoh_link.ZenohNeighbourLink` (the only module
importing zenoh) and :class:`companion.testing.fake_bus.FakeNeighbourLink` (in memory). Both land
what they receive in a :class:`~companion.link.swarm.store.LinkStore`. No event loop here: the app
*polls* the link from its control loop, once per tick, with :meth:`NeighbourLink.snapshot`.
The key expressions are in :mod:`companion.link.swarm.key_exprs`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from companion.link.swarm.store import LinkCounters, LinkSnapshot, Received
from companion.link.swarm.wire import AgentState, OperatorCommand

__all__ = ["NeighbourLink", "RosterView"]


@runtime_checkable
class RosterView(Protocol):
    """Read-only membership: who is alive, and everyone's latest low-rate roster entry."""

    def live_ids(self) -> frozenset[int]:
        """Ids whose liveliness token is up."""
        ...

    def roster_received(self) -> dict[int, Received]:
        """:meth:`roster` with each entry's local arrival time (``time.monotonic()``)."""
        ...

    def roster(self) -> dict[int, AgentState]:
        """Latest roster entry per *live* id (ids without an entry yet are absent)."""
        ...

    def counters(self) -> LinkCounters: ...

    def close(self) -> None: ...


@runtime_checkable
class NeighbourLink(RosterView, Protocol):
    """One drone's link to the swarm. Non-blocking, thread-safe, no event loop.

    ``publish_*`` encode and send (raise :class:`~companion.link.swarm.wire.WireError` for a state
    that cannot be encoded, ``ValueError`` for another agent's state, :class:`LinkError` after
    :meth:`close`). Reads return snapshots; :meth:`poll_commands` drains.
    """

    @property
    def agent_id(self) -> int: ...

    @property
    def instance(self) -> int:
        """This process's random instance number (tells two processes of one id apart)."""
        ...

    def publish_state(self, state: AgentState) -> None:
        """Send my full-rate state on ``agent/<me>/state`` (at ``control.state_rate_hz``)."""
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

    def snapshot(self) -> LinkSnapshot:
        """One immutable view for a control tick (drains the pending commands)."""
        ...
