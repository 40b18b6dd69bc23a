"""Intervals between events on the wall clock, in a fixed histogram (bounded memory).

The fleet keeps one for the offboard setpoints of all its vehicles: the setpoint stream's
jitter *as the vehicle sees it* (arrival times on the SITL's socket), reported in the exit
summary as ``setpoint_interval_ms`` (``python -m bench loop`` reads it).
"""

from __future__ import annotations

import math

BIN_MS = 0.1
TOP_MS = 200.0  # longer intervals (a pause: take-off, landing) are not part of the stream


class IntervalHistogram:
    """Intervals between consecutive :meth:`event` calls of each source (0.1 ms bins)."""

    def __init__(self) -> None:
        self.counts = [0] * int(TOP_MS / BIN_MS)
        self._last: dict[int, float] = {}
        self.n = 0
        self._sum = self._sum_sq = 0.0

    def event(self, source: int, t_s: float) -> None:
        last = self._last.get(source)
        self._last[source] = t_s
        if last is None:
            return
        ms = (t_s - last) * 1e3
        if 0.0 <= ms < TOP_MS:
            self.counts[int(ms / BIN_MS)] += 1
            self.n += 1
            self._sum += ms
            self._sum_sq += ms * ms

    def percentile_ms(self, q: float) -> float | None:
        """The ``q`` (0..100) percentile, to the bin's centre."""
        if self.n == 0:
            return None
        rank, seen = q / 100.0 * self.n, 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= rank and c:
                return round((i + 0.5) * BIN_MS, 3)
        return None

    def as_dict(self) -> dict[str, float | int | None]:
        if self.n == 0:
            return {"count": 0, "mean": None, "std": None, "median": None, "p99": None}
        mean = self._sum / self.n
        std = math.sqrt(max(0.0, self._sum_sq / self.n - mean * mean))
        return {"count": self.n, "mean": round(mean, 3), "std": round(std, 3),
                "median": self.percentile_ms(50.0), "p99": self.percentile_ms(99.0)}
