"""The neighbour link over real Zenoh sessions on 127.0.0.1 (in-process and subprocesses)."""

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
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh

from companion.errors import LinkError
from companion.law.ring import ring_neighbours
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_state
from companion.link.swarm.zenoh_config import loopback_config
from companion.link.swarm.zenoh_link import (
    RosterWatcher,
    ZenohNeighbourLink,
    next_counter,
    send_command,
)
from swarm_sitl.process import free_tcp_base

pytestmark = pytest.mark.integration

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


@contextmanager
def open_links(base: int, swarm: str, ids: list[int]) -> Iterator[list[ZenohNeighbourLink]]:
    with ExitStack() as stack:
        links = []
        for i in ids:
            link = ZenohNeighbourLink(loopback_config(i, base, span=SPAN), swarm, i)
            stack.callback(link.close)
            links.append(link)
        yield links


def state(i: int, seq: int = 0, phase: float = 0.0, n: int = 1) -> AgentState:
    return AgentState(agent_id=i, seq=seq, time_s=time.time(), phase_rad=phase,
                      phase_rate_rad_s=0.5, flight_state=1, n_live=n)


def test_peers_find_each_other_and_the_roster_shows_everyone(base: int, swarm: str) -> None:
    with open_links(base, swarm, [0, 1, 2, 3]) as links:
        wait_until(lambda: all(link.live_ids() == {0, 1, 2, 3} for link in links))
        watcher = RosterWatcher(loopback_config(None, base, span=SPAN), swarm)
        try:
            wait_until(lambda: watcher.live_ids() == {0, 1, 2, 3})

            def all_rostered() -> bool:
                for link in links:
                    link.publish_roster(replace(state(link.agent_id, phase=link.agent_id, n=4),
                                                instance=link.instance))  # its own, not a twin
                return all(set(x.roster()) == {0, 1, 2, 3} for x in [*links, watcher])

            wait_until(all_rostered, step_s=0.05)
            assert watcher.roster()[2].phase_rad == 2.0
        finally:
            watcher.close()


def test_each_receives_only_its_neighbours_full_rate_streams(base: int, swarm: str) -> None:
    ids = [0, 1, 2, 3, 4]
    phases = {i: 1.2 * i for i in ids}
    with open_links(base, swarm, ids) as links:
        wait_until(lambda: all(len(link.live_ids()) == 5 for link in links))
        expected = {}
        for link in links:
            lead, lag = ring_neighbours(link.agent_id, phases[link.agent_id], phases)
            link.set_neighbours(lead, lag)
            expected[link.agent_id] = {lead, lag}
        time.sleep(0.2)  # subscriptions propagate
        for seq in range(20):
            for link in links:
                link.publish_state(state(link.agent_id, seq, phases[link.agent_id], 5))
            time.sleep(0.005)
        for link in links:
            wait_until(lambda link=link: sum(link.counters().state_from.values()) >= 40)
        time.sleep(0.1)
        for link in links:
            got = link.counters().state_from
            assert set(got) == expected[link.agent_id]  # nobody else's stream arrived
            assert all(n == 20 for n in got.values())
            for j in expected[link.agent_id]:
                r = link.latest(j)
                assert r is not None and r.state.seq == 19


def test_set_neighbours_relinks(base: int, swarm: str) -> None:
    with open_links(base, swarm, [0, 1, 2, 3, 4]) as links:
        me = links[0]
        wait_until(lambda: len(me.live_ids()) == 5)
        me.set_neighbours(1, 2)

        def publish_all(seq: int) -> None:
            for link in links[1:]:
                link.publish_state(state(link.agent_id, seq))

        wait_until(lambda: (publish_all(0), me.latest(1) and me.latest(2))[1] is not None)
        me.set_neighbours(3, 4)
        assert me.neighbours() == {3, 4}
        assert me.latest(1) is None
        before = me.counters().state_from
        wait_until(lambda: (publish_all(1), me.latest(3) and me.latest(4))[1] is not None)
        for seq in range(2, 12):
            publish_all(seq)
        time.sleep(0.1)
        after = me.counters().state_from
        assert after.get(1) == before.get(1) and after.get(2) == before.get(2)
        assert after[3] >= 10 and after[4] >= 10


def test_closed_session_disappears_from_live_ids_and_roster(base: int, swarm: str) -> None:
    with open_links(base, swarm, [0, 1, 2]) as links:
        wait_until(lambda: all(len(link.live_ids()) == 3 for link in links))
        links[2].publish_roster(state(2))
        wait_until(lambda: 2 in links[0].roster())
        links[2].close()
        dt = wait_until(lambda: links[0].live_ids() == {0, 1}, timeout_s=1.0)
        assert 2 not in links[0].roster()
        assert dt < 1.0
        with pytest.raises(LinkError):
            links[2].publish_state(state(2))


def test_malformed_payload_is_rejected_and_counted(base: int, swarm: str) -> None:
    keys = SwarmKeys(swarm)
    with open_links(base, swarm, [0, 1]) as (me, other):
        me.set_neighbours(1, 1)
        wait_until(lambda: len(me.live_ids()) == 2)
        rogue = zenoh.open(zenoh.Config.from_json5(loopback_config(None, base, span=SPAN)))
        try:

            def rejected() -> bool:
                rogue.put(keys.state(1), b"\x53\x01 not a state")
                rogue.put(keys.roster(1), encode_state(state(0)))  # id contradicts key
                rogue.put(keys.cmd(None), b"")
                c = me.counters()
                return c.state_rejected > 0 and c.roster_rejected > 0 and c.cmd_rejected > 0

            wait_until(rejected, step_s=0.05)
        finally:
            rogue.close()
        assert me.latest(1) is None and me.poll_commands() == []
        wait_until(lambda: (other.publish_state(state(1)), me.latest(1))[1] is not None)


def test_operator_commands_to_one_and_to_all(base: int, swarm: str) -> None:
    tool = loopback_config(None, base, span=SPAN)
    with open_links(base, swarm, [0, 1, 2]) as links:
        wait_until(lambda: all(len(link.live_ids()) == 3 for link in links))
        land1 = OperatorCommand("land", 1, next_counter(), time.time())
        assert send_command(tool, swarm, land1)
        hold = OperatorCommand("hold", None, next_counter(), time.time())
        assert send_command(tool, swarm, hold)
        wait_until(lambda: links[2].counters().cmd_received > 0)
        time.sleep(0.1)
        assert links[1].poll_commands() == [land1, hold]  # repeats merged by counter
        assert links[0].poll_commands() == [hold]
        assert links[2].poll_commands() == [hold]
        assert links[1].counters().cmd_duplicate >= 2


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
