"""The router profile's access control, with ``companion router`` and real Zenoh clients.

Behind a router every message a client receives carries the router's certificate, so the
per-drone rules must hold on the router's ingress (``security_blocks(router=True)``). This runs
the real ``companion router`` (a subprocess, stopped by its PID) on a copy of
``configs/field-router.toml`` whose clients dial 127.0.0.1, drones 1 and 3 as clients
(``ZenohNeighbourLink``), the operator's tool, and an impostor: a client of the router that
holds drone 2's real certificate (keys from ``companion keys``) and obeys no rules of its own.
Loopback is enough here, no namespaces needed; ``test_netns.py`` flies the same profile with
each computer in its own network namespace.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh

from companion.config.load import load_config
from companion.config.schema import SwarmConfig
from companion.ground.router_node import READY_PREFIX
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.session import zenoh_json5
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_command, encode_state
from companion.link.swarm.zenoh_link import ZenohNeighbourLink, next_counter, send_command
from tests.netns import REPO, profile_copy
from tests.workers import free_tcp_base


def until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while not pred() and time.monotonic() < end:
        time.sleep(0.02)
    return pred()


def companion(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True,
                          text=True, timeout=60)


@pytest.fixture(scope="module")
def router_swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, int]]:
    """``(config, port)`` of a running ``companion router`` on 127.0.0.1."""
    tmp = tmp_path_factory.mktemp("router")
    made = companion("keys", "--out", str(tmp / "keys"), "--drones", "3", "--routers", "router")
    assert made.returncode == 0, made.stderr
    port = free_tcp_base(1)
    cfg = profile_copy("field-router", tmp, swarm=f"r{uuid.uuid4().hex[:8]}", drones=(1, 2, 3),
                       keys=tmp / "keys", replace={"tls/192.168.1.10:7447": f"tls/127.0.0.1:{port}",
                                                   "tls/0.0.0.0:7447": f"tls/127.0.0.1:{port}"})
    proc = subprocess.Popen([sys.executable, "-m", "companion", "router", "--config", str(cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert ready.startswith(READY_PREFIX) and "security=mtls" in ready, ready
        yield cfg, port
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "router: stopped" in out, out


def client_json5(cfg_path: Path, drone_id: int | None) -> str:
    return zenoh_json5(load_config(cfg_path, drone_id), drone_id)


def impostor(cfg: SwarmConfig, cfg_json5: str) -> zenoh.Session:
    """A client of the router presenting drone 2's certificate, with no access control."""
    zc = zenoh.Config.from_json5(cfg_json5)
    keys = Path(cfg.security.keys_dir).resolve()
    for end in ("listen", "connect"):
        zc.insert_json5(f"transport/link/tls/{end}_private_key", f'"{keys / "drone-2.key"}"')
        zc.insert_json5(f"transport/link/tls/{end}_certificate", f'"{keys / "drone-2.pem"}"')
    zc.insert_json5("access_control/enabled", "false")
    return zenoh.open(zc)


@contextmanager
def clients(cfg_path: Path) -> Iterator[dict[int, ZenohNeighbourLink]]:
    cfg = load_config(cfg_path)
    with ExitStack() as stack:
        links = {i: ZenohNeighbourLink(client_json5(cfg_path, i), cfg.swarm.name, i)
                 for i in (1, 3)}
        for link in links.values():
            stack.callback(link.close)
        assert until(lambda: all(lk.live_ids() == {1, 3} for lk in links.values()))
        yield links


def forge(s: zenoh.Session, keys: SwarmKeys) -> list[zenoh.LivelinessToken]:
    """Drone 3's state and roster entry, ``land`` commands; the tokens of drones 3 and 9."""
    fake = AgentState(agent_id=3, seq=1000, time_s=time.time(), phase_rad=0.0, phase_rate_rad_s=0.2,
                      flight_state=6, n_live=3, pos_error_m=0.0, pos_ned_m=(0.0, 0.0, -5.0))
    tokens = [s.liveliness().declare_token(keys.alive(i)) for i in (3, 9)]
    for _ in range(20):
        for key in (keys.state(3), keys.roster(3)):
            s.put(key, encode_state(fake))
        for target in (None, 1):
            s.put(keys.cmd(target), encode_command(OperatorCommand(
                "land", target, next_counter(), time.time(), 7)))
        time.sleep(0.02)
    return tokens


def test_behind_the_router_a_drone_certificate_cannot_speak_for_another_or_command(
        router_swarm):
    cfg_path, _port = router_swarm
    cfg = load_config(cfg_path)
    keys = SwarmKeys(cfg.swarm.name)
    with clients(cfg_path) as links:
        d1, d3 = links[1], links[3]
        d1.set_neighbours(3, None)

        def heard_3() -> bool:
            d3.publish_state(AgentState(agent_id=3, seq=7, time_s=time.time(), phase_rad=0.5,
                                        phase_rate_rad_s=0.2, flight_state=6, n_live=2))
            return d1.latest(3) is not None
        assert until(heard_3)  # drone 3's own state does get through the router
        hold = OperatorCommand("hold", None, next_counter(), time.time(), 7)
        assert send_command(client_json5(cfg_path, None), cfg.swarm.name, hold)
        assert until(lambda: d1.counters().cmd_received >= 1)  # and so does the operator
        assert [c.command for c in d1.poll_commands()] == ["hold"]

        s = impostor(cfg, client_json5(cfg_path, 2))
        try:
            tokens = [*forge(s, keys), s.liveliness().declare_token(keys.alive(2))]
            assert until(lambda: 2 in d1.live_ids())  # its own token does get through
            time.sleep(0.2)
            assert d1.live_ids() == {1, 2, 3}  # no alive/9; alive/3 is drone 3's own
            for token in tokens:
                token.undeclare()
        finally:
            s.close()
        assert until(lambda: d1.live_ids() == {1, 3})
        time.sleep(0.3)
        assert d1.live_ids() == {1, 3}
        assert d1.poll_commands() == []
        latest = d1.latest(3)
        assert latest is not None and latest.state.seq == 7
        assert 3 not in d1.roster()


def test_the_router_needs_its_own_zenoh_file_and_certificate(tmp_path):
    mesh = companion("router", "--config", str(REPO / "configs" / "field-mesh.toml"))
    assert mesh.returncode == 2 and "zenoh.router_config_file" in mesh.stderr, mesh.stderr
    (tmp_path / "keys").mkdir()
    cfg = profile_copy("field-router", tmp_path, swarm="r", drones=(1,), keys=tmp_path / "keys",
                       replace={})
    nokeys = companion("router", "--config", str(cfg))
    assert nokeys.returncode == 2 and "security.keys_dir" in nokeys.stderr, nokeys.stderr
    assert "router.pem" in nokeys.stderr, nokeys.stderr
