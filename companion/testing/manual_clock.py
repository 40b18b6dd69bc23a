"""A simulated clock for the asyncio shell (what trio's ``MockClock`` with autojump is).

:meth:`ManualClock.run` drives a coroutine on the running event loop: it lets every runnable
task run, then jumps simulated time to the earliest pending :meth:`ManualClock.sleep` and wakes
it, calling the ``on_advance`` hooks (e.g. a fake autopilot's physics step) with each jump. A
minute of flight takes well under a second, deterministically. Real waits on anything else
(queues, events) work as usual; if everything waits and nothing sleeps, that is a deadlock and
:meth:`run` raises.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
from collections.abc import Awaitable, Callable
from typing import TypeVar

from companion.shell.clock import settle

T = TypeVar("T")
#: Loop iterations given to runnable tasks before time moves on.
SETTLE_ITERATIONS = 20


class ManualClock:
    """Monotonic time ``now_s``; ``unix()`` is ``now_s + unix_offset_s``."""

    def __init__(self, start_s: float = 1000.0, unix_offset_s: float = 1.7e9) -> None:
        self.now_s = start_s
        self.unix_offset_s = unix_offset_s
        self.on_advance: list[Callable[[float], None]] = []
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()

    def monotonic(self) -> float:
        return self.now_s

    def unix(self) -> float:
        return self.now_s + self.unix_offset_s

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self.now_s + max(seconds, 0.0), next(self._seq), fut))
        if wake is not None:
            wake.add_done_callback(lambda _w: settle(fut))
        await fut

    def advance(self, dt_s: float) -> None:
        """Move time by ``dt_s`` at once (hooks run once), waking whoever is due."""
        self.now_s += dt_s
        for hook in self.on_advance:
            hook(dt_s)
        while self._sleepers and self._sleepers[0][0] <= self.now_s:
            fut = heapq.heappop(self._sleepers)[2]
            if not fut.done():
                fut.set_result(None)

    async def run(self, main: Awaitable[T], limit_s: float = 600.0) -> T:
        """Run ``main`` to completion on simulated time; raise after ``limit_s`` of it."""
        task = asyncio.ensure_future(main)
        end = self.now_s + limit_s
        try:
            while not task.done():
                for _ in range(SETTLE_ITERATIONS):
                    await asyncio.sleep(0)
                    if task.done():
                        return task.result()
                while self._sleepers and self._sleepers[0][2].done():  # cancelled sleeps
                    heapq.heappop(self._sleepers)
                if not self._sleepers:
                    raise RuntimeError("deadlock: every task waits and none sleeps")
                due = self._sleepers[0][0]
                if due > end:
                    raise TimeoutError(f"still running after {limit_s:g} s of simulated time")
                self.advance(max(due - self.now_s, 0.0))
            return task.result()
        finally:
            if not task.done():
                task.cancel()
