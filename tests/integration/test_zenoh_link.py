"""The Zenoh neighbour link's own behaviour on 127.0.0.1: agent processes that mesh without their
seeds, and its config. What every neighbour link does, this one included, is the contract:
``tests/integration/test_neighbour_link_contract_zenoh.py``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from companion.errors import LinkError
from companion.link.swarm.zenoh_config import loopback_config
from companion.link.swarm.zenoh_link import RosterWatcher, ZenohNeighbourLink
from tests.workers import free_tcp_base

SPAN = 8
REPO = Path(__file__).resolve().parents[2]


def free_port_base(span: int = SPAN) -> int:
    return free_tcp_base(span)


def wait_until(pred: Callable[[], bool], timeout_s: float = 3.0, step_s: float = 0.005) -> float:
    """Seconds until ``pred()`` held; fails the test after ``timeout_s``."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            pytest.fail(f"condition not met within {timeout_s} s")
        time.sleep(step_s)
    return time.monotonic() - t0


@pytest.fixture
def swarm() -> str:
    return f"t{uuid.uuid4().hex[:12]}"


@pytest.fixture
def base() -> int:
    return free_port_base()


AGENT = textwrap.dedent(
    """
    import json, os, signal, sys, time
    from companion.link.swarm.zenoh_config import loopback_config
    from companion.link.swarm.zenoh_link import ZenohNeighbourLink
    from companion.link.swarm.wire import AgentState
    base, swarm, i, span = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    out = sys.argv[5]
    def stop(*_):
        raise SystemExit(0)
    signal.signal(signal.SIGTERM, stop)
    link = ZenohNeighbourLink(loopback_config(i, base, span=span), swarm, i)
    try:
        last = None
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            live = sorted(link.live_ids())
            if live != last:
                with open(out + ".tmp", "w") as f:
                    json.dump(live, f)
                os.replace(out + ".tmp", out)
                last = live
            link.publish_roster(AgentState(agent_id=i, seq=0, time_s=time.time(), phase_rad=0.0,
                                           phase_rate_rad_s=0.0, flight_state=0,
                                           n_live=len(live)))
            time.sleep(0.05)
    finally:
        link.close()
    """
)


@contextmanager
def agents() -> Iterator[dict[int, subprocess.Popen[bytes]]]:
    """Agent processes by id; on exit each is thawed, terminated, and killed if it lingers."""
    procs: dict[int, subprocess.Popen[bytes]] = {}
    try:
        yield procs
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def spawn(
    procs: dict[int, subprocess.Popen[bytes]], base: int, swarm: str, tmp: Path, i: int
) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    argv = [
        sys.executable,
        "-c",
        AGENT,
        str(base),
        swarm,
        str(i),
        str(SPAN),
        str(tmp / f"{i}.json"),
    ]
    procs[i] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL)


def seen_by(tmp: Path, i: int) -> set[int]:
    try:
        return set(json.loads((tmp / f"{i}.json").read_text()))
    except (OSError, ValueError):
        return set()


def test_processes_without_their_seeds_find_each_other(
    base: int, swarm: str, tmp_path: Path
) -> None:
    """Ids 0-2 are not running: 3, 4 and 6 still mesh; a late 1 joins; a frozen 4 goes."""
    with agents() as procs:
        for i in (3, 4, 6):
            spawn(procs, base, swarm, tmp_path, i)
        wait_until(lambda: all(seen_by(tmp_path, i) == {3, 4, 6} for i in (3, 4, 6)), 10.0, 0.02)
        spawn(procs, base, swarm, tmp_path, 1)
        wait_until(
            lambda: all(seen_by(tmp_path, i) == {1, 3, 4, 6} for i in (1, 3, 4, 6)), 10.0, 0.02
        )
        with RosterWatcher(loopback_config(None, base, span=SPAN), swarm) as watcher:
            wait_until(lambda: set(watcher.roster()) == {1, 3, 4, 6})
            os.kill(procs[4].pid, signal.SIGSTOP)  # frozen: only the 500 ms lease can tell
            dt = wait_until(lambda: 4 not in watcher.live_ids(), timeout_s=2.0)
            assert dt < 1.5
            wait_until(lambda: seen_by(tmp_path, 3) == {1, 3, 6}, timeout_s=2.0)
            procs[6].kill()  # killed: sockets close at once
            wait_until(lambda: 6 not in watcher.live_ids(), timeout_s=1.0)


def test_loopback_config_shape() -> None:
    c = json.loads(loopback_config(3, 7000, span=4))
    assert c["listen"]["endpoints"] == ["tcp/127.0.0.1:7003"]
    assert c["connect"]["endpoints"] == [f"tcp/127.0.0.1:{7000 + i}" for i in range(3)]
    assert c["scouting"]["multicast"]["enabled"] is False
    assert c["transport"]["link"]["tx"]["lease"] == 500
    tool = json.loads(loopback_config(None, 7000, span=4))
    assert tool["listen"]["endpoints"] == [] and len(tool["connect"]["endpoints"]) == 4
    assert len(json.loads(loopback_config(9, 7000, span=4))["connect"]["endpoints"]) == 4
    with pytest.raises(ValueError):
        loopback_config(1, 65535)


def test_bad_config_is_a_link_error(swarm: str) -> None:
    with pytest.raises(LinkError):
        ZenohNeighbourLink('{"mode": "nonsense"}', swarm, 0)
