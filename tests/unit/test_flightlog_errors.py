"""The flight log under bad conditions: a full disk while writing, malformed files to read."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.errors import FlightLogError
from companion.logs.flight_log import COLUMNS, FlightLogWriter, LogRow
from companion.logs.reading import read_flight_logs
from companion.testing.full_disk import FullDisk, put_on


def row(t_s: float, x_m: float = 0.5) -> LogRow[float]:
    r = LogRow(*([math.nan] * len(COLUMNS)))
    r.t_s, r.id, r.state, r.x_m = t_s, 1, "formation", x_m
    return r


def test_a_full_disk_stops_the_log_but_write_never_raises(tmp_path):
    w = FlightLogWriter(tmp_path / "agent-001.csv", {"agent_id": 1}, flush_s=0.0)
    assert w.failed is None
    w.write(row(1.0))
    put_on(w, FullDisk(room=2))
    for i in range(5):  # the third write fails; later ones are dropped silently
        w.write(row(2.0 + i))
    assert w.rows == 3
    assert w.failed is not None and "No space left on device" in w.failed
    assert str(tmp_path / "agent-001.csv") in w.failed
    w.close()  # never raises either
    w.close()


def test_a_failing_last_flush_at_close_is_recorded_not_raised(tmp_path):
    w = FlightLogWriter(tmp_path / "agent-001.csv", {"agent_id": 1}, flush_s=3600.0)
    disk = put_on(w, FullDisk(room=10))
    w.write(row(1.0))
    assert w.failed is None
    disk.full = True
    w.close()
    assert w.failed is not None and "No space left" in w.failed


def test_opening_an_unwritable_place_raises_oserror(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError):
        FlightLogWriter(blocker / "agent-001.csv", {"agent_id": 1})


def write_log(path: Path, *rows: list[str]) -> Path:
    w = FlightLogWriter(path, {"agent_id": 1})
    w.write(row(1.0))
    w.close()
    with path.open("a", encoding="utf-8") as f:
        for cells in rows:
            f.write(",".join(cells) + "\n")
    return path


def cells(t_s: str = "1.02", x_m: str = "0.25") -> list[str]:
    out = [""] * len(COLUMNS)
    out[COLUMNS.index("t_s")], out[COLUMNS.index("id")] = t_s, "1"
    out[COLUMNS.index("state")], out[COLUMNS.index("x_m")] = "formation", x_m
    return out


def test_a_non_numeric_cell_names_the_file_line_and_column(tmp_path):
    path = write_log(tmp_path / "agent-001.csv", cells(), cells(x_m="abc"))
    with pytest.raises(FlightLogError) as info:
        read_flight_logs(path)
    assert str(info.value) == f"{path}: line 5, column 11 (x_m): 'abc' is not a number"


def test_a_torn_last_line_is_skipped(tmp_path):
    path = write_log(tmp_path / "agent-001.csv", cells(), cells()[:7])
    assert len(read_flight_logs(path)) == 2


@pytest.mark.parametrize(
    ("first_line", "words"),
    [
        ('# flight-log/1 {"agent_id": "one"}', "line 1: bad metadata"),
        ("# flight-log/1 [1, 2]", "line 1: bad metadata"),
        ('# flight-log/1 {"agent_id": Infinity}', "line 1: bad metadata"),
        ("# flight-log/1 {nope", "line 1: bad metadata"),
        ("id,t_s", "not a flight-log/1 file"),
    ],
)
def test_a_bad_metadata_line_is_one_error(tmp_path, first_line, words):
    path = tmp_path / "agent-001.csv"
    path.write_text(first_line + "\n" + ",".join(COLUMNS) + "\n")
    with pytest.raises(FlightLogError, match=words):
        read_flight_logs(path)


def test_a_binary_file_is_one_error(tmp_path):
    path = tmp_path / "agent-001.csv"
    path.write_bytes(b"# flight-log/1 {}\n\xff\xfe\x00garbage")
    with pytest.raises(FlightLogError, match="not a text file"):
        read_flight_logs(path)


def test_a_bad_cell_outside_the_columns_kept_is_still_reported(tmp_path):
    bad = cells()
    bad[COLUMNS.index("vx_m_s")] = "abc"
    path = write_log(tmp_path / "agent-001.csv", cells(), bad)
    with pytest.raises(FlightLogError) as info:
        read_flight_logs(path, columns=("x_m",))
    assert "column 14 (vx_m_s): 'abc' is not a number" in str(info.value)


def test_only_the_columns_asked_for_are_kept_with_time_and_id(tmp_path):
    path = write_log(tmp_path / "agent-001.csv", cells(x_m="0.75"))
    log = read_flight_logs(path, columns=("x_m",))
    assert set(log.columns) == {"t_s", "id", "x_m"}
    assert log.columns["x_m"].tolist() == [0.5, 0.75]
