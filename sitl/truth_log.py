"""The fleet's ground-truth log: a CSV of every vehicle's true state in the shared frame.

The file starts with a ``#`` line naming the frame and its home, then the header
(:data:`TRUTH_COLUMNS`), then one row per vehicle per sample (the fleet samples at
``truth_hz``). On close a ``# summary {json}`` line ends it, and the same summary is written
beside it as ``<path>.summary.json``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .modes import State
from .vehicle import Vehicle

TRUTH_COLUMNS = (
    "t_s", "sysid", "mode", "armed", "landed", "n_m", "e_m", "d_m", "vn_m_s", "ve_m_s",
    "vd_m_s", "an_m_s2", "ae_m_s2", "ad_m_s2", "yaw_rad",
)


class TruthLog:
    """An open ground-truth CSV at ``path`` (``home``: lat/lon/alt of the shared origin)."""

    def __init__(self, path: str | Path, home: tuple[float, float, float]) -> None:
        self.path = path
        self._file = open(path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._writer = csv.writer(self._file)
        self._file.write(f"# sitl ground truth: shared local NED frame, home={home}\n")
        self._writer.writerow(TRUTH_COLUMNS)

    def rows(self, t: float, vehicles: Iterable[Vehicle]) -> None:
        """One row per vehicle at time ``t`` (seconds since the fleet became ready)."""
        w = self._writer
        for v in vehicles:
            b = v.body
            w.writerow((
                f"{t:.3f}", v.sysid, v.state.value, int(v.state is not State.DISARMED),
                int(b.landed), *(f"{x:.4f}" for x in (*b.pos, *b.vel, *b.acc, b.yaw_rad)),
            ))

    def close(self, summary: dict[str, Any]) -> None:
        """End the log with ``summary`` and write it beside the log as JSON."""
        self._file.write("# summary " + json.dumps(summary) + "\n")
        self._file.close()
        with open(str(self.path) + ".summary.json", "w") as f:
            json.dump(summary, f, indent=2)
