"""Neighbour-link benchmark: N companion-like processes on loopback, 50 Hz state, 2 Hz roster.

    .venv/bin/python -m bench zenoh --n 5 --seconds 10

Each agent process publishes its state at --rate Hz, its roster entry at --roster-hz, follows
its two ring neighbours, and measures one-way latency (sender time.time() in the state ->
receiver time.time() stamped in the Zenoh callback; one machine, one clock) for every new
sample it sees when it polls at its control rate, plus messages received per second.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

AGENT = r"""
import json, math, sys, time
sys.path.insert(0, sys.argv[7])
from companion.core.ring import ring_neighbours
from companion.link.wire import AgentState
from companion.link.zenoh_config import loopback_config
from companion.link.zenoh_link import ZenohNeighbourLink
base, swarm, i, n, seconds, out = (int(sys.argv[1]), sys.argv[2], int(sys.argv[3]),
                                   int(sys.argv[4]), float(sys.argv[5]), sys.argv[6])
rate, roster_hz = float(sys.argv[8]), float(sys.argv[9])
phases = {j: 2 * math.pi * j / n for j in range(n)}
link = ZenohNeighbourLink(loopback_config(i, base, span=max(n, 16)), swarm, i, clock=time.time)
try:
    t0 = time.monotonic()
    while len(link.live_ids()) < n:
        if time.monotonic() - t0 > 15: raise SystemExit("discovery timeout")
        time.sleep(0.01)
    lead, lag = ring_neighbours(i, phases[i], phases)
    link.set_neighbours(lead, lag)
    period = 1.0 / rate
    every = max(1, round(rate / roster_hz))
    lat, last_seq = [], {}
    warm, t_start = 2.0, time.monotonic()
    c0 = None
    k = 0
    nxt = time.monotonic()
    while True:
        now = time.monotonic()
        el = now - t_start
        if el >= warm and c0 is None:
            c0, tc0 = link.counters(), now
        if el >= warm + seconds:
            c1, tc1 = link.counters(), now
            break
        s = AgentState(i, k, time.time(), phases[i], 0.5, 3, n)
        link.publish_state(s)
        if k % every == 0:
            link.publish_roster(s)
        for j in (lead, lag):
            r = link.latest(j)
            if r is not None and last_seq.get(j) != r.state.seq:
                last_seq[j] = r.state.seq
                if c0 is not None:
                    lat.append(r.rx_mono_s - r.state.time_s)
        k += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    dt = tc1 - tc0
    res = {"id": i, "lat": lat, "rx_per_s": (c1.received - c0.received) / dt,
           "state_per_s": (c1.state_received - c0.state_received) / dt,
           "roster_per_s": (c1.roster_received - c0.roster_received) / dt,
           "senders": sorted(c1.state_from), "rejected": c1.rejected}
    with open(out, "w") as f: json.dump(res, f)
finally:
    link.close()
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench zenoh")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--roster-hz", type=float, default=2.0)
    a = ap.parse_args(argv)
    repo = str(Path(__file__).resolve().parent.parent)
    base = random.randrange(30000, 50000)
    swarm = f"b{uuid.uuid4().hex[:8]}"
    with tempfile.TemporaryDirectory() as d:
        procs = [
            subprocess.Popen([sys.executable, "-c", AGENT, str(base), swarm, str(i), str(a.n),
                              str(a.seconds), f"{d}/{i}.json", repo, str(a.rate),
                              str(a.roster_hz)])
            for i in range(a.n)
        ]
        try:
            for p in procs:
                p.wait(timeout=a.seconds + 40)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        res = []
        for i in range(a.n):
            with open(f"{d}/{i}.json", encoding="utf-8") as f:
                res.append(json.load(f))
    lat = sorted(x * 1e3 for r in res for x in r["lat"])
    p99 = lat[min(len(lat) - 1, math.ceil(0.99 * len(lat)) - 1)]
    rx = [r["rx_per_s"] for r in res]
    print(f"N={a.n} rate={a.rate} Hz roster={a.roster_hz} Hz window={a.seconds} s")
    print(f"one-way latency ms: n={len(lat)} median={statistics.median(lat):.3f} p99={p99:.3f} "
          f"max={lat[-1]:.3f}")
    print(f"received msgs/s per agent: mean={statistics.mean(rx):.1f} min={min(rx):.1f} "
          f"max={max(rx):.1f}  (state {statistics.mean(r['state_per_s'] for r in res):.1f}, "
          f"roster {statistics.mean(r['roster_per_s'] for r in res):.1f})")
    print("full-rate senders heard per agent:", {r["id"]: r["senders"] for r in res})
    print("rejected:", sum(r["rejected"] for r in res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
