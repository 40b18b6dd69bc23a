"""The in-process Python API (``sitl.fleet.Fleet``), the truth log and a clean SIGINT exit."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from swarm_sitl.fleet import TRUTH_COLUMNS, Fleet
from swarm_sitl.fleet_config import FleetConfig
from swarm_sitl.process import READY_PREFIX
from tests.sitl_fixtures import RawPeer
from tests.workers import free_udp_base


def test_fleet_api_inject_fault_and_truth_log(tmp_path) -> None:
    base = free_udp_base(2)
    log = tmp_path / "truth.csv"
    cfg = FleetConfig(count=2, base_port=base, gcs_port=0, truth_log=str(log), truth_hz=20)
    peer = RawPeer(base)

    async def main() -> None:
        async with Fleet(cfg) as fleet:
            await peer.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED", 3)
            f = fleet.inject(sysid=1, effect="link", value="cut", duration_s=1.0)
            assert f.vehicle == 1 and fleet.vehicle(1).faults.cut
            peer.poll()
            t_cut = time.monotonic()
            await asyncio.sleep(0.6)  # inside the cut: nothing may arrive
            assert peer.poll() == []
            await peer.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED", 2)
            assert 0.9 < time.monotonic() - t_cut < 1.6
            assert not fleet.vehicle(1).faults.cut
            assert fleet.counters()["fault_dropped"] > 0

    try:
        asyncio.run(main())
    finally:
        peer.close()
    lines = log.read_text().splitlines()
    assert lines[0].startswith("#") and lines[1].split(",") == list(TRUTH_COLUMNS)
    rows = [ln.split(",") for ln in lines[2:-1]]
    assert {r[1] for r in rows} == {"1", "2"} and len(rows) > 20
    assert lines[-1].startswith("# summary ")
    summary = json.loads((tmp_path / "truth.csv.summary.json").read_text())
    assert summary["min_separation_m"] == pytest.approx(2.5)
    assert json.loads(lines[-1][len("# summary "):])["vehicles"] == 2


def test_sigint_stops_cleanly_with_summary() -> None:
    base = free_udp_base(2)
    p = subprocess.Popen([sys.executable, "-m", "swarm_sitl", "--count", "2", "--base-port",
                          str(base), "--gcs-port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        assert p.stdout.readline().startswith(READY_PREFIX)
        os.kill(p.pid, signal.SIGINT)
        out, _ = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 0
    assert '"min_separation_m"' in out and '"counters"' in out


def test_bad_flags_exit_2() -> None:
    r = subprocess.run([sys.executable, "-m", "swarm_sitl", "--count", "2", "--spawn", "0,0;0.1,0"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 2 and "closer than" in r.stderr


def test_a_busy_fleet_reads_every_waiting_datagram_at_once(monkeypatch) -> None:
    """PX4 keeps up with its link; the fleet must too when its loop is slow (30 drones on two
    cores): a burst of 200 heartbeats (what the socket buffer holds) is read at once, not one
    datagram per pass of the loop (that was 1–5 s old setpoints and commands flown)."""
    from swarm_sitl.vehicle import Vehicle

    real_tick = Vehicle.tick

    def starved_tick(self: Vehicle, *args: object) -> None:
        time.sleep(0.006)  # longer than a physics step (5 ms): the loop is always behind
        real_tick(self, *args)

    monkeypatch.setattr(Vehicle, "tick", starved_tick)
    base = free_udp_base(1)
    peer = RawPeer(base)
    hb = peer.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(peer.mav)

    async def main() -> None:
        async with Fleet(FleetConfig(count=1, base_port=base, gcs_port=0)) as fleet:
            await peer.wait_for(lambda m: m.get_type() == "HEARTBEAT", 3)
            vehicle_addr = peer.addr[1]
            before = fleet.vehicle(1).counters.rx_packets
            for _ in range(200):  # sent while the fleet's loop is busy: they wait in the socket
                peer.sock.sendto(hb, vehicle_addr)
            await asyncio.sleep(0.5)  # a pass is up to 20 steps (≥ 120 ms): a few passes
            got = fleet.vehicle(1).counters.rx_packets - before
            assert got == 200, f"read {got} of 200 waiting datagrams in 0.5 s"

    try:
        asyncio.run(main())
    finally:
        peer.close()
