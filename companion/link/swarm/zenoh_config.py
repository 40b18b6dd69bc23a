"""Zenoh session configs the project builds itself (pure: JSON text, no zenoh import).

Loopback discovery (:func:`loopback_config`)
--------------------------------------------
For N peers on one machine (the SITL demo and the tests). Agent ``i`` listens on
``tcp/127.0.0.1:<port_base + i>`` and connects to **every lower id in the span**
(``port_base + 0 .. port_base + min(i, span) - 1``); multicast scouting is off, gossip is on,
``connect/retry`` starts at 100 ms (capped at 500 ms), ``scouting/delay`` is 200 ms and the lease
is ``lease_ms`` (500 ms: a frozen or cut-off drone disappears from the others in ~0.5-1 s).
``transport/unicast/open_timeout`` and ``accept_timeout`` are 1 s instead of 10 s: a *frozen*
process (SIGSTOP, hung) still completes TCP connects in its kernel but never answers the Zenoh
handshake, and with the default a peer redialling it needed ~9 s to ``close()`` (measured).

Why not "connect to the first one or two seeds" (zenoh.md's recipe): if the seed drones are not
running (drones 3, 4 and 5 started alone), nobody would ever meet. With "all lower ids", every
running agent except the lowest one dials the lowest running one, so the running agents always
form one connected graph, whichever ids are up and in whatever order they start; gossip (and the
direct dials) make it a full mesh. An absent id costs one refused loopback connect per 500 ms.
A lower id that starts late is dialled by the higher ones within the 500 ms retry cap.

``agent_id=None`` (tools: status, swarm commands) does not listen at all and dials every port of
the span, so it sees whichever agents are up. Agents with ``id >= span`` dial the whole span and
need at least one agent of the span to be running (or gossip from one that is). Opening a
session never waits more than ``scouting/delay`` (200 ms) for absent endpoints.

Loopback routers (:func:`loopback_client_config`, :func:`loopback_router_config`)
-----------------------------------------------------------------------------------
``zenoh.topology = "router"``: every drone and tool is a Zenoh *client* with one link, to a
router (``companion router``); nobody listens but the routers. Router ``k`` of ``routers``
listens on ``tcp/127.0.0.1:<port_base + k>`` (one router: ``port_base + 0``, the port no drone
of the mesh uses) and connects to every lower router (the mesh's "all lower ids" rule: any
routers that are up form one network). Drone ``i`` lists router ``i mod routers`` first and
the others after it: a client links to the first it reaches, so the drones spread over the
routers, and one whose router dies re-dials down the list (the same router once it is back).
A client opening its session waits ``connect/timeout_ms`` for a router (drones 30 s, as the
field client; tools 5 s), then fails. Lease, retry and handshake timeouts are the mesh's.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.link.swarm.wire import MAX_AGENT_ID

#: Ids (from 0) a loopback swarm may use for discovery unless told otherwise.
DEFAULT_SPAN = 16


def loopback_config(
    agent_id: int | None, port_base: int, span: int = DEFAULT_SPAN, lease_ms: int = 500,
    secure: Secure | None = None,
) -> str:
    """A Zenoh JSON5 config for agent ``agent_id`` (``None`` = a tool) of a loopback swarm.

    See the module docstring for the recipe. ``span`` is how many consecutive ids (from 0) the
    swarm may use for discovery; ports ``port_base .. port_base + span - 1`` are the swarm's.
    With ``secure``, every endpoint is ``tls/`` and the session has :func:`security_blocks`.
    """
    if span < 1:
        raise ValueError(f"span must be >= 1, got {span}")
    if lease_ms < 100:
        raise ValueError(f"lease_ms must be >= 100, got {lease_ms}")
    if agent_id is not None and not 0 <= agent_id <= MAX_AGENT_ID:
        raise ValueError(f"agent_id must be in [0, {MAX_AGENT_ID}], got {agent_id}")
    top = port_base + max(span, 0 if agent_id is None else agent_id + 1) - 1
    if port_base < 1024 or top > 65535:
        raise ValueError(f"ports {port_base}..{top} are not all in 1024..65535")
    proto = "tcp" if secure is None else "tls"
    if agent_id is None:
        listen: list[str] = []
        dial = range(span)
    else:
        listen = [f"{proto}/127.0.0.1:{port_base + agent_id}"]
        dial = range(min(agent_id, span))
    cfg = _base("peer", listen, [f"{proto}/127.0.0.1:{port_base + i}" for i in dial],
                lease_ms, gossip=True)
    return _with_security(cfg, secure, agent_id)


#: How long a loopback client waits for a router when its session opens: a drone, a tool.
ROUTER_WAIT_MS = {"drone": 30_000, "tool": 5_000}


def router_endpoint(k: int, port_base: int, secure: bool = False) -> str:
    """Loopback router ``k``'s listen endpoint (``port_base + k``)."""
    return f"{'tls' if secure else 'tcp'}/127.0.0.1:{port_base + k}"


def loopback_client_config(agent_id: int | None, port_base: int, routers: int = 1,
                           lease_ms: int = 500, secure: Secure | None = None) -> str:
    """Drone ``agent_id``'s (``None``: a tool's) session as a client of the loopback routers."""
    _check_routers(routers, port_base, lease_ms)
    first = 0 if agent_id is None else agent_id % routers
    order = [(first + k) % routers for k in range(routers)]
    cfg = _base(
        "client", [], [router_endpoint(k, port_base, secure is not None) for k in order],
        lease_ms, gossip=False)
    cfg["connect"]["timeout_ms"] = ROUTER_WAIT_MS["tool" if agent_id is None else "drone"]
    return _with_security(cfg, secure, agent_id)


def loopback_router_config(k: int, port_base: int, routers: int = 1, lease_ms: int = 500,
                           secure: Secure | None = None) -> str:
    """Loopback router ``k``'s session (mode ``router``), linked to every lower router."""
    _check_routers(routers, port_base, lease_ms)
    if not 0 <= k < routers:
        raise ValueError(f"router index must be in [0, {routers - 1}], got {k}")
    tls = secure is not None
    cfg = _base("router", [router_endpoint(k, port_base, tls)],
                [router_endpoint(j, port_base, tls) for j in range(k)], lease_ms, gossip=False)
    return _with_security(cfg, secure, None, router=True)


def _check_routers(routers: int, port_base: int, lease_ms: int) -> None:
    if routers < 1:
        raise ValueError(f"routers must be >= 1, got {routers}")
    if lease_ms < 100:
        raise ValueError(f"lease_ms must be >= 100, got {lease_ms}")
    if port_base < 1024 or port_base + routers - 1 > 65535:
        raise ValueError(f"ports {port_base}..{port_base + routers - 1} are not all in "
                         "1024..65535")


def _base(mode: str, listen: list[str], connect: list[str], lease_ms: int, *, gossip: bool
          ) -> dict[str, Any]:
    """The loopback recipe's session: endpoints, retry, scouting, handshakes and lease."""
    return {
        "mode": mode,
        "listen": {"endpoints": listen},
        "connect": {
            "endpoints": connect,
            "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2},
        },
        "scouting": {
            "delay": 200,
            "multicast": {"enabled": False},
            "gossip": {"enabled": gossip},
        },
        "transport": {
            "unicast": {"open_timeout": 1000, "accept_timeout": 1000},
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4}},
        },
    }


def _with_security(cfg: dict[str, Any], secure: Secure | None, agent_id: int | None,
                   router: bool = False) -> str:
    """``cfg`` as JSON, with the ``mtls`` profile's TLS and access control if ``secure``."""
    if secure is not None:
        tls, acl = security_blocks(secure, agent_id, router=router)
        cfg["transport"]["link"].update({"protocols": ["tls"], "tls": tls})
        cfg["access_control"] = acl
    return json.dumps(cfg, indent=2)


@dataclass(frozen=True)
class Secure:
    """What a session needs for the ``mtls`` profile (README "Security").

    ``keys_dir`` holds ``ca.pem`` and ``<cn>.pem``/``<cn>.key``; ``cn`` is this session's
    certificate (``drone-<id>`` or an operator's name); ``drone_ids`` the swarm's drones and
    ``operators`` the certificate names allowed to command them; ``verify_names``: check the
    peer certificate's name against the address dialled (loopback certificates carry
    127.0.0.1; field links dial addresses no certificate names, and rely on the CA and the
    access control by common name instead). ``router_cn``: the certificate of the swarm's Zenoh
    router (``companion router``), whose forwarding this session trusts (see
    :func:`security_blocks`); ``None`` in a peer mesh.
    """

    keys_dir: str
    cn: str
    swarm: str
    drone_ids: tuple[int, ...]
    operators: tuple[str, ...]
    verify_names: bool = True
    router_cn: str | None = None


def security_blocks(sec: Secure, agent_id: int | None, *, router: bool = False
                    ) -> tuple[dict[str, Any], dict[str, Any]]:
    """``transport/link/tls`` and ``access_control`` for drone ``agent_id`` or a tool (None).

    Mutual TLS against the swarm's CA. Access control is enforced on what each session
    *receives* (an attacker's own session obeys no rules of ours), keyed by the remote
    certificate's common name: a put or delete on ``agent/<j>/**`` or ``roster/<j>`` and the
    token ``alive/<j>`` only from ``drone-<j>``; a put on ``cmd/**`` only from an operator. What
    a session may send itself is allowed explicitly (``default_permission`` is deny): a drone
    its own keys and token, an operator's tool commands. Subscriptions flow both ways.

    Behind a router (``sec.router_cn``) a client's one link is to the router, so everything it
    receives carries the router's name: the session then also takes everything on the swarm's
    keys from ``router_cn`` and sends to it what it would send to a drone. ``router=True`` is
    that router (``agent_id`` None, ``sec.cn`` its certificate): the per-drone and operator
    rules above on its ingress — on every link, so a drone's certificate still cannot speak
    for another drone or command — and everything it took forwarded on egress. Linked routers
    (one per ground station) share that certificate: each takes what the others forward, which
    they took under the same rules, and forwards to them.
    """
    p = f"swarm/{sec.swarm}"
    subjects: list[dict[str, Any]] = [
        {"id": "drones", "cert_common_names": [f"drone-{j}" for j in sec.drone_ids]},
        {"id": "operators", "cert_common_names": list(sec.operators)},
    ]
    routers_cn = sec.cn if router else sec.router_cn  # linked routers share one certificate
    via = [] if routers_cn is None else ["router"]  # routers we take from and send through
    rules: list[dict[str, Any]] = [
        _rule("subs", ["ingress", "egress"], ["declare_subscriber",
              "declare_liveliness_subscriber", "liveliness_query"], [f"{p}/**"]),
        _rule("cmd_in", ["ingress"], ["put"], [f"{p}/cmd/**"]),
    ]
    policies = [_policy("p_subs", ["subs"], ["drones", "operators", *via]),
                _policy("p_cmd_in", ["cmd_in"], ["operators"])]
    if agent_id is not None:
        rules += [_rule("own_out", ["egress"], ["put", "delete"],
                        [f"{p}/agent/{agent_id}/**", f"{p}/roster/{agent_id}"]),
                  _rule("own_token", ["egress"], ["liveliness_token"], [f"{p}/alive/{agent_id}"])]
        policies.append(_policy("p_own", ["own_out", "own_token"],
                                ["drones", "operators", *via]))
    elif sec.cn in sec.operators:
        rules.append(_rule("cmd_out", ["egress"], ["put"], [f"{p}/cmd/**"]))
        policies.append(_policy("p_cmd_out", ["cmd_out"], ["drones", *via]))
    if via:
        subjects.append({"id": "router", "cert_common_names": [routers_cn]})
        rules.append(_rule("from_router", ["ingress"], _FORWARDED, [f"{p}/**"]))
        policies.append(_policy("p_router", ["from_router"], ["router"]))
    if router:
        rules.append(_rule("forward", ["egress"], _FORWARDED, [f"{p}/**"]))
        policies.append(_policy("p_forward", ["forward"], ["drones", "operators", *via]))
    _per_drone_ingress(sec, agent_id, subjects, rules, policies)
    acl = {"enabled": True, "default_permission": "deny", "rules": rules,
           "subjects": subjects, "policies": policies}
    return _tls_block(sec), acl


def _tls_block(sec: Secure) -> dict[str, Any]:
    """Mutual TLS against the swarm's CA with the session's own certificate ``sec.cn``."""
    keys = Path(sec.keys_dir)
    key, cert = str(keys / f"{sec.cn}.key"), str(keys / f"{sec.cn}.pem")
    return {
        "root_ca_certificate": str(keys / "ca.pem"),
        "listen_private_key": key, "listen_certificate": cert,
        "connect_private_key": key, "connect_certificate": cert,
        "enable_mtls": True, "verify_name_on_connect": sec.verify_names,
        "close_link_on_expiration": False,
    }


def _per_drone_ingress(sec: Secure, agent_id: int | None, subjects: list[dict[str, Any]],
                       rules: list[dict[str, Any]], policies: list[dict[str, Any]]) -> None:
    """Each other drone ``j``'s keys and token are taken from ``drone-<j>`` alone."""
    p = f"swarm/{sec.swarm}"
    for j in sec.drone_ids:
        if j == agent_id:
            continue
        subjects.append({"id": f"d{j}", "cert_common_names": [f"drone-{j}"]})
        rules += [_rule(f"in{j}", ["ingress"], ["put", "delete"],
                        [f"{p}/agent/{j}/**", f"{p}/roster/{j}"]),
                  _rule(f"token{j}", ["ingress"], ["liveliness_token"], [f"{p}/alive/{j}"])]
        policies.append(_policy(f"p{j}", [f"in{j}", f"token{j}"], [f"d{j}"]))


#: What a router forwards: every publication and liveliness token of the swarm.
_FORWARDED = ["put", "delete", "liveliness_token"]


def one_line(message: str) -> str:
    """A parser's message in one line: ``line 1, column 15: expected identifier or string``
    from JSON5's drawing of the spot, else its lines joined."""
    at = re.search(r"-->\s*(\d+):(\d+)", message)
    what = re.search(r"^\s*=\s*(.+)$", message, re.MULTILINE)
    if at and what:
        return f"line {at[1]}, column {at[2]}: {what[1].strip()}"
    return "; ".join(ln.strip() for ln in message.splitlines() if ln.strip())


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]
          ) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def _policy(policy_id: str, rules: list[str], subjects: list[str]) -> dict[str, Any]:
    return {"id": policy_id, "rules": rules, "subjects": subjects}
