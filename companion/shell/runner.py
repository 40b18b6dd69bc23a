"""Running a command's coroutine so that a stuck MAVSDK call cannot keep the process alive.

MAVSDK's asyncio binding runs its blocking calls (a parameter read, a connection) in the event
loop's default executor. A call the autopilot never answers leaves its worker thread blocked,
and ``asyncio.run`` waits for every such thread before it returns, as the interpreter does at
exit: the command would print its result and never end. :func:`run_bounded` gives the loop an
executor of daemon threads and does not wait for them once the coroutine is done; the calls
themselves are bounded where they are made (``COMMAND_TIMEOUT_S``, the checklist's timeouts).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class DaemonExecutor(concurrent.futures.ThreadPoolExecutor):
    """Each call on a daemon thread of its own; ``shutdown`` waits for none of them. (A
    ``ThreadPoolExecutor`` by type only: the event loop takes no other as its default.)"""

    def submit(self, fn: Callable[..., T], /, *args: Any,
               **kwargs: Any) -> concurrent.futures.Future[T]:
        future: concurrent.futures.Future[T] = concurrent.futures.Future()

        def work() -> None:
            if not future.set_running_or_notify_cancel():
                return
            try:
                future.set_result(fn(*args, **kwargs))
            except BaseException as exc:  # the caller's to see, as with a thread pool
                future.set_exception(exc)

        threading.Thread(target=work, name="mavsdk-call", daemon=True).start()
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Nothing to wait for: a thread still running is a call nobody answered."""


def run_bounded(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)``, but with :class:`DaemonExecutor` as the default executor and no
    wait for its threads at the end; the remaining tasks are cancelled as ``asyncio.run``
    does."""
    loop = asyncio.new_event_loop()
    loop.set_default_executor(DaemonExecutor())
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for task in tasks:
                task.cancel()
            if tasks:
                loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()
