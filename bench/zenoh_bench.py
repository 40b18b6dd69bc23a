"""Neighbour-link benchmark: N companion-like processes on loopback, 50 Hz state, 2 Hz roster.

    .venv/bin/python -m bench zenoh --n 5 --seconds 10 [--topology mesh|router]

``--topology mesh`` (default): the loopback peer mesh; ``router``: every agent a client of one
``companion router`` session on loopback (the recipe of ``zenoh.topology = "router"``), whose
CPU is measured too. ``--crossover`` measures both at N = 3, 10, 20, 30 and prints the N from
which the router's total is the smaller.

Each agent process publishes its state at --rate Hz, its roster entry at --roster-hz, follows
its two ring neighbours, and measures one-way latency (sender time.time() in the state ->
receiver time.time() stamped in the Zenoh callback; one machine, one clock) for every new
sample it sees when it polls at its control rate, plus messages received per second.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path
from typing import Any

from bench.measure import Row, fmt, percentile, tcp_base

AGENT = r"""
import json, math, sys, time
sys.path.insert(0, sys.argv[7])
from companion.law.ring import ring_neighbours
from companion.link.swarm.wire import AgentState
from companion.link.swarm.zenoh_config import loopback_client_config, loopback_config
from companion.link.swarm.zenoh_link import ZenohNeighbourLink
base, swarm, i, n, seconds, out = (int(sys.argv[1]), sys.argv[2], int(sys.argv[3]),
                                   int(sys.argv[4]), float(sys.argv[5]), sys.argv[6])
rate, roster_hz, topology = float(sys.argv[8]), float(sys.argv[9]), sys.argv[10]
phases = {j: 2 * math.pi * j / n for j in range(n)}
session = (loopback_client_config(i, base - 1) if topology == "router"
           else loopback_config(i, base, span=max(n, 16)))
link = ZenohNeighbourLink(session, swarm, i, clock=time.time)
try:
    t0 = time.monotonic()
    while len(link.live_ids()) < n:
        if time.monotonic() - t0 > 20 + n: raise SystemExit("discovery timeout")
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
            c0, tc0, cpu0 = link.counters(), now, time.process_time()
            open(out + ".start", "w").close()  # the router's window starts with the last one
        if el >= warm + seconds:
            c1, tc1, cpu1 = link.counters(), now, time.process_time()
            break
        s = AgentState(agent_id=i, seq=k, time_s=time.time(), phase_rad=phases[i],
                       phase_rate_rad_s=0.5, flight_state=3, n_live=n)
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
           "cpu_pct": 100.0 * (cpu1 - cpu0) / dt,
           "state_per_s": (c1.state_received - c0.state_received) / dt,
           "roster_per_s": (c1.roster_received - c0.roster_received) / dt,
           "senders": sorted(c1.state_from), "rejected": c1.rejected}
    with open(out, "w") as f: json.dump(res, f)
finally:
    link.close()
"""


# The router: one session of the loopback recipe's router, until its stdin closes; each line
# it reads, it answers with its CPU seconds so far ("cpu <s>").
ROUTER = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
import zenoh
from companion.link.swarm.zenoh_config import loopback_router_config
s = zenoh.open(zenoh.Config.from_json5(loopback_router_config(0, int(sys.argv[1]))))
print("ready", flush=True)
for line in sys.stdin:
    print("cpu", time.process_time(), flush=True)
s.close()
"""

NS = (3, 10, 20, 30)
TOPOLOGIES = ("mesh", "router")


def measure(n: int, seconds: float, rate: float = 50.0, roster_hz: float = 2.0,
            topology: str = "mesh") -> dict[str, Any]:
    """N agent processes for ``seconds`` (after a 2 s warm-up): latency and message rates; with
    ``topology = "router"`` all of them clients of one router process, its CPU measured."""
    repo = str(Path(__file__).resolve().parent.parent)
    base = tcp_base(max(n, 16) + 1) + 1  # base - 1: the router's port (loopback recipe)
    swarm = f"b{uuid.uuid4().hex[:8]}"
    router = None
    if topology == "router":
        router = subprocess.Popen([sys.executable, "-c", ROUTER, str(base - 1), repo],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert router.stdout is not None and router.stdin is not None
        if router.stdout.readline().strip() != "ready":
            raise RuntimeError("the bench's router did not start")
    router_cpu_pct = None
    with tempfile.TemporaryDirectory() as d:
        procs = [
            subprocess.Popen([sys.executable, "-c", AGENT, str(base), swarm, str(i), str(n),
                              str(seconds), f"{d}/{i}.json", repo, str(rate), str(roster_hz),
                              topology])
            for i in range(n)
        ]
        try:
            if router is not None:
                router_cpu_pct = _router_window(router, d, n, seconds + 60 + n)
            for p in procs:
                p.wait(timeout=seconds + 60 + n)
        finally:
            for p in [*procs, *([router] if router is not None else [])]:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        res = []
        for i in range(n):
            with contextlib.suppress(OSError):  # an agent that failed (it said why) is missing
                res.append(json.loads(Path(f"{d}/{i}.json").read_text(encoding="utf-8")))
    if not res:
        raise RuntimeError(f"N = {n}: no agent measured anything")
    out = {**summarize(n, rate, roster_hz, seconds, res), "agents_measured": len(res),
           "topology": topology, "router_cpu_pct": router_cpu_pct}
    out["total_cpu_pct"] = out["cpu_pct_median"] * n + (out["router_cpu_pct"] or 0.0)
    return out


def _router_window(router: subprocess.Popen[str], d: str, n: int, timeout_s: float
                   ) -> float | None:
    """The router's CPU (% of a core) from the moment every agent has started its measurement
    window to the moment the first has ended it (``None``: an agent never started it)."""
    import time

    assert router.stdin is not None and router.stdout is not None
    end = time.monotonic() + timeout_s

    def mark() -> tuple[float, float]:
        assert router.stdin is not None and router.stdout is not None
        router.stdin.write("\n")
        router.stdin.flush()
        return float(router.stdout.readline().split()[1]), time.monotonic()

    marks = []
    for done in (lambda: len(list(Path(d).glob("*.start"))) == n,
                 lambda: any(Path(d).glob("*.json"))):
        while not done():
            if time.monotonic() > end:
                return None
            time.sleep(0.02)
        marks.append(mark())
    (c0, t0), (c1, t1) = marks
    return 100.0 * (c1 - c0) / max(t1 - t0, 1e-3)


def summarize(n: int, rate: float, roster_hz: float, seconds: float,
              res: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of one measurement from each agent's result (``lat`` in seconds)."""
    lat = sorted(x * 1e3 for r in res for x in r["lat"])
    rx = [r["rx_per_s"] for r in res]
    return {"n": n, "rate_hz": rate, "roster_hz": roster_hz, "window_s": seconds,
            "samples": len(lat), "latency_ms_median": statistics.median(lat) if lat else None,
            "latency_ms_p99": percentile(lat, 99.0) if lat else None,
            "latency_ms_max": lat[-1] if lat else None,
            "rx_per_s_mean": statistics.mean(rx), "rx_per_s_min": min(rx),
            "rx_per_s_max": max(rx),
            "state_per_s_mean": statistics.mean(r["state_per_s"] for r in res),
            "roster_per_s_mean": statistics.mean(r["roster_per_s"] for r in res),
            "cpu_pct_median": statistics.median(r["cpu_pct"] for r in res),
            "senders": {r["id"]: r["senders"] for r in res},
            "rejected": sum(r["rejected"] for r in res)}


def crossover_n(mesh: dict[int, float], router: dict[int, float]) -> float | None:
    """The swarm size from which the router's total CPU is below the mesh's, linearly
    interpolated between measured sizes (the smallest measured if the router is cheaper
    there already; ``None`` if it never is)."""
    ns = sorted(set(mesh) & set(router))
    gain = [mesh[n] - router[n] for n in ns]
    if not ns or gain[0] > 0:
        return float(ns[0]) if ns else None
    for k in range(1, len(ns)):
        if gain[k] > 0:
            return ns[k - 1] + (ns[k] - ns[k - 1]) * (-gain[k - 1]) / (gain[k] - gain[k - 1])
    return None


def link_rows(results: list[dict[str, Any]]) -> list[Row]:
    """One row per measured topology and N, then the crossover."""
    rows = [Row("link", f"{r.get('topology', 'mesh')} N = {r['n']}: one-way state latency, "
                "msgs received per drone, CPU",
                f"median {fmt(r['latency_ms_median'], 2)} ms, p99 {fmt(r['latency_ms_p99'], 2)}"
                f" ms; {r['rx_per_s_mean']:.0f}/s (state {r['state_per_s_mean']:.0f}, roster "
                f"{r['roster_per_s_mean']:.0f}); {r['cpu_pct_median']:.1f} % of a core per "
                "drone" + (f" + router {r['router_cpu_pct']:.1f} %"
                           if r.get("router_cpu_pct") is not None else "")
                + f", {r.get('total_cpu_pct', 0.0):.0f} % in all")
            for r in results]
    total = {t: {r["n"]: r["total_cpu_pct"] for r in results if r.get("topology") == t}
             for t in TOPOLOGIES}
    if total["mesh"] and total["router"]:
        n = crossover_n(total["mesh"], total["router"])
        rows.append(Row("link", "mesh or router: the router's total CPU is below the mesh's "
                        "from N =", "never (measured N)" if n is None else f"{n:.1f}"))
    return rows


def run(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    """The ``link`` part of ``python -m bench all`` (``quick``: the shaping only, no
    processes): the companion's traffic shape (10 Hz state) on the mesh and through a router
    at N = 3, 10, 20, 30, and the crossover."""
    if quick:
        fake = [{"id": i, "lat": [0.0004, 0.0006, 0.002], "rx_per_s": 100.0 + 2.0 * 3,
                 "state_per_s": 100.0, "roster_per_s": 6.0, "senders": [], "rejected": 0,
                 "cpu_pct": 1.0}
                for i in range(3)]
        results = [{**summarize(3, 10.0, 2.0, 1.0, fake), "topology": t,
                    "router_cpu_pct": 0.5 if t == "router" else None,
                    "total_cpu_pct": 3.0 + (0.5 if t == "router" else 0.0)}
                   for t in TOPOLOGIES]
    else:
        results = [measure(n, 8.0, rate=10.0, topology=t) for n in NS for t in TOPOLOGIES]
    return {"runs": results}, link_rows(results)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench zenoh")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--roster-hz", type=float, default=2.0)
    ap.add_argument("--topology", choices=TOPOLOGIES, default="mesh")
    ap.add_argument("--crossover", action="store_true",
                    help="both topologies at N = 3, 10, 20, 30 (--rate, --seconds): the "
                         "crossover N")
    a = ap.parse_args(argv)
    if a.crossover:
        from bench.report import print_rows

        print_rows(link_rows([measure(n, a.seconds, a.rate, a.roster_hz, t)
                              for n in NS for t in TOPOLOGIES]))
        return 0
    r = measure(a.n, a.seconds, a.rate, a.roster_hz, a.topology)
    print(f"N={a.n} {a.topology} rate={a.rate} Hz roster={a.roster_hz} Hz window={a.seconds} s")
    print(f"one-way latency ms: n={r['samples']} median={fmt(r['latency_ms_median'], 3)} "
          f"p99={fmt(r['latency_ms_p99'], 3)} max={fmt(r['latency_ms_max'], 3)}")
    print(f"received msgs/s per agent: mean={r['rx_per_s_mean']:.1f} min={r['rx_per_s_min']:.1f} "
          f"max={r['rx_per_s_max']:.1f}  (state {r['state_per_s_mean']:.1f}, "
          f"roster {r['roster_per_s_mean']:.1f})")
    print(f"CPU per agent process (median): {r['cpu_pct_median']:.1f} % of one core"
          + (f"; router {fmt(r['router_cpu_pct'], 1)} %" if a.topology == "router" else "")
          + f"; {r['total_cpu_pct']:.0f} % in all")
    print("full-rate senders heard per agent:", r["senders"])
    print("rejected:", r["rejected"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
