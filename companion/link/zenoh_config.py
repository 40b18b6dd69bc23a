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
"""

from __future__ import annotations

import json
from typing import Any

from companion.link.wire import MAX_AGENT_ID


def loopback_config(
    agent_id: int | None, port_base: int, span: int = 16, lease_ms: int = 500
) -> str:
    """A Zenoh JSON5 config for agent ``agent_id`` (``None`` = a tool) of a loopback swarm.

    See the module docstring for the recipe. ``span`` is how many consecutive ids (from 0) the
    swarm may use for discovery; ports ``port_base .. port_base + span - 1`` are the swarm's.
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
    if agent_id is None:
        listen: list[str] = []
        dial = range(span)
    else:
        listen = [f"tcp/127.0.0.1:{port_base + agent_id}"]
        dial = range(min(agent_id, span))
    cfg: dict[str, Any] = {
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {
            "endpoints": [f"tcp/127.0.0.1:{port_base + i}" for i in dial],
            "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2},
        },
        "scouting": {
            "delay": 200,
            "multicast": {"enabled": False},
            "gossip": {"enabled": True},
        },
        "transport": {
            "unicast": {"open_timeout": 1000, "accept_timeout": 1000},
            "link": {"tx": {"lease": lease_ms, "keep_alive": 4}},
        },
    }
    return json.dumps(cfg, indent=2)
