"""The flight log: one CSV file per agent, written by ``companion sim`` and ``companion run``.

Format ``flight-log/1`` (documented in README.md, "Flight log format"):

* line 1: ``# flight-log/1 {json}`` — metadata: ``agent_id``, ``swarm``, ``curve``,
  ``radius_m``, ``k_phi``, ``phase_rate_rad_s``, ``rate_hz``, ``feedforward``, ``setpoint``,
  ``source`` (``sim`` or ``companion``), ``clock`` (``sim`` or ``unix``);
* line 2: the CSV header, :data:`COLUMNS`;
* then one row per control tick. Positions are local NED metres, velocities m/s, accelerations
  m/s²; phases radians in (−π, π]; ``lead_id``/``lag_id`` are −1 and their phases empty when the
  agent has no neighbour; ``latency_ms`` (position sample arrival → setpoint sent) is empty in
  simulation; ``saturated`` has bit 1 for acceleration and bit 2 for speed limiting, bit 4
  for the separation guard's approach caps.

The writer flushes at least once a second, so a crash loses at most about a second. Opening
it raises ``OSError`` (the caller names the setting); after that :meth:`FlightLogWriter.write`
never raises: on the first write error (disk full, device gone) it stops logging and keeps the
reason in ``failed``, so a full disk never ends a flight.

The reader refuses a malformed file with :class:`FlightLogError` naming the file, the line and
the column (a cell that is not a number): a corrupt log is reported, not silently analysed
without its bad rows. Only a torn row (fewer or more cells than columns, as a crash leaves the
last line) is skipped.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from companion.config.schema import SwarmConfig

FORMAT = "flight-log/1"
NAN = math.nan

V = TypeVar("V")


@dataclass(slots=True)
class LogRow(Generic[V]):
    """One row of the flight log, the schema in one place (its fields are :data:`COLUMNS`).

    ``V`` is ``float`` for one drone's tick (:mod:`companion.drone`) and a numpy array of all
    agents for the batch simulator (:mod:`companion.analysis.batch_sim`); NaN is written as an
    empty cell.
    """

    t_s: V
    id: V
    state: Any  # a label, or an object array of labels
    phase_rad: V
    phase_rate_rad_s: V
    lead_id: V  # −1: no neighbour
    lead_phase_rad: V
    lag_id: V
    lag_phase_rad: V
    n_live: V
    x_m: V
    y_m: V
    z_m: V
    vx_m_s: V
    vy_m_s: V
    vz_m_s: V
    xd_m: V
    yd_m: V
    zd_m: V
    vxd_m_s: V
    vyd_m_s: V
    vzd_m_s: V
    ax_cmd_m_s2: V
    ay_cmd_m_s2: V
    az_cmd_m_s2: V
    saturated: V
    latency_ms: V

    def values(self) -> tuple[Any, ...]:
        """The cells in :data:`COLUMNS` order."""
        return tuple(getattr(self, c) for c in COLUMNS)


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(LogRow))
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


def log_meta(cfg: SwarmConfig, source: str) -> dict[str, Any]:
    """The metadata line every flight log starts with (``source``: ``sim`` or ``companion``)."""
    return {
        "swarm": cfg.swarm.name, "curve": cfg.curve.type, "radius_m": cfg.curve.radius_m,
        "k_phi": cfg.control.k_phi, "phase_rate_rad_s": cfg.control.phase_rate_rad_s,
        "rate_hz": cfg.control.rate_hz, "feedforward": cfg.control.feedforward,
        "setpoint": cfg.control.setpoint, "source": source,
        "clock": "sim" if source == "sim" else "unix",
    }


class FlightLogWriter:
    """Append rows to one agent's log file; flushes every ``flush_s`` seconds and on close.

    The constructor raises ``OSError`` if the file cannot be created and written. Later write
    errors are not raised: logging stops and ``failed`` says why (``None`` while all is well).
    """

    def __init__(self, path: str | Path, meta: dict[str, Any], flush_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", encoding="utf-8", newline="")
        try:
            self._f.write(f"# {FORMAT} {json.dumps(meta, sort_keys=True)}\n")
            self._f.write(",".join(COLUMNS) + "\n")
            self._f.flush()  # a full disk shows now, before anything flies
        except OSError:
            self._close_quietly()
            raise
        self._flush_s = flush_s
        self._last_flush = time.monotonic()
        self.rows = 0
        self.failed: str | None = None

    def write(self, row: LogRow[float]) -> None:
        """Write one row; never raises (see ``failed``)."""
        if self.failed is not None:
            return
        try:
            self._f.write(",".join(_fmt(v) for v in row.values()) + "\n")
            now = time.monotonic()
            if now - self._last_flush >= self._flush_s:
                self._f.flush()
                self._last_flush = now
        except OSError as exc:
            self._stop(exc)
            return
        self.rows += 1

    def _stop(self, exc: OSError) -> None:
        if self.failed is None:
            self.failed = f"cannot write {self.path}: {exc.strerror or exc}"
        self._close_quietly()

    def _close_quietly(self) -> None:
        with contextlib.suppress(OSError):  # the buffered rows are lost; ``failed`` says so
            self._f.close()

    def write_columns(self, cols: dict[str, Any]) -> None:
        """Write many rows at once from ``{column: array}`` (the batch simulator's path)."""
        n = len(next(iter(cols.values())))
        buf = io.StringIO()
        cells = [cols.get(c) for c in COLUMNS]
        for i in range(n):
            buf.write(",".join("" if f is None else _fmt(f[i]) for f in cells))
            buf.write("\n")
        self._f.write(buf.getvalue())
        self.rows += n
        self._f.flush()

    def close(self) -> None:
        """Flush and close; a write error here also ends in ``failed``, never raised."""
        if not self._f.closed:
            try:
                self._f.flush()
            except OSError as exc:
                self._stop(exc)
            self._close_quietly()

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
        import numpy as np  # (the writer, on the run path, needs none)

        return sorted(int(i) for i in np.unique(self.columns["id"]))

    def select(self, mask: NDArray[np.bool_]) -> FlightLog:
        return FlightLog({k: v[mask] for k, v in self.columns.items()}, self.meta)
