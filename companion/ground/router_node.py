"""``companion router``: the swarm's Zenoh router on the ground station, one Python session.

Theory of operation
-------------------
In the router profile (``configs/field-router.toml``, or ``zenoh.topology = "router"`` on
loopback) the drones and the operator's tools are Zenoh *clients*: each has one link, to this
router, which routes every publication, subscription and liveliness token between them. A
Python session in mode ``router`` routes by itself, so no ``zenohd`` binary is needed
(zenoh.md). Its config is ``zenoh.router_config_file``, else the loopback recipe's router
``--index`` (:func:`companion.link.swarm.zenoh_config.loopback_router_config`); ``--listen``
replaces its listen endpoints, ``--connect`` links it to other routers (one per ground
station: routers route between themselves); with
``security.profile = "mtls"`` the config layer adds mutual TLS with the certificate named by
``security.router`` and the router's access control
(:func:`companion.link.swarm.zenoh_config.security_blocks` with ``router=True``).

Why the router enforces the rules: Zenoh's access control is keyed by the *remote*
certificate of each link. In a peer mesh a drone's links go to the other drones, so each
drone can check who speaks. Behind a router a client's only remote is the router, so
everything it receives carries the router's name. The router therefore applies the per-drone
rules on its ingress — ``drone-<j>`` may put only ``agent/<j>/**`` and ``roster/<j>`` and
declare only the token ``alive/<j>``; only operators may put ``cmd/**`` — and forwards what it
took; the clients take everything on the swarm's keys from the router's certificate and
nothing from anyone else.

Lifecycle: open the session, print one ``router: ready …`` line (flushed), run until
SIGINT/SIGTERM, close the session in a ``finally``, print ``router: stopped`` and exit 0. A
configuration error exits 2 before anything listens; a session that cannot be opened (e.g.
the port is taken) exits 1. This module imports zenoh, like :mod:`companion.link.swarm.zenoh_link`:
the router needs a bare session and none of the link's subscriptions.
"""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from companion.config.schema import SwarmConfig
from companion.errors import LinkError
from companion.link.swarm.session import router_json5

READY_PREFIX = "router: ready"


def run_router(cfg: SwarmConfig, listen: Sequence[str] = (),
               stop: threading.Event | None = None, *, index: int = 0,
               connect: Sequence[str] = ()) -> int:
    """Route the swarm until SIGINT/SIGTERM (or ``stop`` is set); 0 after a clean stop."""
    import zenoh

    json5 = router_json5(cfg, listen, index, connect)
    stop = stop or threading.Event()
    previous = _on_signals(stop)
    try:
        try:
            session: Any = zenoh.open(zenoh.Config.from_json5(json5))  # close() is untyped
        except zenoh.ZError as exc:
            raise LinkError(f"cannot open the router's Zenoh session: {exc}") from exc
        try:
            endpoints = json.loads(zenoh.Config.from_json5(json5).get_json("listen/endpoints"))
            print(f"{READY_PREFIX} zid={session.zid()} swarm={cfg.swarm.name} "
                  f"security={cfg.security.profile} listen={json.dumps(endpoints)}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            try:
                session.close()
            except zenoh.ZError as exc:  # e.g. a handshake still in flight
                print(f"router: warning: closing the session: {exc}", flush=True)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("router: stopped", flush=True)
    return 0


def _on_signals(stop: threading.Event) -> dict[int, Any]:
    """SIGINT and SIGTERM set ``stop`` (main thread only); the handlers they replaced."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
