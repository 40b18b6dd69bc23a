"""The bare MAVSDK baseline of ``python -m bench cost``: what any MAVSDK offboard program costs.

    python bench/baseline_mavsdk.py --url udpin://127.0.0.1:23010 --rate 50 --seconds 30

Arms, takes off, and streams one acceleration setpoint per position sample (a PD hold over the
take-off point, sent from the telemetry callback on MAVSDK's thread), nothing else: no
neighbour link, no flight log, no state machine. Prints ``baseline: streaming`` once offboard,
then after ``--seconds`` lands and exits 0. The same MAVSDK 4.x binding as the companion.

With ``--zenoh-base PORT --id I --drones N`` it is the *floor* instead: the same, plus what
the companion's neighbour link carries and nothing of the companion's code — a Zenoh session on
the companion's own loopback config (:func:`companion.link.swarm.zenoh_config.loopback_config`) and
key expressions (a swarm named ``bench-floor``), a liveliness token, a state-sized put on an
express publisher at ``--state-rate`` (10 Hz, the companion's default) and a roster put at
2 Hz, from the same callback; it subscribes to its two neighbours' states, to every roster and
to liveliness, and only counts what arrives. ``--topology router`` makes that session a client
of the loopback router on ``PORT + 0`` (:func:`~companion.link.swarm.zenoh_config.\
loopback_client_config`), which the caller runs (``companion router``), as the companion's
``zenoh.topology = "router"`` does.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, ForwardingOption, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError
from mavsdk.plugins.offboard import AccelerationNed

K_X, K_V = 4.0, 5.0  # the companion's default gains
ROSTER_RATE_HZ = 2.0  # the companion's roster (companion.drone.announce.ROSTER_PERIOD_S)


class Hold:
    """One acceleration setpoint per position sample, towards ``target`` (NED, m)."""

    def __init__(self, offboard: Any, target: tuple[float, float, float],
                 link: Link | None = None) -> None:
        self.offboard, self.target, self.sent, self.link = offboard, target, 0, link

    def on_position(self, pv: Any, _ud: Any = None) -> None:
        p, v = pv.position, pv.velocity
        tx, ty, tz = self.target
        self.offboard.set_acceleration_ned(AccelerationNed(
            K_X * (tx - p.north_m) - K_V * v.north_m_s,
            K_X * (ty - p.east_m) - K_V * v.east_m_s,
            K_X * (tz - p.down_m) - K_V * v.down_m_s))
        self.sent += 1
        if self.link is not None:
            self.link.on_tick(self.sent)


class Link:
    """The floor's neighbour link: the companion's Zenoh traffic, none of its code."""

    def __init__(self, port_base: int, agent_id: int, drones: int, rate_hz: float,
                 state_rate_hz: float, lease_ms: int = 500, topology: str = "mesh") -> None:
        import zenoh

        from companion.link.swarm.key_exprs import SwarmKeys
        from companion.link.swarm.wire import STATE_BYTES
        from companion.link.swarm.zenoh_config import (
            DEFAULT_SPAN,
            loopback_client_config,
            loopback_config,
        )

        cfg = (loopback_client_config(agent_id, port_base, lease_ms=lease_ms)
               if topology == "router" else
               loopback_config(agent_id, port_base, span=max(drones + 1, DEFAULT_SPAN),
                               lease_ms=lease_ms))
        self.session = zenoh.open(zenoh.Config.from_json5(cfg))
        self.received = {"state": 0, "roster": 0, "alive": 0}
        keys = SwarmKeys("bench-floor")
        lead, lag = agent_id % drones + 1, (agent_id - 2) % drones + 1
        self.state = self.session.declare_publisher(
            keys.state(agent_id), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME, express=True)
        self.roster = self.session.declare_publisher(
            keys.roster(agent_id), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA)
        self.subs = [self.session.declare_subscriber(key, self._counter(kind)) for kind, key in (
            ("state", keys.state(lead)), ("state", keys.state(lag)), ("roster", keys.roster_all))]
        self.subs.append(self.session.liveliness().declare_subscriber(
            keys.alive_all, self._counter("alive"), history=True))
        self.token = self.session.liveliness().declare_token(keys.alive(agent_id))
        self.state_every = max(1, round(rate_hz / state_rate_hz))
        self.roster_every = max(1, round(rate_hz / ROSTER_RATE_HZ))
        self.payload = bytes(STATE_BYTES)

    def _counter(self, kind: str) -> Any:
        def count(_sample: Any) -> None:
            self.received[kind] += 1
        return count

    def on_tick(self, n: int) -> None:
        if n % self.state_every == 0:
            self.state.put(self.payload)
        if n % self.roster_every == 0:
            self.roster.put(self.payload)

    def close(self) -> None:
        self.token.undeclare()
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


async def _retry(what: str, call: Any, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while True:
        try:
            await call()
            return
        except MavsdkError:
            if time.monotonic() > end:
                raise SystemExit(f"baseline: {what} refused for {timeout_s:g} s") from None
            await asyncio.sleep(0.5)


async def fly(url: str, rate_hz: float, altitude_m: float, seconds: float,
              link: Link | None = None) -> int:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await m.add_any_connection(url, ForwardingOption.OFF)
    system = await m.first_autopilot(timeout_s=20.0)
    if system is None:
        print(f"baseline: no autopilot on {url}", file=sys.stderr)
        return 1
    tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    await _retry("set rate", lambda: tel.set_rate_position_velocity_ned(rate_hz))
    await action.set_takeoff_altitude(altitude_m)
    await _retry("arm", action.arm)
    await action.takeoff()
    last: list[Any] = []
    tel._plugin.subscribe_position_velocity_ned(lambda pv, _ud=None: last.append(pv))
    while not last or -last[-1].position.down_m < altitude_m - 0.3:
        last.clear()
        await asyncio.sleep(0.1)
    p = last[-1].position
    hold = Hold(off._plugin, (p.north_m, p.east_m, -altitude_m), link)
    tel._plugin.subscribe_position_velocity_ned(hold.on_position)  # replaces the waiting one
    hold.on_position(last[-1])
    await off.start()
    print("baseline: streaming", flush=True)
    await asyncio.sleep(seconds)
    await action.land()
    got = "" if link is None else ", link messages received: " + ", ".join(
        f"{n} {kind}" for kind, n in link.received.items())
    print(f"baseline: {hold.sent} setpoints sent{got}", flush=True)
    tel._plugin.subscribe_position_velocity_ned(lambda pv, _ud=None: None)  # none after destroy
    m.destroy()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/baseline_mavsdk.py", description=__doc__)
    ap.add_argument("--url", required=True, help="e.g. udpin://127.0.0.1:23010")
    ap.add_argument("--rate", type=float, default=50.0, help="position samples per second")
    ap.add_argument("--altitude", type=float, default=2.5, help="take-off altitude, m")
    ap.add_argument("--seconds", type=float, default=30.0, help="offboard streaming time")
    ap.add_argument("--zenoh-base", type=int, help="the floor: the swarm's Zenoh port base")
    ap.add_argument("--id", type=int, default=1, help="the floor: this process's drone id")
    ap.add_argument("--drones", type=int, default=1, help="the floor: how many in the ring")
    ap.add_argument("--state-rate", type=float, default=10.0, help="the floor: state puts/s")
    ap.add_argument("--lease-ms", type=int, default=500, help="the floor: zenoh.lease_ms")
    ap.add_argument("--topology", choices=["mesh", "router"], default="mesh",
                    help="the floor: peers (mesh) or clients of the router on --zenoh-base + 0")
    a = ap.parse_args(argv)
    if a.zenoh_base is None:
        return asyncio.run(fly(a.url, a.rate, a.altitude, a.seconds))
    link = Link(port_base=a.zenoh_base, agent_id=a.id, drones=a.drones, rate_hz=a.rate,
                state_rate_hz=a.state_rate, lease_ms=a.lease_ms, topology=a.topology)
    try:
        return asyncio.run(fly(a.url, a.rate, a.altitude, a.seconds, link))
    finally:
        link.close()


if __name__ == "__main__":
    sys.exit(main())
