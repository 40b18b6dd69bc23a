"""The stream scheduler's shortcut (``Link.wake_s``) sends exactly what looking at every stream on
every tick sends: same messages, same order, same ticks (no sockets, no clock)."""

from __future__ import annotations

import os
import random

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl import telemetry
from swarm_sitl.faults import ActiveFaults
from swarm_sitl.state import VehicleState
from swarm_sitl.vehicle import Vehicle


def _every_stream_every_tick(v: VehicleState, now: float) -> None:
    """The scheduler without the shortcut (as it was): the oracle."""
    stopped = v.faults.telemetry_stopped
    if v.origin_pending and not stopped:
        v.origin_pending = False
        for lk in v.links:
            telemetry.gps_global_origin(v, lk.mav)
    for lk in v.links:
        nd = lk.next_due
        for mid, iv in lk.intervals.items():
            if iv <= 0.0:
                continue
            due = nd.get(mid, 0.0)
            if now + 1e-6 < due:
                continue
            nd[mid] = due + iv if due + iv > now else now + iv
            if stopped and mid != telemetry.HEARTBEAT:
                continue
            telemetry.send_stream(v, mid, lk)


def _sent(scheduler: object, seed: int) -> list[tuple[int, int, bytes]]:
    """(tick, link, frame) of 20 s at 200 Hz with rate changes and a telemetry stop on the way."""
    rng = random.Random(seed)
    v = Vehicle(sysid=2, spawn_ne=(0.0, 0.0), links=("offboard", "gcs"))
    out: list[tuple[int, int, bytes]] = []
    streams = sorted(telemetry.ENCODERS.keys() - {telemetry.AUTOPILOT_VERSION})
    for k in range(4000):
        now = k * 0.005
        v.vs.now = now
        if rng.random() < 0.01:  # SET_MESSAGE_INTERVAL: a new rate, default, off, or the same
            lk = rng.choice(v.links)
            mid = rng.choice(streams)
            choice = rng.random()
            if choice < 0.2:
                lk.reset_interval(mid, now)
            elif choice < 0.3:
                lk.set_interval(mid, 0.0, now)
            else:
                lk.set_interval(mid, rng.choice([0.002, 0.02, 0.0333, 0.1, 1.0, 3.0]), now)
        if k == 1500:
            v.faults = ActiveFaults(telemetry_stopped=True)
        if k == 1900:
            v.faults = ActiveFaults()
            v.set_origin((1.0, 2.0, 0.0))
        scheduler(v.vs, now)  # type: ignore[operator]
        for li, lk in enumerate(v.links):
            out += [(k, li, p) for p in lk.outbox.packets]
            lk.outbox.packets.clear()
    return out


def test_the_shortcut_sends_what_every_stream_every_tick_sends() -> None:
    for seed in range(3):
        ours, oracle = _sent(telemetry.send_due, seed), _sent(_every_stream_every_tick, seed)
        assert ours == oracle
        assert len(ours) > 5_000
        assert any(p[7] == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN for _, _, p in ours)
