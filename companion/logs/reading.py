"""Reading flight logs: the companion's ``flight-log/1`` CSVs (every cell checked, a torn last
row skipped, the newest run of a folder or the one named) and, through
:func:`read_flight`, PX4's ULogs (:mod:`companion.logs.ulog_reader`, imported only when asked).
"""

from __future__ import annotations

import csv
import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.errors import FlightLogError
from companion.logs.flight_log import COLUMNS, FORMAT, NAN, TEXT_COLUMNS, FlightLog
from companion.logs.runs import Run, choose, group_runs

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
    """One pyarrow chunk as a numpy array of its own (a copy: pyarrow's memory is freed).

    Read off the chunk's buffers: pyarrow's own conversions (``to_numpy``,
    ``compute.fill_null``) import pandas wherever it is installed, 50 MB of a 180 MB peak."""
    if hasattr(chunk, "dictionary"):  # the labels: one str object per label, not per row
        labels: NDArray[Any] = np.array(chunk.dictionary.to_pylist(), dtype=object)
        out: NDArray[Any] = labels[_values(chunk.indices, np.int32)]  # (never null here)
        return out
    floats: NDArray[Any] = _values(chunk, np.float64).copy()
    if chunk.null_count:  # nulls: NaN
        bits = np.unpackbits(np.frombuffer(chunk.buffers()[0], dtype=np.uint8),
                             bitorder="little")
        floats[bits[chunk.offset:chunk.offset + len(chunk)] == 0] = np.nan
    return floats


def _values(array: Any, dtype: type) -> NDArray[Any]:
    """The values buffer of a pyarrow array of fixed-width ``dtype``: a view, nulls unmasked."""
    n, offset = len(array), array.offset
    view: NDArray[Any] = np.frombuffer(array.buffers()[1], dtype=dtype, count=offset + n)
    return view[offset:]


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
    CSVs only ``columns`` if given (:func:`~companion.logs.reading.read_flight_logs`).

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
