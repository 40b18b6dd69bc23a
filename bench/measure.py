"""What every part of ``python -m bench`` shares: the machine, /proc readings, ports, a row of
the table."""

from __future__ import annotations

import datetime as dt
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

TICKS_S = os.sysconf("SC_CLK_TCK")
#: Every benchmark port is in here (SITL UDP below TCP_LO, Zenoh TCP from it). A run hands
#: each port out once (swarm_sitl.process): ``bench all``'s flights take over 500 Zenoh ports.
UDP_LO, TCP_LO, PORTS_HI = 23000, 24000, 26000
#: Before each part: wait until the machine is this idle over a second, this long at most.
QUIET_IDLE, QUIET_TIMEOUT_S = 0.9, 60.0


@dataclass(frozen=True)
class Row:
    """One line of the table: a figure, and the target it is held against (if any)."""

    part: str
    what: str
    value: str
    target: str = ""
    met: bool | None = None

    def as_dict(self) -> dict[str, object]:
        return {"part": self.part, "what": self.what, "value": self.value,
                "target": self.target, "met": self.met}


def machine() -> str:
    """CPU model, core count and Python version: quote it beside every figure."""
    model = platform.processor() or "cpu"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            model = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model}, {os.cpu_count()} cores, python {platform.python_version()}"


def now_utc() -> str:
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def load_average() -> tuple[float, float, float]:
    return os.getloadavg()


def idle_fraction(seconds: float = 1.0) -> float:
    """The share of the machine's CPU time that was idle over ``seconds`` (/proc/stat)."""
    def read() -> tuple[int, int]:
        with open("/proc/stat", encoding="utf-8") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return v[3] + v[4], sum(v[:8])  # idle + iowait, of user … steal

    (i0, t0) = read()
    time.sleep(seconds)
    (i1, t1) = read()
    return (i1 - i0) / (t1 - t0) if t1 > t0 else 1.0


def wait_quiet(min_idle: float = QUIET_IDLE, timeout_s: float = QUIET_TIMEOUT_S
               ) -> tuple[float, float]:
    """Wait until the machine is at least ``min_idle`` idle over a second (the last part's
    processes gone), ``timeout_s`` at most: (seconds waited, the last second's idle share)."""
    t0 = time.monotonic()
    idle = idle_fraction()
    while idle < min_idle and time.monotonic() - t0 < timeout_s:
        idle = idle_fraction()
    return time.monotonic() - t0, idle


def cpu_s(pid: int) -> float:
    """utime + stime of a process, in seconds, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_S


def rss_mb(pid: int) -> float:
    """Resident memory of a process (VmRSS), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def udp_base(n: int) -> int:
    from swarm_sitl.process import free_udp_base

    return free_udp_base(n, lo=UDP_LO, hi=TCP_LO)


def tcp_base(span: int) -> int:
    from swarm_sitl.process import free_tcp_base

    return free_tcp_base(span, lo=TCP_LO, hi=PORTS_HI)


def percentile(values: list[float], q: float) -> float:
    """The ``q`` (0..100) percentile by the nearest rank (NaN for no values)."""
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))]


def fmt(v: float | None, digits: int = 2, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v:.{digits}f}{unit}"
