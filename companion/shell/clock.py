"""The shell's clock, injected: real time in flight, simulated time in the shell's unit tests.

:class:`SystemClock` is ``time.monotonic`` / ``time.time`` / ``asyncio.sleep``;
:class:`companion.testing.manual_clock.ManualClock` is the same three on a simulated timeline (as
trio's ``MockClock``). Every wait in :mod:`companion.shell.app` goes through one of them, and
:func:`wait_for` puts a deadline on an awaitable with the clock's own ``sleep``, so the
shell's timeouts (connect, final land, the last actions) run on simulated time in tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable
from typing import Protocol, TypeVar

T = TypeVar("T")


class Clock(Protocol):
    def monotonic(self) -> float:
        """Seconds on a clock that never steps (intervals, deadlines)."""
        ...

    def unix(self) -> float:
        """Wall-clock seconds since 1970 (what goes on the wire and in the flight log)."""
        ...

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        """Wait ``seconds``; or less, if ``wake`` (a future of the running loop) is done
        first."""
        ...


def settle(fut: asyncio.Future[None]) -> None:
    """Set ``fut`` done (a wake-up), unless it is already."""
    if not fut.done():
        fut.set_result(None)


class SystemClock:
    """The real clocks."""

    def monotonic(self) -> float:
        return time.monotonic()

    def unix(self) -> float:
        return time.time()

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        if wake is None:
            await asyncio.sleep(seconds)
            return
        timer = asyncio.get_running_loop().call_later(max(seconds, 0.0), settle, wake)
        try:
            await wake
        finally:
            timer.cancel()


async def wait_for(clock: Clock, aw: Awaitable[T], timeout_s: float) -> T:
    """``await aw``, or cancel it and raise ``TimeoutError`` after ``timeout_s`` on ``clock``."""
    task = asyncio.ensure_future(aw)
    timer = asyncio.ensure_future(clock.sleep(timeout_s))
    try:
        await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        timer.cancel()
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    if task.cancelled():
        raise TimeoutError(f"no answer within {timeout_s:g} s")
    return task.result()
