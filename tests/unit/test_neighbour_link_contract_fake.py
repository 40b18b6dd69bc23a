"""The neighbour-link contract (``tests/contracts/neighbour_link_contract.py``) run against
:class:`~companion.testing.fake_bus.FakeNeighbourLink` on an in-memory bus, on a manual clock."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest

from companion.link.swarm.neighbours import NeighbourLink, RosterView
from companion.link.swarm.wire import OperatorCommand
from companion.testing.fake_bus import InMemoryBus
from companion.testing.manual_clock import ManualClock
from tests.contracts import neighbour_link_contract as contract

#: How far the fake rig moves its clock per look at the condition waited for.
TICK_S = 0.01


class FakeRig:
    """:class:`~tests.contracts.neighbour_link_contract.LinkRig` on an :class:`InMemoryBus`."""

    def __init__(self) -> None:
        self.swarm = "contract"
        self.clock = ManualClock(start_s=100.0)
        self.bus = InMemoryBus(clock=self.clock.monotonic)
        self.opened: list[RosterView] = []

    def link(self, agent_id: int) -> NeighbourLink:
        link = self.bus.link(self.swarm, agent_id)
        self.opened.append(link)
        return link

    def watcher(self) -> RosterView:
        watcher = self.bus.watcher(self.swarm)
        self.opened.append(watcher)
        return watcher

    def send_command(self, command: OperatorCommand) -> None:
        self.bus.send_command(self.swarm, command)

    def inject(self, key: str, payload: bytes) -> None:
        self.bus.inject(key, payload)

    def wait_until(self, pred: Callable[[], bool], timeout_s: float = 3.0) -> None:
        end = self.clock.now_s + timeout_s
        while not pred():
            if self.clock.now_s > end:
                pytest.fail(f"condition not met within {timeout_s} s (simulated)")
            self.clock.advance(TICK_S)

    def settle(self) -> None:
        self.clock.advance(0.2)
        self.bus.pump()


@contextmanager
def fake_rig() -> Iterator[FakeRig]:
    rig = FakeRig()
    try:
        yield rig
    finally:
        for x in rig.opened:
            x.close()


@pytest.mark.parametrize("check", contract.CHECKS, ids=list(contract.ids(contract.CHECKS)))
def test_the_fake_link_meets_the_contract(check: Callable[[contract.LinkRig], None]) -> None:
    contract.run(check, fake_rig)
