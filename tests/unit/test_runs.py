"""Logs are never overwritten; a folder of them holds runs, and analyze takes the newest."""

from __future__ import annotations

import math
from pathlib import Path

from companion.cli import main
from companion.config.load import parse_config
from companion.logs.flight_log import COLUMNS, FlightLogWriter, LogRow
from companion.logs.reading import list_runs, read_flight_logs
from companion.logs.runs import log_path


def write(path: Path, agent: int, t0: float, n: int = 50) -> None:
    with FlightLogWriter(path, {"agent_id": agent}) as w:
        for k in range(n):
            r = LogRow(*([math.nan] * len(COLUMNS)))
            r.t_s, r.id, r.state, r.x_m = t0 + 0.1 * k, agent, "formation", float(agent)
            w.write(r)


def test_a_restart_writes_a_new_file_beside_the_old_one(tmp_path):
    cfg = parse_config({})
    first = log_path(cfg, 3, tmp_path)
    first.write_text("the crash log")
    second = log_path(cfg, 3, tmp_path)
    assert second != first and second.name.startswith("agent-003-")
    assert first.read_text() == "the crash log"


def test_runs_are_grouped_by_time_and_the_newest_is_analysed(tmp_path, capsys):
    write(tmp_path / "agent-001-a.csv", 1, 1.7e9)
    write(tmp_path / "agent-002-a.csv", 2, 1.7e9 + 0.05)
    write(tmp_path / "agent-002-b.csv", 2, 1.7e9 + 4.0)  # drone 2 restarted mid-flight
    write(tmp_path / "agent-001-c.csv", 1, 1.7e9 + 3600.0)  # an hour later: another flight
    runs = list_runs(tmp_path)
    assert [len(r.files) for r in runs] == [3, 1]
    assert runs[0].name == "run-20231114-221320"
    newest = read_flight_logs(tmp_path)
    assert newest.agent_ids() == [1]
    first = read_flight_logs(tmp_path, run=runs[0].name)
    assert first.agent_ids() == [1, 2] and len(first) == 150
    assert main(["analyze", str(tmp_path), "--list-runs"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("run-20231114-221320  3 files") and len(out) == 2
    assert main(["analyze", str(tmp_path), "--run", "run-nope"]) == 2
    assert "no run 'run-nope' here" in capsys.readouterr().err
