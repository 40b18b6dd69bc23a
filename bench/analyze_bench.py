"""``python -m bench analysis``: ``companion analyze`` time and peak memory on 10 drones ×
10 min of flight logs (50 rows/s, written by the batch simulator into a temporary folder).

The command runs as its own process; time is its wall time (start-up included), memory its
peak resident set (``VmHWM``), both as a user sees them."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.measure import Row, fmt

TARGET_S, TARGET_MB = 1.0, 150.0


def write_logs(out: Path, drones: int, minutes: float) -> int:
    """The batch simulator's logs of ``drones`` × ``minutes`` at 50 rows/s; bytes written."""
    from companion.analysis.batch_sim import simulate, write_sim_log
    from companion.config.load import load_config

    cfg = load_config(None, overrides={"sim": {"agents": drones, "duration_s": 60.0 * minutes,
                                               "log_rate_hz": 50.0}})
    log = simulate(cfg)
    assert log is not None
    return sum(p.stat().st_size for p in write_sim_log(log, out))


#: ``companion analyze`` that prints its own peak resident memory (VmHWM) last on stderr. Not
#: ``ru_maxrss`` from ``wait4``: Linux carries the forking parent's peak (this benchmark's,
#: large after the simulator) across ``exec`` into it.
ANALYZE = """
import sys
from companion.cli import main
rc = main(sys.argv[1:])
with open("/proc/self/status") as f:
    print(next(ln for ln in f if ln.startswith("VmHWM:")), file=sys.stderr, end="")
sys.exit(rc)
"""


def time_analyze(logs: Path) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of ``companion analyze LOGS --json``."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", ANALYZE, "analyze", str(logs), "--json"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"companion analyze exited {p.returncode}: {p.stderr[-300:]}")
    return wall, int(p.stderr.strip().splitlines()[-1].split()[1]) / 1024.0


def run(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    drones, minutes = (3, 0.5) if quick else (10, 10.0)
    with tempfile.TemporaryDirectory(prefix="bench-analyze-") as tmp:
        size = write_logs(Path(tmp), drones, minutes)
        runs = [time_analyze(Path(tmp)) for _ in range(1 if quick else 3)]
    wall = min(r[0] for r in runs)
    peak = max(r[1] for r in runs)
    tag = f"{drones} drones × {minutes:g} min, {size / 1e6:.0f} MB of CSV"
    data = {"drones": drones, "minutes": minutes, "csv_bytes": size, "wall_s_best": wall,
            "wall_s_runs": [r[0] for r in runs], "peak_rss_mb": peak}
    return data, [
        Row("analysis", f"companion analyze time ({tag}, best of {len(runs)})",
            fmt(wall, 2, " s"), f"≤ {TARGET_S:g} s", wall <= TARGET_S if not quick else None),
        Row("analysis", "companion analyze peak memory (max RSS)", fmt(peak, 0, " MB"),
            f"≤ {TARGET_MB:g} MB", peak <= TARGET_MB if not quick else None),
    ]


def main(argv: list[str] | None = None) -> int:
    from bench.report import print_rows

    ap = argparse.ArgumentParser(prog="python -m bench analysis", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="3 drones × 30 s (a smoke test)")
    _, rows = run(ap.parse_args(argv).quick)
    print_rows(rows)
    return 0
