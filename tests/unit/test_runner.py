"""A command's coroutine run so that a MAVSDK call nobody answers cannot keep the process
alive: the executor's threads are daemons and nobody waits for them at the end."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from companion.shell.runner import DaemonExecutor, run_bounded

STUCK = """
import asyncio, threading
from companion.shell.runner import run_bounded

async def preflight():
    loop = asyncio.get_running_loop()
    stuck = loop.run_in_executor(None, threading.Event().wait)  # a call never answered
    try:
        await asyncio.wait_for(stuck, 0.2)
    except asyncio.TimeoutError:
        pass
    print("checklist printed", flush=True)
    return 1

raise SystemExit({runner}(preflight()))
"""


def run_script(runner: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", STUCK.format(runner=runner)],
                          capture_output=True, text=True, timeout=timeout_s)


def test_a_stuck_call_does_not_keep_the_process_alive():
    start = time.monotonic()
    done = run_script("run_bounded", 30.0)
    assert done.returncode == 1, done
    assert done.stdout == "checklist printed\n"
    assert time.monotonic() - start < 15.0


def test_asyncio_run_would_hang_on_the_same_call():
    with pytest.raises(subprocess.TimeoutExpired) as hung:
        run_script("asyncio.run", 4.0)
    assert b"checklist printed" in (hung.value.stdout or b"")


def test_results_and_errors_come_back_as_from_a_thread_pool():
    import asyncio

    async def main() -> int:
        loop = asyncio.get_running_loop()
        assert await loop.run_in_executor(None, sum, [1, 2, 3]) == 6
        with pytest.raises(ZeroDivisionError):
            await loop.run_in_executor(None, divmod, 1, 0)
        return 7

    assert run_bounded(main()) == 7
    pool = DaemonExecutor()
    assert pool.submit(pow, 2, 10).result(timeout=5) == 1024
    pool.shutdown(wait=True)  # returns at once


def test_the_tasks_left_are_cancelled_as_asyncio_run_does():
    import asyncio

    cancelled = []

    async def forever() -> None:
        try:
            await asyncio.sleep(3600)
        except asyncio.CancelledError:
            cancelled.append(True)
            raise

    async def main() -> str:
        asyncio.get_running_loop().create_task(forever())
        await asyncio.sleep(0)
        return "done"

    assert run_bounded(main()) == "done"
    assert cancelled == [True]
