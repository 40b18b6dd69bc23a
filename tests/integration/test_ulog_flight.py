"""PX4's own logs beside the companion's: the bundled SITL writes a ULog per vehicle, and
``companion analyze`` of the ULogs and of the companion's CSVs of the same flight agree."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import uuid
from contextlib import redirect_stdout
from pathlib import Path

import pytest
from pyulog import ULog

from companion.flight.machine import State
from tests.swarm_fixtures import assert_ulog_and_csv_agree, swarm_run
from tests.workers import free_tcp_base


def analyze(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "companion", "analyze", "--json", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.timeout(300)
def test_ulogs_and_companion_logs_of_one_flight_agree(tmp_path: Path) -> None:
    cfg = tmp_path / "swarm.toml"
    cfg.write_text(f'[swarm]\nname = "u{uuid.uuid4().hex[:10]}"\n[zenoh]\n'
                   f"port_base = {free_tcp_base(17)}\n[flight]\nshutdown_timeout_s = 40.0\n")
    ulogs = tmp_path / "ulog"
    run = swarm_run(cfg, 2, tmp_path / "run", sitl_args=["--ulog-dir", str(ulogs)])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        run.wait_until(lambda: False, 2.0)  # flushed every second: readable while flying
        live = ULog(str(ulogs / "vehicle-1.ulg")).get_dataset("vehicle_status")
        assert live.data["nav_state"][-1] == 14  # OFFBOARD
        run.wait_until(lambda: False, 18.0)
        assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    assert codes == {1: 0, 2: 0}
    files = sorted(p.name for p in ulogs.iterdir())
    assert files == ["vehicle-1.ulg", "vehicle-2.ulg"]
    said = io.StringIO()
    with redirect_stdout(said):
        ulog = ULog(str(ulogs / "vehicle-2.ulg"))
    assert said.getvalue() == "" and not ulog.file_corruption
    nav = [int(v) for _, v in ulog.get_dataset("vehicle_status").list_value_changes("nav_state")]
    assert nav == [4, 17, 14, 18, 4], nav  # hold (disarmed), takeoff, offboard, land, disarmed

    csv = analyze(str(run.log_dir))
    px4 = analyze("--config", str(cfg), str(ulogs))
    print("csv:", json.dumps(csv), "\nulog:", json.dumps(px4))
    assert px4["agents"] == csv["agents"] == 2
    assert_ulog_and_csv_agree(csv, px4)
