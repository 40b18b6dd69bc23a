"""The flight log: one CSV file per agent, written by ``companion sim`` and ``companion run``.

Format ``flight-log/1`` (documented in README.md, "Flight log format"):

* line 1: ``# flight-log/1 {json}`` — metadata: ``agent_id``, ``swarm``, ``curve``,
  ``radius_m``, ``k_phi``, ``phase_rate_rad_s``, ``rate_hz``, ``feedforward``, ``setpoint``,
  ``source`` (``sim`` or ``companion``), ``clock`` (``sim`` or ``unix``);
* line 2: the CSV header, :data:`COLUMNS`;
* then one row per control tick. Positions are local NED metres, velocities m/s, accelerations
  m/s²; phases radians in (−π, π]; ``lead_id``/``lag_id`` are −1 and their phases empty when the
  agent has no neighbour; ``latency_ms`` (position sample arrival → setpoint sent) is empty in
  simulation; ``saturated`` has bit 1 for acceleration and bit 2 for speed limiting.

The writer flushes at least once a second, so a crash loses at most about a second.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError

FORMAT = "flight-log/1"
COLUMNS: tuple[str, ...] = (
    "t_s", "id", "state", "phase_rad", "phase_rate_rad_s",
    "lead_id", "lead_phase_rad", "lag_id", "lag_phase_rad", "n_live",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
    "xd_m", "yd_m", "zd_m", "vxd_m_s", "vyd_m_s", "vzd_m_s",
    "ax_cmd_m_s2", "ay_cmd_m_s2", "az_cmd_m_s2", "saturated", "latency_ms",
)
TEXT_COLUMNS = frozenset({"state"})
INT_COLUMNS = frozenset({"id", "lead_id", "lag_id", "n_live", "saturated"})


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    if v is None:
        return ""
    f = float(v)
    if math.isnan(f):
        return ""
    if f.is_integer() and abs(f) < 1e15:
        return str(int(f))
    return f"{f:.6f}".rstrip("0").rstrip(".")  # µm, µs and µrad resolution, UNIX times too


class FlightLogWriter:
    """Append rows to one agent's log file; flushes every ``flush_s`` seconds and on close."""

    def __init__(self, path: str | Path, meta: dict[str, Any], flush_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", encoding="utf-8", newline="")
        self._f.write(f"# {FORMAT} {json.dumps(meta, sort_keys=True)}\n")
        self._f.write(",".join(COLUMNS) + "\n")
        self._flush_s = flush_s
        self._last_flush = time.monotonic()
        self.rows = 0

    def write(self, row: dict[str, Any]) -> None:
        """Write one row given as ``{column: value}``; missing columns are left empty."""
        self._f.write(",".join(_fmt(row.get(c)) for c in COLUMNS) + "\n")
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_s:
            self._f.flush()
            self._last_flush = now

    def write_columns(self, cols: dict[str, Any]) -> None:
        """Write many rows at once from ``{column: array}`` (the batch simulator's path)."""
        n = len(next(iter(cols.values())))
        buf = io.StringIO()
        fields = [cols.get(c) for c in COLUMNS]
        for i in range(n):
            buf.write(",".join("" if f is None else _fmt(f[i]) for f in fields))
            buf.write("\n")
        self._f.write(buf.getvalue())
        self.rows += n
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class FlightLog:
    """All rows of one or more agents' logs: ``columns[name]`` is a numpy array per column."""

    columns: dict[str, NDArray[Any]]
    meta: dict[int, dict[str, Any]]  # per agent id

    def __len__(self) -> int:
        return len(self.columns["t_s"])

    def agent_ids(self) -> list[int]:
        return sorted(int(i) for i in np.unique(self.columns["id"]))

    def select(self, mask: NDArray[np.bool_]) -> FlightLog:
        return FlightLog({k: v[mask] for k, v in self.columns.items()}, self.meta)


def _read_one(path: Path) -> tuple[dict[str, Any], list[list[str]]]:
    with path.open(encoding="utf-8", newline="") as f:
        first = f.readline()
        if not first.startswith(f"# {FORMAT}"):
            raise ConfigError(str(path), f"not a {FORMAT} file (first line {first[:40]!r})")
        try:
            meta = json.loads(first[len(FORMAT) + 2 :])
        except json.JSONDecodeError as exc:
            raise ConfigError(str(path), f"bad metadata line: {exc}") from None
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) != COLUMNS:
            raise ConfigError(str(path), "unexpected CSV header (not flight-log/1 columns)")
        rows = [r for r in reader if len(r) == len(COLUMNS)]  # a torn last line is skipped
    return meta, rows


def read_flight_logs(path: str | Path) -> FlightLog:
    """Read one log file, or every ``*.csv`` flight log in a directory."""
    p = Path(path)
    files = sorted(p.glob("*.csv")) if p.is_dir() else [p]
    if not files or not all(f.is_file() for f in files):
        raise ConfigError(str(p), "no flight log here (expected a .csv file or a folder of them)")
    metas: dict[int, dict[str, Any]] = {}
    all_rows: list[list[str]] = []
    for f in files:
        meta, rows = _read_one(f)
        metas[int(meta.get("agent_id", -1))] = meta
        all_rows.extend(rows)
    if not all_rows:
        raise ConfigError(str(p), "the flight log has no rows")
    cols: dict[str, NDArray[Any]] = {}
    for j, name in enumerate(COLUMNS):
        raw = [r[j] for r in all_rows]
        if name in TEXT_COLUMNS:
            cols[name] = np.array(raw, dtype=object)
        else:
            vals = np.array([float(x) if x else math.nan for x in raw], dtype=np.float64)
            cols[name] = vals
    order = np.lexsort((cols["id"], cols["t_s"]))
    return FlightLog({k: v[order] for k, v in cols.items()}, metas)
