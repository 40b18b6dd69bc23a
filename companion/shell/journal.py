"""The companion's log lines: Python's :mod:`logging`, one line per event in one format that
carries the drone id and its flight state::

    drone 3 [formation] info: joined the ring between 2 and 4

They go to standard output, flushed at every line (the demo and the tests read them as they
come). Under systemd (``JOURNAL_STREAM`` set: standard output is the journal) each line starts
with its syslog priority (``<6>`` info, ``<4>`` warning, …), which journald takes as the
entry's level and strips, so ``journalctl -p warning`` shows the warnings alone.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable

#: The companion's logger; every drone logs under ``companion.drone.<id>``.
LOGGER = "companion"
LEVELS = ("debug", "info", "warning", "error")
LINE_FORMAT = "drone %(drone_id)s [%(flight_state)s] %(levelname_lower)s: %(message)s"
_SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                    logging.CRITICAL: 2}


class _LineFormatter(logging.Formatter):
    def __init__(self, journal: bool) -> None:
        super().__init__(LINE_FORMAT)
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        record.levelname_lower = record.levelname.lower()
        for key in ("drone_id", "flight_state"):
            if not hasattr(record, key):
                setattr(record, key, "-")
        line = super().format(record)
        if self.journal:
            return f"<{_SYSLOG_PRIORITY.get(record.levelno, 6)}>{line}"
        return line


def configure(level: str = "info", stream: object = None) -> logging.Handler:
    """Send the companion's lines at ``level`` and above to ``stream`` (standard output) in the
    one format; once per process (a second call replaces the first handler)."""
    if level not in LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LEVELS)}, got {level!r}")
    handler = logging.StreamHandler(stream or sys.stdout)  # type: ignore[arg-type]
    handler.setFormatter(_LineFormatter(journal=bool(os.environ.get("JOURNAL_STREAM"))))
    logger = logging.getLogger(LOGGER)
    for old in list(logger.handlers):
        logger.removeHandler(old)
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    logger.propagate = False
    return handler


class DroneLog:
    """The ``say`` of one drone: ``say(text)`` logs ``text`` at info (``level=`` another), with
    the drone id and the flight state ``state_of()`` gives at that moment."""

    def __init__(self, drone_id: int, state_of: Callable[[], str] = lambda: "-") -> None:
        self.drone_id = drone_id
        self.state_of = state_of
        self.logger = logging.getLogger(f"{LOGGER}.drone.{drone_id}")
        if not logging.getLogger(LOGGER).handlers:
            configure()

    def __call__(self, text: str, level: int = logging.INFO) -> None:
        self.logger.log(level, text, extra={"drone_id": self.drone_id,
                                            "flight_state": self.state_of()})
