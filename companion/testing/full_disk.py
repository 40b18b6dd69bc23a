"""A disk that fills up: a stand-in for a flight log's file that fails like ENOSPC.

    disk = put_on(writer, FullDisk(room=100))   # 100 writes fit, then "No space left"
    disk.full = True                            # or: full from now on
"""

from __future__ import annotations

import errno

from companion.logs.flight_log import FlightLogWriter


class FullDisk:
    """A text file object that takes ``room`` writes, then raises ``OSError(ENOSPC)``; once
    full (or told ``full = True``), flushing and closing fail too, as on a real full disk."""

    def __init__(self, room: int = 1_000_000_000) -> None:
        self.room, self.writes = room, 0
        self.full = self.closed = False

    @staticmethod
    def _error() -> OSError:
        return OSError(errno.ENOSPC, "No space left on device")

    def write(self, text: str) -> int:
        if self.full or self.writes >= self.room:
            self.full = True
            raise self._error()
        self.writes += 1
        return len(text)

    def flush(self) -> None:
        if self.full:
            raise self._error()

    def close(self) -> None:
        self.flush()  # like io: close flushes first, and raises if that fails
        self.closed = True


def put_on(writer: FlightLogWriter, disk: FullDisk) -> FullDisk:
    """Let ``writer`` write to ``disk`` from now on (its real file is closed first)."""
    writer._f.close()
    writer._f = disk  # type: ignore[assignment]
    return disk
