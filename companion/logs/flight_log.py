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
import csv
import functools
import io
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from companion.errors import FlightLogError
from companion.logs.runs import Run, choose, group_runs

if TYPE_CHECKING:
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
        return sorted(int(i) for i in np.unique(self.columns["id"]))

    def select(self, mask: NDArray[np.bool_]) -> FlightLog:
        return FlightLog({k: v[mask] for k, v in self.columns.items()}, self.meta)


_NUMERIC = tuple(j for j, c in enumerate(COLUMNS) if c not in TEXT_COLUMNS)

#: One file's data: each column as a numpy array (numeric ones float64, empty cell NaN).
Columns = dict[str, NDArray[Any]]


def _meta(path: Path, first: str) -> dict[str, Any]:
    """The metadata of line 1, with an integer ``agent_id`` (−1 when absent)."""
    if not first.startswith(f"# {FORMAT}"):
        raise FlightLogError(str(path), f"not a {FORMAT} file (first line {first[:40]!r})")
    try:
        meta = json.loads(first[len(FORMAT) + 2 :])
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
        meta["agent_id"] = int(meta.get("agent_id", -1))
    except (ValueError, TypeError, OverflowError) as exc:  # JSONDecodeError: a ValueError
        raise FlightLogError(str(path), f"line 1: bad metadata: {exc}") from None
    return meta


def _check_header(path: Path, header: list[str] | None) -> None:
    if header is None or tuple(header) != COLUMNS:
        raise FlightLogError(str(path), "unexpected CSV header (not flight-log/1 columns)")


def _rows(path: Path, reader: Any) -> list[list[Any]]:
    """The data rows, numeric cells as floats (empty: NaN); a torn row is skipped."""
    rows = []
    for r in reader:
        if len(r) != len(COLUMNS):  # a torn row (the last line after a crash)
            continue
        for j in _NUMERIC:
            try:
                r[j] = float(r[j]) if r[j] else NAN
            except ValueError:
                raise FlightLogError(str(path), f"line {reader.line_num + 1}, column {j + 1} "
                                     f"({COLUMNS[j]}): {r[j][:40]!r} is not a number") from None
        rows.append(r)
    return rows


def _columns(rows: list[list[Any]]) -> Columns:
    return {name: np.array([r[j] for r in rows],
                           dtype=object if name in TEXT_COLUMNS else np.float64)
            for j, name in enumerate(COLUMNS)}


def _read_one_slowly(path: Path) -> tuple[dict[str, Any], Columns]:
    """The reference reader, a Python loop over cells: it names the line and column of a bad
    cell. :func:`_read_one` falls back to it whenever the fast reader refuses a file."""
    try:
        with path.open(encoding="utf-8", newline="") as f:
            meta = _meta(path, f.readline())
            reader = csv.reader(f)
            _check_header(path, next(reader, None))
            return meta, _columns(_rows(path, reader))
    except UnicodeDecodeError as exc:
        raise FlightLogError(str(path), f"not a text file ({exc.reason})") from None
    except csv.Error as exc:
        raise FlightLogError(str(path), f"malformed CSV: {exc}") from None
    except OSError as exc:
        raise FlightLogError(str(path), f"cannot read: {exc.strerror or exc}") from None


def _read_one(path: Path, names: tuple[str, ...] = COLUMNS) -> tuple[dict[str, Any], Columns]:
    """One file through pyarrow's CSV reader (C++, ~50× the Python loop); any file it refuses
    (a bad cell, bad UTF-8, no rows) is read again by :func:`_read_one_slowly`, which reports the
    error exactly or reads what pyarrow would not, so both give the same result."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FlightLogError(str(path), f"cannot read: {exc.strerror or exc}") from None
    try:
        first_end = data.index(b"\n") + 1
        body = data.index(b"\n", first_end) + 1
        meta = _meta(path, data[:first_end].decode("utf-8"))
        _check_header(path, next(csv.reader([data[first_end:body].decode("utf-8")]), None))
        table = pacsv.read_csv(
            pa.BufferReader(pa.py_buffer(data)[body:]),
            read_options=pacsv.ReadOptions(column_names=list(COLUMNS), use_threads=False),
            convert_options=pacsv.ConvertOptions(column_types=_arrow_types(), null_values=[""],
                                                 strings_can_be_null=False),
            parse_options=pacsv.ParseOptions(invalid_row_handler=_skip_torn_row))
    except (ValueError, pa.ArrowException):  # UnicodeDecodeError is a ValueError
        return _subset(_read_one_slowly(path), names)
    del data
    if table.num_rows == 0:
        return _subset(_read_one_slowly(path), names)
    # Every column was converted (a bad cell anywhere is reported); only ``names`` are copied,
    # chunk by chunk into numpy's memory, so pyarrow's pool holds one file at a time.
    cols = {name: np.concatenate([_numpy(c) for c in table.column(name).chunks])
            for name in names}
    return meta, cols


def _subset(read: tuple[dict[str, Any], Columns], names: tuple[str, ...]
            ) -> tuple[dict[str, Any], Columns]:
    return read[0], {n: read[1][n] for n in names}


def _numpy(chunk: Any) -> NDArray[Any]:
    """One pyarrow chunk as a numpy array of its own (a copy: pyarrow's memory is freed)."""
    if hasattr(chunk, "dictionary"):  # the labels: one str object per label, not per row
        labels: NDArray[Any] = np.array(chunk.dictionary.to_pylist(), dtype=object)
        out: NDArray[Any] = labels[chunk.indices.to_numpy()]
        return out
    return np.array(chunk.to_numpy(zero_copy_only=False), dtype=np.float64)  # nulls: NaN


def _skip_torn_row(_row: Any) -> str:
    return "skip"  # fewer or more cells than columns: the last line after a crash


@functools.cache
def _arrow_types() -> dict[str, Any]:
    """The column types (pyarrow is imported on the first read, not with this module)."""
    import pyarrow as pa

    return {c: pa.dictionary(pa.int32(), pa.string()) if c in TEXT_COLUMNS else pa.float64()
            for c in COLUMNS}


def _spans(read: dict[Path, tuple[dict[str, Any], Columns]]) -> list[tuple[Path, float, float]]:
    """``(file, first t_s, last t_s)`` of every file with rows."""
    out = []
    for path, (_, cols) in read.items():
        t = cols["t_s"][~np.isnan(cols["t_s"])]
        if len(t):
            out.append((path, float(t.min()), float(t.max())))
    return out


def list_runs(path: str | Path) -> list[Run]:
    """The runs in a folder of logs (or the one file), oldest first (:mod:`companion.logs.runs`)."""
    return group_runs(_spans(_read_all(Path(path))))


def _read_all(p: Path, names: tuple[str, ...] = COLUMNS
              ) -> dict[Path, tuple[dict[str, Any], Columns]]:
    files = sorted(p.glob("*.csv")) if p.is_dir() else [p]
    if not files or not all(f.is_file() for f in files):
        raise FlightLogError(str(p), "no flight log here (expected a .csv file or a folder of "
                             "them)")
    return {f: _read_one(f, names) for f in files}


def read_flight_logs(path: str | Path, run: str | None = None,
                     columns: Sequence[str] | None = None) -> FlightLog:
    """Read one log file, or the newest run (or the run named ``run``) of a directory's logs;
    only ``columns`` are kept (default: all; ``t_s`` and ``id`` always; every cell is checked
    all the same) — ``analyze`` keeps the ones it needs, half the memory."""
    p = Path(path)
    names = COLUMNS if columns is None else tuple(
        c for c in COLUMNS if c in {"t_s", "id", *columns})
    unknown = set(columns or ()) - set(COLUMNS)
    if unknown:
        raise ValueError(f"not flight-log columns: {sorted(unknown)}")
    read = _read_all(p, names)
    chosen = choose(group_runs(_spans(read)), run, str(p))
    metas = {read[f][0]["agent_id"]: read[f][0] for f in chosen.files}
    parts = [read[f][1] for f in chosen.files]
    del read
    cols: Columns = {}
    for name in names:  # column by column, each file's part freed once copied: low peak memory
        cols[name] = np.concatenate([part.pop(name) for part in parts])
    order = np.lexsort((cols["id"], cols["t_s"]))
    for name in names:
        cols[name] = cols[name][order]
    return FlightLog(cols, metas)


def read_flight(path: str | Path, source: str = "auto", config: Path | None = None,
                ulog_ids: dict[str, int] | None = None, run: str | None = None,
                columns: Sequence[str] | None = None) -> FlightLog:
    """The flight log at ``path`` from the companion's CSVs or PX4 ULogs (``source``); of the
    CSVs only ``columns`` if given (:func:`~companion.logs.flight_log.read_flight_logs`).

    ``auto``: a ``.ulg`` file, or a folder without any ``.csv`` but with ``.ulg`` files, is read
    as ULogs; anything else as the companion's CSV flight logs.
    """
    p = Path(path)
    if source == "auto":
        is_ulog = p.suffix.lower() == ".ulg" if not p.is_dir() else (
            not any(p.glob("*.csv")) and any(p.glob("*.ulg")))
        source = "ulog" if is_ulog else "csv"
    if source == "csv":
        return read_flight_logs(p, run, columns)  # the newest run, or the one named (runs.py)
    from companion.logs.ulog_reader import read_ulogs  # PX4's format: its reader only when asked

    return read_ulogs(p, config, ulog_ids)
