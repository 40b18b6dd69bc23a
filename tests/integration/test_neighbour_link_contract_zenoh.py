"""The neighbour-link contract (``tests/contracts/neighbour_link_contract.py``) run against
:class:`~companion.link.swarm.zenoh_link.ZenohNeighbourLink` on real Zenoh sessions on
127.0.0.1 (peers on this test worker's own ports), in real time."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import zenoh

from companion.link.swarm.neighbours import NeighbourLink, RosterView
from companion.link.swarm.wire import OperatorCommand
from companion.link.swarm.zenoh_config import loopback_config
from companion.link.swarm.zenoh_link import RosterWatcher, ZenohNeighbourLink, send_command
from tests.contracts import neighbour_link_contract as contract
from tests.workers import free_tcp_base

#: Loopback ports per rig: drones 0..SPAN-1 listen on ``base + id``.
SPAN = 8


class ZenohRig:
    """:class:`~tests.contracts.neighbour_link_contract.LinkRig` on Zenoh peers on loopback."""

    def __init__(self) -> None:
        self.swarm = f"t{uuid.uuid4().hex[:12]}"
        self.base = free_tcp_base(SPAN)
        self.tool = loopback_config(None, self.base, span=SPAN)
        self.opened: list[RosterView] = []
        self._rogue: Any = None

    def link(self, agent_id: int) -> NeighbourLink:
        link = ZenohNeighbourLink(loopback_config(agent_id, self.base, span=SPAN), self.swarm,
                                  agent_id)
        self.opened.append(link)
        return link

    def watcher(self) -> RosterView:
        watcher = RosterWatcher(self.tool, self.swarm)
        self.opened.append(watcher)
        return watcher

    def send_command(self, command: OperatorCommand) -> None:
        assert send_command(self.tool, self.swarm, command)

    def inject(self, key: str, payload: bytes) -> None:
        if self._rogue is None:
            self._rogue = zenoh.open(zenoh.Config.from_json5(self.tool))
        self._rogue.put(key, payload)

    def wait_until(self, pred: Callable[[], bool], timeout_s: float = 3.0) -> None:
        end = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > end:
                pytest.fail(f"condition not met within {timeout_s} s")
            time.sleep(0.02)

    def settle(self) -> None:
        time.sleep(0.2)

    def close(self) -> None:
        if self._rogue is not None:
            self._rogue.close()
        for x in self.opened:
            x.close()


@contextmanager
def zenoh_rig() -> Iterator[ZenohRig]:
    rig = ZenohRig()
    try:
        yield rig
    finally:
        rig.close()


@pytest.mark.parametrize("check", contract.CHECKS, ids=list(contract.ids(contract.CHECKS)))
def test_the_zenoh_link_meets_the_contract(check: Callable[[contract.LinkRig], None]) -> None:
    contract.run(check, zenoh_rig)
