"""The real stack on loopback: ``companion preflight`` against the bundled SITL, a geofence
uploaded with real MAVSDK and enforced by the SITL as PX4 does, and ``companion run``
handing PX4 its fence before arming — so a companion killed in the air cannot let its
vehicle fly away. Every process is stopped by its PID."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from swarm_sitl.fleet_config import DEFAULT_HOME
from tests.sitl_fixtures import first, mavsdk_system
from tests.workers import free_tcp_base, sitl_process

pytestmark = pytest.mark.slow

EXPECTED = ["config.gains", "config.fence", "config.altitude", "config.separation", "config.join",
            "mavlink.link", "px4.health", "px4.battery", "px4.gps", "px4.positioning", "px4.ekf",
            "px4.COM_OF_LOSS_T", "px4.COM_OBL_RC_ACT", "px4.MPC_XY_VEL_MAX",
            "px4.MPC_Z_VEL_MAX_UP", "px4.MPC_Z_VEL_MAX_DN", "px4.MPC_ACC_HOR_MAX",
            "px4.GF_ACTION", "swarm.zenoh", "swarm.clock", "log.dir"]


def write_config(tmp_path: Path, extra: str = "") -> Path:
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(f"""
[swarm]
name = "p{uuid.uuid4().hex[:10]}"
drones = [1]
[zenoh]
port_base = {free_tcp_base(17)}
[log]
dir = "{tmp_path / 'logs'}"
{extra}
""")
    return cfg


def preflight(cfg: Path, url: str) -> tuple[int, dict[str, dict]]:
    r = subprocess.run([sys.executable, "-m", "companion", "preflight", "--config", str(cfg),
                        "--id", "1", "--connect", url, "--json"], capture_output=True,
                       text=True, timeout=60)
    doc = json.loads(r.stdout)
    assert doc["exit"] == r.returncode
    return r.returncode, {x["name"]: x for x in doc["lines"]}


def test_preflight_passes_against_the_sitl(tmp_path):
    with sitl_process(count=1, gcs_port=0) as sitl:
        code, lines = preflight(write_config(tmp_path), sitl.url(1))
    assert code == 0 and list(lines) == EXPECTED
    assert {n for n, x in lines.items() if x["verdict"] != "pass"} <= {"px4.MPC_Z_VEL_MAX_DN"}
    assert lines["mavlink.link"]["text"].startswith("autopilot system 1 at 127.0.0.1:")
    assert lines["px4.COM_OBL_RC_ACT"]["text"].startswith("5 (Hold)")
    assert lines["px4.GF_ACTION"]["text"].startswith("2 (hold)")


def test_a_low_battery_fails_and_a_bad_offboard_loss_action_warns(tmp_path):
    args = ["--battery", "20", "--param", "COM_OBL_RC_ACT=0"]  # 0: PX4's Position mode
    with sitl_process(count=1, gcs_port=0, args=args) as sitl:
        code, lines = preflight(write_config(tmp_path), sitl.url(1))
    assert code == 1
    assert lines["px4.battery"] == {"name": "px4.battery", "verdict": "fail",
                                    "text": "20 %, below 25 %"}
    assert lines["px4.COM_OBL_RC_ACT"]["verdict"] == "warn"
    assert [n for n, x in lines.items() if x["verdict"] == "fail"] == ["px4.battery"]


async def flown_out_of_a_circle(url: str) -> tuple[list[str], float]:
    """Upload an 8 m circle round the SITL's home with MAVSDK, fly south out of it at 2 m/s."""
    async with mavsdk_system(url) as (_, _, system):
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        fence = GeofenceAsync(system)
        texts: list[str] = []
        tel._plugin.subscribe_status_text(lambda st, _ud=None: texts.append(st.text))
        lat, lon, _ = DEFAULT_HOME
        await fence.upload_geofence(GeofenceData(circles=[
            Circle(Point(lat, lon), 8.0, FenceType.INCLUSION)]))
        (back,) = (await fence.download_geofence()).circles
        assert (back.radius, round(back.point.latitude_deg, 6)) == (8.0, round(lat, 6))
        await first(tel.subscribe_health(), lambda h: h.is_armable, 10)
        await act.arm()
        await act.takeoff()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
        await off.set_velocity_ned(VelocityNedYaw(-2.0, 0.0, 0.0, 0.0))
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3)
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
        await asyncio.sleep(2.0)  # Hold stops it
        p = (await first(tel.subscribe_position_velocity_ned(), lambda p: True, 2)).position
        return texts, math.hypot(p.north_m, p.east_m)


def test_mavsdk_uploads_a_fence_and_the_sitl_holds_a_flyaway():
    with sitl_process(count=1, gcs_port=0) as sitl:
        texts, out_m = asyncio.run(flown_out_of_a_circle(sitl.url(1)))
    assert "Geofence breached, holding" in texts
    assert 8.0 < out_m < 10.0, out_m  # stopped just past the fence


class Lines:
    """A process's stdout, read on a thread into a list."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        assert proc.stdout is not None
        self.reader = threading.Thread(target=lambda: self.lines.extend(proc.stdout or ()),
                                       daemon=True)
        self.reader.start()

    def wait_for(self, words: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            found = [x for x in list(self.lines) if words in x]
            if found:
                return found[0]
            time.sleep(0.05)
        raise AssertionError(f"no {words!r} in {self.lines}")


async def watch_dead_companion(url: str) -> tuple[list[str], list[float], FlightMode]:
    """On the ground station's link: the fence PX4 holds, then the breach after the kill, and
    the distance from the origin twice, 2 s apart, once Hold has brought it back to where it
    breached (it overshoots first, braking from the fly-away's speed)."""
    async with mavsdk_system(url) as (_, _, system):
        tel = TelemetryAsync(system)
        texts: list[str] = []
        tel._plugin.subscribe_status_text(lambda st, _ud=None: texts.append(st.text))
        (circle,) = (await GeofenceAsync(system).download_geofence()).circles
        assert circle.radius == 7.0  # the companion's 6 m and PX4's 1 m margin
        mode = await first(tel.subscribe_flight_mode(), lambda m: m != FlightMode.OFFBOARD, 30)
        out_m = []
        for wait_s in (5.0, 2.0):
            await asyncio.sleep(wait_s)
            p = (await first(tel.subscribe_position_velocity_ned(), lambda p: True, 3)).position
            out_m.append(math.hypot(p.north_m, p.east_m))
        return texts, out_m, mode


def test_companion_run_uploads_the_fence_and_a_killed_companions_drone_is_held(tmp_path):
    cfg = write_config(tmp_path, """
[curve]
type = "circle"
radius_m = 2.0
centre_ned_m = [0.0, 0.0, -4.0]
[control]
phase_rate_rad_s = 1.0
setpoint = "acceleration"
[limits]
join_speed_m_s = 2.0
geofence_radius_m = 6.0
""")
    # PX4 flies a dead companion's last acceleration setpoint for COM_OF_LOSS_T: a fly-away
    # (on acceleration setpoints: a dead companion's last pva setpoint holds its point)
    with sitl_process(count=1, gcs_port=None, args=["--param", "COM_OF_LOSS_T=60"]) as sitl:
        proc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config",
                                 str(cfg), "--id", "1", "--connect", sitl.url(1), "--autostart"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        out = Lines(proc)
        try:
            uploaded = out.wait_for("preflight: pass px4.geofence: uploaded:", 30)
            assert uploaded.endswith("circle 7 m around 47.3977420, 8.5455940, ceiling 31.0 m "
                                     "above home (GF_MAX_VER_DIST)\n"), uploaded
            assert out.lines.index(uploaded) < out.lines.index(out.wait_for("→ arming", 30))
            out.wait_for("→ formation", 60)
            os.kill(proc.pid, signal.SIGKILL)  # the companion dies in the air
            texts, out_m, mode = asyncio.run(watch_dead_companion(sitl.gcs_url()))
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            out.reader.join(5.0)  # EOF once the process is gone
            if proc.stdout is not None:
                proc.stdout.close()
    assert mode == FlightMode.HOLD and "Geofence breached, holding" in texts, (mode, texts)
    assert 6.8 < out_m[0] < 8.0 and abs(out_m[1] - out_m[0]) < 0.2, out_m  # held at the fence
