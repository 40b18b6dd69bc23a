"""``companion preflight`` ends, with its checklist, whatever the autopilot does: with nobody on
its MAVLink port the link line fails (in ``--json`` too) and nothing raises; with an autopilot
that sends heartbeats and answers nothing else, the checklist is printed and the process exits
(a MAVSDK call stuck in a worker thread cannot keep it alive). The real command, real MAVSDK."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from tests.swarm_fixtures import write_config
from tests.workers import free_udp_base

#: The command must have ended by then (its --wait is 2 s; each read is bounded).
END_WITHIN_S = 60.0


def preflight(cfg: str, port: int) -> tuple[subprocess.CompletedProcess[str], float]:
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "companion", "preflight", "--config", cfg, "--id", "1",
         "--connect", f"udpin://127.0.0.1:{port}", "--wait", "2", "--json"],
        capture_output=True, text=True, timeout=END_WITHIN_S)
    return done, time.monotonic() - start


def lines_of(done: subprocess.CompletedProcess[str]) -> dict[str, dict[str, str]]:
    report = json.loads(done.stdout)
    assert report["drone"] == 1 and report["exit"] == done.returncode
    return {ln["name"]: ln for ln in report["lines"]}


def heartbeats_only(port: int, stop: threading.Event) -> None:
    """An 'autopilot' (system 1, PX4, quadrotor) that sends HEARTBEAT at 2 Hz, nothing else."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.is_set():
            s.sendto(mavlink.MAVLink_heartbeat_message(2, 12, 1 | 4 | 8 | 128, 0, 3, 3)
                     .pack(mav), ("127.0.0.1", port))
            stop.wait(0.5)


def test_no_autopilot_is_a_failed_link_line_not_a_traceback(tmp_path):
    done, took_s = preflight(str(write_config(tmp_path)), free_udp_base(1))
    assert done.returncode == 1, done
    assert "Traceback" not in done.stderr, done.stderr
    lines = lines_of(done)
    assert lines["mavlink.link"]["verdict"] == "fail", lines
    print(f"\nno autopilot: exit 1 after {took_s:.1f} s: {lines['mavlink.link']['text']}")


def test_an_autopilot_that_only_sends_heartbeats_still_ends_the_preflight(tmp_path):
    port = free_udp_base(1)
    stop = threading.Event()
    sender = threading.Thread(target=heartbeats_only, args=(port, stop), daemon=True)
    sender.start()
    try:
        done, took_s = preflight(str(write_config(tmp_path)), port)
    finally:
        stop.set()
        sender.join(5.0)
    assert "Traceback" not in done.stderr, done.stderr
    lines = lines_of(done)
    assert done.returncode == 1, done  # no position, no health: the vehicle lines fail
    assert lines["mavlink.link"]["verdict"] == "pass", lines
    assert lines["px4.ekf"]["verdict"] == "fail", lines
    print(f"\nheartbeats only: exit {done.returncode} after {took_s:.1f} s")
