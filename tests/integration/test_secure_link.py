"""The secure profile's link, with real Zenoh sessions on loopback and an attacker beside it.

Keys come from ``companion keys`` (the real command); drones and the operator use the
project's own mTLS + access-control configs. The attacker is a plain Zenoh session — without a
certificate, with one from another CA, or holding drone 2's real certificate — that publishes
whatever it likes on the swarm's keys.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh

from companion.link.swarm.certs import write_swarm_keys
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_command, encode_state
from companion.link.swarm.zenoh_config import Secure, loopback_config
from companion.link.swarm.zenoh_link import ZenohNeighbourLink, next_counter, send_command
from tests.workers import free_tcp_base

SPAN = 4
IDS = (1, 2, 3)


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("keys")
    write_swarm_keys(out, "test", IDS, ["operator"])
    write_swarm_keys(out / "rogue", "test", IDS, ["operator"])  # same names, another CA
    return out


def secure(keys: Path, swarm: str, cn: str) -> Secure:
    return Secure(str(keys), cn, swarm, IDS, ("operator",))


@contextmanager
def drones(keys: Path, base: int, swarm: str, ids: tuple[int, ...] = (1, 3)
           ) -> Iterator[dict[int, ZenohNeighbourLink]]:
    with ExitStack() as stack:
        links = {}
        for i in ids:
            cfg = loopback_config(i, base, span=SPAN, secure=secure(keys, swarm, f"drone-{i}"))
            links[i] = ZenohNeighbourLink(cfg, swarm, i)
            stack.callback(links[i].close)
        assert wait_until(lambda: all(lk.live_ids() == set(ids) for lk in links.values()))
        yield links


@contextmanager
def attacker(json5: str) -> Iterator[zenoh.Session]:
    s = zenoh.open(zenoh.Config.from_json5(json5))
    try:
        yield s
    finally:
        s.close()


def plain_tool(base: int) -> str:
    return loopback_config(None, base, span=SPAN)


def with_cert(keys: Path, swarm: str, base: int, cn: str) -> str:
    """A tool session presenting ``cn``'s certificate from ``keys`` but with no ACL of its own."""
    cfg = json.loads(loopback_config(None, base, span=SPAN, secure=secure(keys, swarm, cn)))
    del cfg["access_control"]  # the attacker obeys no rules of ours
    return json.dumps(cfg)


def forge_everything(s: zenoh.Session, keys_: SwarmKeys) -> None:
    forged = AgentState(agent_id=3, seq=1, time_s=time.time(), phase_rad=0.0, phase_rate_rad_s=0.2,
                        flight_state=6, n_live=3, pos_error_m=0.0, pos_ned_m=(0.0, 0.0, -5.0))
    cmd = OperatorCommand("start", None, next_counter(), time.time())
    token = s.liveliness().declare_token(keys_.alive(9))
    try:
        for _ in range(20):
            s.put(keys_.state(3), encode_state(forged))
            s.put(keys_.roster(3), encode_state(forged))
            s.put(keys_.cmd(None), encode_command(cmd))
            s.put(keys_.cmd(1), encode_command(OperatorCommand("land", 1, next_counter(),
                                                               time.time())))
            time.sleep(0.02)
        time.sleep(0.3)
    finally:
        token.undeclare()


def assert_untouched(links: dict[int, ZenohNeighbourLink]) -> None:
    d1 = links[1]
    assert d1.live_ids() == {1, 3}  # no forged alive/9
    assert d1.poll_commands() == []
    assert 3 not in d1.roster() or d1.roster()[3].seq != 1


@pytest.mark.parametrize("who", ["plain", "rogue CA", "no client cert"])
def test_a_peer_without_the_swarms_certificate_reaches_no_one(keys, who):
    base, swarm = free_tcp_base(SPAN + 1), f"s{uuid.uuid4().hex[:8]}"
    if who == "plain":
        json5 = plain_tool(base)
    elif who == "rogue CA":
        json5 = with_cert(keys / "rogue", swarm, base, "operator")
    else:
        cfg = json.loads(with_cert(keys, swarm, base, "operator"))
        tls = cfg["transport"]["link"]["tls"]
        for k in ("connect_private_key", "connect_certificate"):
            del tls[k]
        json5 = json.dumps(cfg)
    with drones(keys, base, swarm) as links:
        links[1].set_neighbours(3, None)
        with attacker(json5) as s:
            forge_everything(s, SwarmKeys(swarm))
            assert list(s.info.peers_zid()) == []  # no drone let it in
        assert_untouched(links)


def test_a_drone_certificate_cannot_speak_for_another_drone_or_command(keys):
    base, swarm = free_tcp_base(SPAN + 1), f"s{uuid.uuid4().hex[:8]}"
    with drones(keys, base, swarm) as links:
        links[1].set_neighbours(3, None)
        with attacker(with_cert(keys, swarm, base, "drone-2")) as s:
            forge_everything(s, SwarmKeys(swarm))
            # its own keys do get through: it is a member, just not a commander
            s.put(SwarmKeys(swarm).roster(2), encode_state(
                AgentState(agent_id=2, seq=5, time_s=time.time(), phase_rad=0.0,
                           phase_rate_rad_s=0.2, flight_state=2, n_live=1)))
            token = s.liveliness().declare_token(SwarmKeys(swarm).alive(2))
            assert wait_until(lambda: 2 in links[1].live_ids())
            assert len(list(s.info.peers_zid())) == 2
            token.undeclare()
        assert links[1].poll_commands() == []
        assert 3 not in links[1].roster() or links[1].roster()[3].seq != 1


def test_the_operator_commands_and_a_replay_of_its_command_is_refused(keys):
    base, swarm = free_tcp_base(SPAN + 1), f"s{uuid.uuid4().hex[:8]}"
    op = loopback_config(None, base, span=SPAN, secure=secure(keys, swarm, "operator"))
    with drones(keys, base, swarm) as links:
        hold = OperatorCommand("hold", None, next_counter(), time.time(), 7)
        assert send_command(op, swarm, hold)
        assert wait_until(lambda: links[1].counters().cmd_received >= 1)
        assert [c.command for c in links[1].poll_commands()] == ["hold"]
        land = OperatorCommand("land", None, next_counter(), time.time(), 7)
        assert send_command(op, swarm, land)
        assert wait_until(lambda: links[1].counters().cmd_received >= 4)
        links[1].poll_commands()
        assert send_command(op, swarm, hold)  # the captured hold, sent again
        assert wait_until(lambda: links[1].counters().cmd_replayed >= 1)
        assert links[1].poll_commands() == []
