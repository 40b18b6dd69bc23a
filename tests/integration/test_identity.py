"""Identity on the real stack: the autopilot pinned by address, and a second process that
announces an id already flying (as a second computer started with the same ``--id``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from companion.flight.machine import State
from tests.swarm_fixtures import swarm_run, write_config
from tests.workers import free_tcp_base, sitl_process

pytestmark = pytest.mark.slow


def rogue_heartbeats(port: int, stop: threading.Event) -> int:
    """A second 'autopilot' (system 1, PX4) plus nonsense positions, to the companion's port."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.is_set():
            for m in (mavlink.MAVLink_heartbeat_message(2, 12, 1 | 4 | 8 | 128, 0, 4, 3),
                      mavlink.MAVLink_local_position_ned_message(0, 99.0, 99.0, -99.0,
                                                                 0.0, 0.0, 0.0)):
                s.sendto(m.pack(mav), ("127.0.0.1", port))
                sent += 1
            time.sleep(0.02)
    return sent


def test_a_second_mavlink_sender_is_ignored_in_flight(tmp_path):
    run = swarm_run(write_config(tmp_path), 1, tmp_path / "run")
    stop = threading.Event()
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 90.0), run.progress_line()
        assert run.sitl is not None
        port = int(run.sitl.url(1).rsplit(":", 1)[1])
        t = threading.Thread(target=rogue_heartbeats, args=(port, stop), daemon=True)
        t.start()
        time.sleep(4.0)
        assert run.all_in(State.FORMATION)  # no failsafe from the stranger's telemetry
        stop.set()
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        stop.set()
        run.stop()
    assert codes == {1: 0}
    out = (run.out / "companion-1.out").read_text()
    assert "ignoring a second sender 127.0.0.1:" in out


def test_a_second_process_with_a_flying_id_refuses_and_the_first_flies_on(tmp_path):
    cfg_path = write_config(tmp_path)
    run = swarm_run(cfg_path, 2, tmp_path / "run")
    dup_cfg = tmp_path / "dup.toml"
    base = int(cfg_path.read_text().split("port_base = ")[1].split()[0])
    dup_port = free_tcp_base(1)
    swarm_ports = ", ".join(f'"tcp/127.0.0.1:{base + i}"' for i in range(4))
    dup_cfg.write_text(cfg_path.read_text().split("[zenoh]")[0] + f"""
[zenoh.config]
mode = "peer"
listen = {{ endpoints = ["tcp/127.0.0.1:{dup_port}"] }}
connect = {{ endpoints = [{swarm_ports}] }}
scouting = {{ multicast = {{ enabled = false }} }}
""")
    other = sitl_process(count=1, gcs_port=0)
    proc = None
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 90.0), run.progress_line()
        other.start()
        with (tmp_path / "dup.out").open("wb") as f:
            proc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config",
                                     str(dup_cfg), "--id", "2", "--connect", other.url(1),
                                     "--autostart", "--log-dir", str(tmp_path / "dup-logs")],
                                    stdout=f, stderr=subprocess.STDOUT)
        assert proc.wait(40) == 1
        time.sleep(1.0)
        assert run.all_in(State.FORMATION)
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        other.stop()
        run.stop()
    assert codes == {1: 0, 2: 0}
    dup_out = (tmp_path / "dup.out").read_text()
    assert "refusing to fly with this id" in dup_out
    assert "preflight: " not in dup_out  # heard before the checklist and its geofence upload
    assert "it is the newcomer and must stop" in (run.out / "companion-2.out").read_text()


def test_a_second_companion_with_one_id_on_one_computer_is_refused_in_one_line(tmp_path):
    """Its loopback Zenoh port is taken by the first: one line and exit 2 before anything
    connects (not Zenoh's 'Address already in use'). No SITL: the refusal comes first."""
    cfg_path = write_config(tmp_path)
    base = int(cfg_path.read_text().split("port_base = ")[1].split()[0])
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as first:
        first.bind(("127.0.0.1", base + 2))
        first.listen()
        out = subprocess.run([sys.executable, "-m", "companion", "run", "--config",
                              str(cfg_path), "--id", "2", "--connect", "udpin://127.0.0.1:9"],
                             capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    assert out.stderr.strip().splitlines() == [
        f"config error: --id: drone 2's Zenoh endpoint tcp/127.0.0.1:{base + 2} is taken: "
        "another companion already runs as drone 2 on this computer (or another program "
        f"holds port {base + 2})"], out.stderr
