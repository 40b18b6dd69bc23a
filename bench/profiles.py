"""``python -m bench profiles``: what the ``mtls`` profile costs against ``none``, side by side.

For each profile: the bundled SITL and N companions (default 5) on loopback, as the demo flies
them; once all are in formation, the CPU of every companion process is sampled from
``/proc/<pid>/stat`` for ``--seconds`` (user + system time over wall time, % of one core), then
the swarm lands and the flight logs give the sample→setpoint latency (median, p99). Prints a
table and writes JSON (``--json PATH``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import uuid
from pathlib import Path

from bench.measure import cpu_s
from companion.commands.demo import secure_demo_config
from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from swarm_sitl.process import free_tcp_base


def fly(profile: str, drones: int, seconds: float, work: Path) -> dict[str, float]:
    base = work / f"base-{profile}.toml"
    base.write_text(f'[swarm]\nname = "b{uuid.uuid4().hex[:8]}"\n'
                    f"[zenoh]\nport_base = {free_tcp_base(17)}\n")
    out = work / profile
    cfg = secure_demo_config(base, drones, out) if profile == "mtls" else base
    run = SwarmRun(cfg, drones, out)
    try:
        run.start()
        if not run.wait_until(lambda: run.all_in(State.FORMATION), 120.0):
            raise SystemExit(f"{profile}: the swarm did not form: {run.progress_line()}")
        time.sleep(5.0)  # settle
        pids = [p.pid for p in run.procs.values()]
        c0, t0 = [cpu_s(p) for p in pids], time.monotonic()
        time.sleep(seconds)
        c1, t1 = [cpu_s(p) for p in pids], time.monotonic()
        run.command("land")
        run.wait_exit(90.0)
    finally:
        run.stop()
    s = run.summary()
    per = [100.0 * (b - a) / (t1 - t0) for a, b in zip(c0, c1, strict=True)]
    return {"cpu_pct_median": statistics.median(per), "cpu_pct_max": max(per),
            "latency_ms_median": s.latency_ms_median or float("nan"),
            "latency_ms_p99": s.latency_ms_p99 or float("nan"),
            "final_spacing_error_pct": s.final_spacing_error_pct or float("nan")}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench profiles", description=__doc__)
    ap.add_argument("--drones", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0, help="CPU sampling window")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        results = {p: fly(p, args.drones, args.seconds, Path(tmp)) for p in ("none", "mtls")}
    print(f"{args.drones} drones, CPU over {args.seconds:g} s of formation (% of one core per "
          "companion), latency from the flight logs")
    print(f"{'profile':8} {'CPU median':>11} {'CPU max':>8} {'lat. median':>12} {'lat. p99':>9}")
    for p, r in results.items():
        print(f"{p:8} {r['cpu_pct_median']:10.1f}% {r['cpu_pct_max']:7.1f}% "
              f"{r['latency_ms_median']:9.2f} ms {r['latency_ms_p99']:6.2f} ms")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0
