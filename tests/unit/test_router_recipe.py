"""The loopback recipe's router variant (``zenoh.topology = "router"``): every drone and tool a
client of the routers on ``port_base + k``, each router linked to the lower ones, and the
``mtls`` profile's certificates and access control on all of them. Configs only: the flights
are in ``tests/integration/test_router_swarm.py``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.commands.demo import secure_demo_config
from companion.config.load import load_config
from companion.errors import ConfigError
from companion.link.swarm.certs import write_swarm_keys
from companion.link.swarm.session import loopback_routers, router_json5, zenoh_json5
from companion.link.swarm.zenoh_config import (
    loopback_client_config,
    loopback_router_config,
)


def endpoints(json5: str, path: str) -> list[str]:
    import zenoh

    return json.loads(zenoh.Config.from_json5(json5).get_json(path))


def test_drones_are_clients_of_their_own_router_first_and_the_others_after():
    for i, first in ((1, 1), (2, 0), (3, 1)):
        cfg = json.loads(loopback_client_config(i, 7000, routers=2))
        assert cfg["mode"] == "client" and cfg["listen"]["endpoints"] == []
        assert cfg["connect"]["endpoints"] == [f"tcp/127.0.0.1:{7000 + first}",
                                               f"tcp/127.0.0.1:{7000 + 1 - first}"]
        assert cfg["connect"]["timeout_ms"] == 30_000
    tool = json.loads(loopback_client_config(None, 7000))
    assert tool["connect"]["endpoints"] == ["tcp/127.0.0.1:7000"]
    assert tool["connect"]["timeout_ms"] == 5_000
    assert not tool["scouting"]["gossip"]["enabled"]


def test_router_k_listens_on_port_base_plus_k_and_links_to_every_lower_router():
    for k in range(3):
        cfg = json.loads(loopback_router_config(k, 7000, routers=3, lease_ms=700))
        assert cfg["mode"] == "router"
        assert cfg["listen"]["endpoints"] == [f"tcp/127.0.0.1:{7000 + k}"]
        assert cfg["connect"]["endpoints"] == [f"tcp/127.0.0.1:{7000 + j}" for j in range(k)]
        assert cfg["transport"]["link"]["tx"]["lease"] == 700
    with pytest.raises(ValueError, match="router index"):
        loopback_router_config(2, 7000, routers=2)
    with pytest.raises(ValueError, match="not all in"):
        loopback_router_config(0, 65535, routers=2)


def swarm(tmp_path: Path, zenoh: str, security: str = "") -> Path:
    path = tmp_path / "swarm.toml"
    path.write_text(f'[swarm]\nname = "t"\ndrones = [1, 2, 3]\n[zenoh]\nport_base = 7100\n'
                    f"{zenoh}\n[security]\n{security}\n", encoding="utf-8")
    return path


def test_the_topology_picks_the_recipe_and_companion_router_serves_it(tmp_path):
    mesh = load_config(swarm(tmp_path, ""))
    assert loopback_routers(mesh) == 0
    assert json.loads(zenoh_json5(mesh, 1))["mode"] == "peer"
    with pytest.raises(ConfigError, match=r"zenoh\.router_config_file.*topology"):
        router_json5(mesh)
    cfg = load_config(swarm(tmp_path, 'topology = "router"\nrouters = 2'))
    assert loopback_routers(cfg) == 2
    assert json.loads(zenoh_json5(cfg, 1))["connect"]["endpoints"][0] == "tcp/127.0.0.1:7101"
    assert endpoints(router_json5(cfg, index=1), "listen/endpoints") == ["tcp/127.0.0.1:7101"]
    linked = router_json5(cfg, index=1, connect=["tcp/10.0.0.2:7447"])
    assert endpoints(linked, "connect/endpoints") == ["tcp/127.0.0.1:7100", "tcp/10.0.0.2:7447"]
    assert endpoints(router_json5(cfg, ["tcp/0.0.0.0:9000"]), "listen/endpoints") == [
        "tcp/0.0.0.0:9000"]
    with pytest.raises(ConfigError, match=r"--index: must be in 0\.\.1"):
        router_json5(cfg, index=2)
    # the user's Zenoh files: no loopback routers to start
    assert loopback_routers(load_config(swarm(tmp_path, 'topology = "router"\n'
                                                        'config_file = "c.json5"'))) == 0


def test_mtls_routers_enforce_the_rules_and_take_from_each_other(tmp_path):
    write_swarm_keys(tmp_path / "keys", "t", [1, 2, 3], ["operator"], ["router"])
    cfg = load_config(swarm(tmp_path, 'topology = "router"\nrouters = 2',
                            'profile = "mtls"\nrouter = "router"'))
    router = json.loads(router_json5(cfg, index=1))
    assert router["connect"]["endpoints"] == ["tls/127.0.0.1:7100"]
    assert router["transport"]["link"]["tls"]["listen_certificate"].endswith("router.pem")
    acl = router["access_control"]
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["router"] == ["router"] and subjects["d2"] == ["drone-2"]
    policies = {p["id"]: p for p in acl["policies"]}
    assert policies["p_router"]["subjects"] == ["router"]  # what the other router forwards
    assert policies["p_forward"]["subjects"] == ["drones", "operators", "router"]
    assert policies["p2"]["subjects"] == ["d2"]  # drone 2's keys from drone-2 alone
    with pytest.raises(ConfigError, match=r"--listen: .* tls/ endpoints only, got tcp/"):
        router_json5(cfg, ["tcp/0.0.0.0:7447"])
    drone = json.loads(zenoh_json5(cfg, 2))
    assert drone["mode"] == "client" and drone["connect"]["endpoints"][0] == "tls/127.0.0.1:7100"
    drone_subjects = {s["id"]: s["cert_common_names"] for s in drone["access_control"]["subjects"]}
    assert drone_subjects["router"] == ["router"]


def test_the_secure_demo_makes_the_routers_certificate_too(tmp_path):
    base = swarm(tmp_path, 'topology = "router"')
    cfg = load_config(secure_demo_config(base, 3, tmp_path / "run"))
    assert cfg.security.profile == "mtls" and cfg.security.router == "router"
    assert (tmp_path / "run" / "keys" / "router.pem").is_file()
    assert json.loads(router_json5(cfg))["mode"] == "router"
