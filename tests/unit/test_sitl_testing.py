"""The test helpers' port picking: below the kernel's ephemeral range, never handed out twice."""

from __future__ import annotations

import socket

from swarm_sitl.process import (
    ephemeral_low,
    free_tcp_base,
    free_udp_base,
    worker_cpus,
    worker_slice,
)


def test_picked_ports_stay_below_the_ephemeral_range_and_are_not_handed_out_twice():
    low = ephemeral_low()
    seen: set[int] = set()
    for _ in range(20):
        for base, span in ((free_udp_base(10), 10), (free_tcp_base(17), 17)):
            ports = set(range(base, base + span))
            assert base >= 20000 and base + span <= low, (base, low)
            assert not ports & seen
            seen |= ports


def test_a_bound_port_is_never_picked(monkeypatch):
    # in this test worker's slice of the ports (the other worker binds in its own), then asked
    # of the picker with the slicing off: the range below is the one it searches
    start, low = worker_slice(20000, ephemeral_low())
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    held = []
    try:
        for p in range(start, low):
            s = socket.socket()
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                s.close()
                continue
            held.append(s)
            if len(held) == 50:
                break
        taken = {s.getsockname()[1] for s in held}
        for _ in range(5):
            base = free_tcp_base(5, lo=min(taken), hi=max(taken) + 100)
            assert not taken & set(range(base, base + 5))
    finally:
        for s in held:
            s.close()


def test_each_xdist_worker_picks_in_a_slice_of_its_own(monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT", raising=False)
    assert worker_slice(20000, 32000) == (20000, 32000)
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    slices = []
    for k in (0, 1):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", f"gw{k}")
        slices.append(worker_slice(20000, 32000))
        lo, top = worker_slice(20000, ephemeral_low())  # free_udp_base's own range
        base = free_udp_base(10)
        assert lo <= base and base + 10 <= top, (base, lo, top)
    assert slices == [(20000, 26000), (26000, 32000)]


def test_each_xdist_worker_keeps_to_cpus_of_its_own(monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT", raising=False)
    assert worker_cpus([0, 1, 2, 3]) == [0, 1, 2, 3]
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw0")
    assert worker_cpus([0, 1]) == [0] and worker_cpus([0, 1, 2, 3]) == [0, 2]
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw1")
    assert worker_cpus([0, 1]) == [1] and worker_cpus([0, 1, 2, 3]) == [1, 3]
    assert worker_cpus([5]) == [5]  # fewer CPUs than workers: gw1 keeps them all
