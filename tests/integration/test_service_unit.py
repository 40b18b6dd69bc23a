"""The onboard service, tested by starting the unit's command line as systemd would: the unit
from ``companion service install --print``, its ``ExecStart``, ``Environment`` and
``WorkingDirectory``, a ``NOTIFY_SOCKET`` this test listens on, against the bundled SITL."""

from __future__ import annotations

import csv
import getpass
import os
import signal
import socket
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from companion.shell.systemd_unit import companion_command
from swarm_sitl.process import SitlProcess
from tests.sitl_fixtures import RawPeer
from tests.unit_file import environment, exec_argv, parse_unit
from tests.workers import free_tcp_base, free_udp_base, sitl_process

pytestmark = pytest.mark.slow

#: What systemd gives a system service with ``User=`` (plus the unit's ``Environment=``).
SERVICE_ENV = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
               "LANG": "C.UTF-8", "USER": getpass.getuser(), "HOME": str(Path.home())}


def drone_config(tmp_path: Path, sitl: SitlProcess, ground_port: int) -> Path:
    cfg = tmp_path / "drone.toml"
    cfg.write_text(f'[swarm]\nname = "svc{uuid.uuid4().hex[:10]}"\n'
                   f'[mavlink]\nurl = "udpin://127.0.0.1:{{port}}"\nbase_port = {sitl.base_port}\n'
                   f'forward_url = "udpout://127.0.0.1:{ground_port}"\n'
                   f"[zenoh]\nport_base = {free_tcp_base(17)}\n")
    return cfg


def render(cfg: Path, workdir: Path) -> dict[str, list[str]]:
    """The unit exactly as an operator installs it, read back: its [Service] section."""
    text = subprocess.run([*companion_command(), "service", "install", "--id", "1", "--config",
                           str(cfg), "--workdir", str(workdir), "--print"],
                          capture_output=True, text=True, check=True, timeout=30).stdout
    return parse_unit(text)["Service"]


def listen(notify: socket.socket, ground: RawPeer, done, timeout_s: float) -> list[str]:
    """Notifications received until ``done(messages)`` or the timeout (ground keeps reading)."""
    messages: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done(messages):
        try:
            messages.append(notify.recv(4096).decode())
        except BlockingIOError:
            time.sleep(0.05)
        ground.poll()
    return messages


def after_ready(messages: list[str]) -> list[str]:
    return messages[messages.index("READY=1") + 1:] if "READY=1" in messages else []


def test_the_units_command_line_notifies_waits_on_the_ground_and_stops_on_sigterm(tmp_path):
    workdir = tmp_path / "work"
    workdir.mkdir()
    ground = RawPeer(free_udp_base(1))
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.setblocking(False)
    truth = tmp_path / "truth.csv"
    out = tmp_path / "companion.out"
    with sitl_process(count=1, gcs_port=0, args=["--truth-log", str(truth)]) as sitl:
        unit = render(drone_config(tmp_path, sitl, ground.sock.getsockname()[1]), workdir)
        env = {**SERVICE_ENV, **environment(unit["Environment"]),
               "NOTIFY_SOCKET": str(tmp_path / "notify"),
               "WATCHDOG_USEC": str(int(unit["WatchdogSec"][0]) * 1_000_000)}
        with out.open("wb") as f:
            proc = subprocess.Popen(exec_argv(unit["ExecStart"][0]), env=env, stdout=f,
                                    stderr=subprocess.STDOUT, cwd=unit["WorkingDirectory"][0])
        try:
            messages = listen(notify, ground,
                              lambda ms: after_ready(ms).count("WATCHDOG=1") >= 2, 60.0)
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(30)
            messages += listen(notify, ground, lambda ms: "STOPPING=1" in ms, 2.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            notify.close()
            ground.close()
    said = out.read_text(errors="replace")
    assert after_ready(messages).count("WATCHDOG=1") >= 2, (messages, said[-2000:])
    assert messages[-1] == "STOPPING=1" and code == 0, said[-2000:]
    assert "ready: waiting for 'start'" in said
    with truth.open() as f:  # the SITL's own record: never armed, never off the ground
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert rows and all(r["armed"] == "0" and r["landed"] == "1" for r in rows)
    heartbeats = [m for _, m in ground.log if m.get_type() == "HEARTBEAT"
                  and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)]
    assert heartbeats, "no autopilot HEARTBEAT forwarded to mavlink.forward_url"
    assert list((workdir / "runs" / "flight").glob("agent-001-*.csv"))  # log.dir is relative
    assert os.path.exists(exec_argv(unit["ExecStart"][0])[0])
