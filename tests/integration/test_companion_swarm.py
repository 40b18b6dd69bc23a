"""The real stack on loopback: bundled SITL over UDP, real mavsdk, real Zenoh, N processes.

Each test writes its own swarm TOML with a unique swarm name and free ports, so tests can
run side by side; every process is stopped by its PID (SwarmRun.stop) in a ``finally``.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from tests.swarm_fixtures import swarm_run
from tests.workers import free_tcp_base


def write_config(tmp_path: Path, extra: str = "") -> Path:
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(f"""
[swarm]
name = "t{uuid.uuid4().hex[:10]}"
[zenoh]
port_base = {free_tcp_base(17)}
[flight]
shutdown_timeout_s = 40.0
{extra}
""")
    return cfg


def companion_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True,
                          text=True, timeout=60)


def fly(tmp_path: Path, n: int, formation_s: float, mid_flight=None, finish=None,
        autostart: bool = True):
    run = swarm_run(write_config(tmp_path), n, tmp_path / "run", autostart=autostart)
    try:
        run.start()
        if not autostart:  # on the ground, disarmed, until the operator says start
            assert run.wait_until(lambda: run.all_in(State.READY), 60.0), run.progress_line()
            time.sleep(1.0)
            assert run.all_in(State.READY)
            started = companion_cli("swarm", "start", "--config", str(run.config_path))
            assert started.returncode == 0, started
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        run.wait_until(lambda: False, formation_s)
        if mid_flight is not None:
            mid_flight(run)
        if finish is not None:
            finish(run)
        else:
            assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    return run, codes


def assert_converged(run: SwarmRun, n: int) -> None:
    s = run.summary()
    assert s.agents == n
    if n > 1:
        assert s.time_to_spacing_5pct_s is not None, s
        assert s.final_spacing_error_pct is not None and s.final_spacing_error_pct < 5.0, s
    for agent, r in s.rmse_m.items():
        assert max(r.values()) < 0.1, (agent, r)
    assert s.latency_ms_median is not None and s.latency_ms_median < 25.0
    if n > 1:  # ground truth from the SITL: nobody came close to anybody in the air
        assert run.sitl_exit["min_separation_flying_m"] > 0.5, run.sitl_exit


@pytest.mark.timeout(240)
def test_one_drone_waits_for_start_flies_alone_and_sigterm_lands_it(tmp_path):
    def sigterm(run: SwarmRun) -> None:
        run.procs[1].send_signal(signal.SIGTERM)

    run, codes = fly(tmp_path, 1, formation_s=8.0, finish=sigterm, autostart=False)
    assert codes == {1: 0}
    assert_converged(run, 1)
    out = (run.out / "companion-1.out").read_text()
    assert "signal: leaving formation to land" in out and "landed: landing → done" in out


@pytest.mark.timeout(300)
def test_three_drones_spread_and_an_operator_lands_one_mid_flight(tmp_path):
    def land_drone_2(run: SwarmRun) -> None:
        cfg = str(run.config_path)
        status = companion_cli("status", "--config", cfg, "--once", "--wait", "2")
        assert status.returncode == 0, status.stderr
        table = status.stdout
        assert "3 live, 3 in formation" in table and table.count("formation") >= 4, table
        sent = companion_cli("swarm", "land", "--config", cfg, "--id", "2")
        assert sent.returncode == 0 and "sent 'land' to drone 2" in sent.stdout, sent
        assert run.procs[2].wait(60) == 0
        # the other two re-link and spread to π apart
        def respaced() -> bool:
            st = run.roster()
            if not all(st[i].flight_state == State.FORMATION and st[i].n_live == 2
                       for i in (1, 3) if i in st):
                return False
            gap = (st[3].phase_rad - st[1].phase_rad) % (2 * math.pi)
            return abs(gap - math.pi) < 0.05 * math.pi
        assert run.wait_until(respaced, 40.0), run.progress_line()
        # and fly on as two (the formation held until drone 2 was down; the tracking RMSE is
        # over the whole formation, and its resume is the largest error of the flight)
        run.wait_until(lambda: False, 10.0)

    run, codes = fly(tmp_path, 3, formation_s=15.0, mid_flight=land_drone_2)
    assert codes == {1: 0, 2: 0, 3: 0}
    assert_converged(run, 3)


def test_bad_config_is_one_line_and_nothing_starts(tmp_path):
    cfg = write_config(tmp_path, "[control]\nk_v = 3.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--id", "1",
         "--connect", "udpin://127.0.0.1:9", "--autostart"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("config error: control.k_v:"), proc.stderr
    assert "connecting" not in proc.stdout


def test_no_autopilot_is_a_clear_error_not_a_hang(tmp_path):
    cfg = write_config(tmp_path, "[mavlink]\nconnect_timeout_s = 2.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--id", "1",
         "--connect", "udpin://127.0.0.1:9", "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 1
    assert "no autopilot heartbeat" in proc.stdout
