"""Where a companion's CPU goes: ``python -m bench threads`` and ``python -m bench tick``.

    python -m bench threads [--drones 10] [--rate 50] [--topology mesh|router] [--seconds 20]
                            [--py-spy FILE]
    python -m bench tick [--drones 10] [--rate 50] [--seconds 20] [--profile]

``threads`` flies the bench's swarm (``bench.flights``' config: SITL + N companions on
loopback) and, 3 s after every drone is in formation, reads each companion's threads
(``/proc/<pid>/task/*/stat``: user and system time) over ``--seconds``: the mean per companion,
% of one core, by thread — the main thread (the asyncio loop: the control tick, the flight log,
the pinned MAVLink socket), Zenoh's (``rx``, ``tx``, ``net``, ``acc``, ``app``) and the threads
named after the interpreter (``python``: MAVSDK's own and the bindings' callback threads).
``--py-spy FILE`` records companion 1 meanwhile (``py-spy record --native --idle``, raw
format, 200 samples/s) and prints where its main thread is busy.

``tick`` times :meth:`companion.drone.tick.DroneCore.tick` on the fakes (``FakeSwarm``: N
drones on one simulated clock, no sockets, the same config): median and p90 over ``--seconds``
of formation; ``--profile`` prints cProfile's top functions (the times then include its
overhead). In flight the same tick takes several times as long (caches cold between ticks,
two cores shared by a dozen processes): ``threads --py-spy`` shows that share.
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.flights import circle_radius_m, formation_timeout_s, phase_rate_rad_s, write_config
from bench.measure import tcp_base, udp_base

ZENOH_THREADS = ("rx", "tx", "net", "acc", "app")


def thread_times(pid: int) -> dict[str, tuple[str, int, int]]:
    """tid → (thread name, user ticks, system ticks) of every thread of ``pid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                stat = f.read()
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
        except OSError:  # the thread ended meanwhile
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        out[tid] = (name, int(fields[11]), int(fields[12]))
    return out


def thread_kind(pid: int, tid: str, name: str) -> str:
    if tid == str(pid):
        return "main"
    base = name.rstrip("0123456789").rstrip("-")
    return f"zenoh {base}" if base in ZENOH_THREADS else base


def per_thread_pct(before: dict[int, dict[str, tuple[str, int, int]]],
                   after: dict[int, dict[str, tuple[str, int, int]]], seconds: float
                   ) -> dict[str, tuple[float, float]]:
    """Thread kind → (user, system) % of one core, the mean over the processes; threads that
    started or ended in the window are left out."""
    hz = os.sysconf("SC_CLK_TCK")
    acc: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0])
    for pid, threads in after.items():
        for tid, (name, user, system) in threads.items():
            if tid in before[pid]:
                _, u0, s0 = before[pid][tid]
                kind = acc[thread_kind(pid, tid, name)]
                kind[0] += 100.0 * (user - u0) / hz / seconds / len(after)
                kind[1] += 100.0 * (system - s0) / hz / seconds / len(after)
    return {k: (u, s) for k, (u, s) in acc.items()}


def main_thread_busy(raw: Path, top: int = 12) -> list[tuple[float, str]]:
    """From py-spy's raw output: the share of the main thread's busy samples (those not
    waiting in ``epoll_wait`` / ``select``) by what they are in — the tick's parts by the call
    ``DroneApp.tick`` makes, the rest of the control loop, else the event loop's callback."""
    counts: collections.Counter[str] = collections.Counter()
    for line in raw.read_text().splitlines():
        if "MainThread" not in line or " " not in line:
            continue
        stack, n = line.rsplit(" ", 1)
        frames = stack.split(";")[1:]
        if any("epoll_wait" in f or "select (selectors" in f for f in frames[-3:]):
            continue
        names = [f.split(" (")[0] for f in frames]
        if "DroneApp.tick" in names:
            k = names.index("DroneApp.tick")
            where = "tick: " + (names[k + 1] if k + 1 < len(names) else "DroneApp.tick")
        elif "DroneApp.control_loop" in names:
            where = "the control loop, outside the tick"
        elif "Handle._run" in names and names.index("Handle._run") + 1 < len(names):
            where = names[names.index("Handle._run") + 1]
        else:
            where = "the event loop itself"
        counts[where] += int(n)
    total = sum(counts.values()) or 1
    return [(100.0 * n / total, w) for w, n in counts.most_common(top)]


def threads(drones: int, rate_hz: float, topology: str, seconds: float,
            py_spy: Path | None) -> int:
    from companion.flight.machine import State
    from companion.ground.rehearsal import SwarmRun

    with tempfile.TemporaryDirectory(prefix="bench-threads-") as tmp:
        work = Path(tmp)
        cfg = write_config(work / "swarm.toml", drones, rate_hz, tcp_base(max(drones, 16) + 1),
                           topology)
        run = SwarmRun(cfg, drones, work / "run", base_port=udp_base(drones))
        spy = None
        try:
            run.start()
            formed = run.wait_until(lambda: run.all_in(State.FORMATION),
                                    formation_timeout_s(drones))
            if not formed:
                print(f"threads: the swarm did not form: {run.progress_line()}", file=sys.stderr)
                return 1
            time.sleep(3.0)
            pids = [p.pid for p in run.procs.values()]
            if py_spy is not None:
                spy = subprocess.Popen(
                    [str(Path(sys.executable).with_name("py-spy")), "record", "--native",
                     "--idle", "--threads", "-r", "200", "-d", f"{seconds:g}", "-f", "raw", "-o",
                     str(py_spy), "-p", str(pids[0])],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            before, t0 = {p: thread_times(p) for p in pids}, time.monotonic()
            time.sleep(seconds)
            after, dt = {p: thread_times(p) for p in pids}, time.monotonic() - t0
            if spy is not None:
                spy.wait(seconds + 60.0)
            run.command("land")
            run.wait_exit(60.0)
        finally:
            if spy is not None and spy.poll() is None:
                spy.kill()
                spy.wait()
            run.stop()
    pct = per_thread_pct(before, after, dt)
    total = sum(u + s for u, s in pct.values())
    print(f"{drones} companions at {rate_hz:g} Hz ({topology}), {dt:.0f} s in formation: "
          f"{total:.2f} % of a core each (mean)")
    for kind, (u, s) in sorted(pct.items(), key=lambda kv: -sum(kv[1])):
        print(f"  {kind:14s} {u + s:5.2f} %  (user {u:.2f}, system {s:.2f})")
    if py_spy is not None and py_spy.exists():
        print(f"companion 1's main thread, where it is busy (py-spy, {py_spy}):")
        for share, where in main_thread_busy(py_spy):
            print(f"  {share:5.1f} %  {where}")
    return 0


def tick(drones: int, rate_hz: float, seconds: float, profile: bool) -> int:
    import cProfile
    import pstats

    import companion.drone.tick as tick_module
    from companion.config.load import parse_config
    from companion.flight.machine import State
    from companion.testing.fake_swarm import FakeSwarm

    cfg = parse_config({"curve": {"type": "circle", "radius_m": circle_radius_m(drones)},
                        "control": {"rate_hz": rate_hz,
                                    "phase_rate_rad_s": phase_rate_rad_s(drones)},
                        "limits": {"join_speed_m_s": 2.0, "geofence_max_altitude_m": 51.0}})
    swarm, durations_s = FakeSwarm(cfg, drones), list[float]()
    prof = cProfile.Profile() if profile else None
    original, measuring = tick_module.DroneCore.tick, [False]

    def timed(self: Any, obs: Any) -> Any:
        if not measuring[0]:
            return original(self, obs)
        t0 = time.perf_counter()
        out = original(self, obs) if prof is None else prof.runcall(original, self, obs)
        durations_s.append(time.perf_counter() - t0)
        return out

    async def scenario(s: FakeSwarm) -> None:
        if not await s.until(lambda: s.all_in(State.FORMATION), 120.0 + 3.0 * drones):
            return
        await s.wait(5.0)
        measuring[0] = True
        await s.wait(seconds)
        measuring[0] = False
        s.command("land")
        await s.until(s.all_exited, 120.0)

    tick_module.DroneCore.tick = timed  # type: ignore[method-assign]
    try:
        swarm.play(scenario)
    finally:
        tick_module.DroneCore.tick = original  # type: ignore[method-assign]
    if not durations_s:
        print("tick: the fake swarm did not form", file=sys.stderr)
        return 1
    durations_s.sort()
    print(f"DroneCore.tick, {drones} drones at {rate_hz:g} Hz on the fakes, {seconds:g} s of "
          f"formation ({len(durations_s)} ticks): median "
          f"{1e6 * statistics.median(durations_s):.1f} µs, p90 "
          f"{1e6 * durations_s[int(0.9 * len(durations_s))]:.1f} µs")
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    return 0


def main(argv: list[str] | None = None, which: str = "threads") -> int:
    ap = argparse.ArgumentParser(prog=f"python -m bench {which}")
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--rate", type=float, default=50.0, help="control.rate_hz")
    ap.add_argument("--seconds", type=float, default=20.0, help="the measured window")
    if which == "threads":
        ap.add_argument("--topology", choices=["mesh", "router"], default="mesh")
        ap.add_argument("--py-spy", type=Path, default=None, metavar="FILE",
                        help="record companion 1 with py-spy (pip install py-spy) into FILE")
        a = ap.parse_args(argv)
        return threads(a.drones, a.rate, a.topology, a.seconds, a.py_spy)
    ap.add_argument("--profile", action="store_true", help="cProfile's top functions too")
    a = ap.parse_args(argv)
    return tick(a.drones, a.rate, a.seconds, a.profile)
