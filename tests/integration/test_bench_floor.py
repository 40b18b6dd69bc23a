"""The floor of ``python -m bench cost``: the bare MAVSDK baseline plus the companion's Zenoh
traffic (bench/baseline_mavsdk.py's ``Link``) really carries that traffic, on real Zenoh
sessions on 127.0.0.1."""

from __future__ import annotations

import time

from bench.baseline_mavsdk import Link
from companion.link.swarm.wire import STATE_BYTES
from tests.workers import free_tcp_base


def test_the_floor_link_puts_states_and_rosters_at_the_companions_rates_and_hears_its_ring():
    base = free_tcp_base(17)
    links: list[Link] = []
    try:
        for i in (1, 2, 3, 4):  # a ring of four: each follows two of the other three
            links.append(Link(base, i, 4, rate_hz=50.0, state_rate_hz=10.0))
        assert [ln.state_every for ln in links] == [5] * 4
        assert [ln.roster_every for ln in links] == [25] * 4
        assert all(len(ln.payload) == STATE_BYTES for ln in links)  # a state's size
        end = time.monotonic() + 10.0
        while time.monotonic() < end and min(ln.received["alive"] for ln in links) < 4:
            time.sleep(0.05)  # everyone's liveliness seen: the mesh is up
        for tick in range(1, 101):  # 2 s of 50 Hz samples: 20 states and 4 rosters each
            for ln in links:
                ln.on_tick(tick)
            time.sleep(0.02)
        time.sleep(0.5)
        for ln in links:
            # two neighbours' 20 states (not the third drone's), every roster (its own too)
            assert 36 <= ln.received["state"] <= 40, ln.received
            assert 14 <= ln.received["roster"] <= 16, ln.received
    finally:
        for ln in links:
            ln.close()
