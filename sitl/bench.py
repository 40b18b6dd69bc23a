"""Benchmark (not a test): CPU of one ``sitl`` process per vehicle at 50 Hz position telemetry.

    python -m sitl.bench --count 10 --duration 20
    python -m sitl.bench --count 50 --duration 20

Starts ``python -m sitl`` as a subprocess (ground-station link on, to a free port nobody
listens on, as in a field setup without QGC), connects one plain UDP peer per vehicle that
sends a HEARTBEAT and SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 20 ms), then samples the SITL
process's CPU time from /proc/PID/stat once a second. Prints the median CPU % of one core,
total and per vehicle, and the measured LOCAL_POSITION_NED rate per vehicle.
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
import statistics
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from .testing import SitlProcess, free_udp_base

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, in seconds, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.bench")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=50.0, help="LOCAL_POSITION_NED Hz")
    ap.add_argument("--no-gcs", action="store_true", help="disable the ground-station link")
    a = ap.parse_args(argv)

    base = free_udp_base(a.count)
    socks = []
    for i in range(a.count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        socks.append(s)
    sel = selectors.DefaultSelector()
    for i, s in enumerate(socks):
        sel.register(s, selectors.EVENT_READ, i)
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    addrs: list[tuple[str, int] | None] = [None] * a.count
    lpn = [0] * a.count
    interval_us = int(1e6 / a.rate)

    with SitlProcess(count=a.count, base_port=base, gcs_port=0 if a.no_gcs else None) as sitl:
        t_end_warm = time.monotonic() + a.warmup
        t_end = t_end_warm + a.duration
        samples: list[float] = []
        next_sample = t_end_warm + 1.0
        c0 = t0 = 0.0
        last_hb = 0.0
        counting = False
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            if now - last_hb >= 1.0:  # heartbeat + (re)request the rate, like MAVSDK does
                last_hb = now
                for i, ad in enumerate(addrs):
                    if ad is None:
                        continue
                    socks[i].sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
                                    .pack(mav), ad)
                    socks[i].sendto(mavlink.MAVLink_command_long_message(
                        i + 1, 1, 511, 0, 32, interval_us, 0, 0, 0, 0, 0).pack(mav), ad)
            if not counting and now >= t_end_warm:
                counting = True
                lpn = [0] * a.count
                c0, t0 = cpu_seconds(sitl.pid), now
                last_c, last_t = c0, now
            if counting and now >= next_sample:
                c = cpu_seconds(sitl.pid)
                samples.append(100.0 * (c - last_c) / (now - last_t))
                last_c, last_t = c, now
                next_sample += 1.0
            for key, _ in sel.select(timeout=0.05):
                i = key.data
                s = socks[i]
                while True:
                    try:
                        data, ad = s.recvfrom(2048)
                    except BlockingIOError:
                        break
                    addrs[i] = ad
                    # MAVLink 2 header: msgid is bytes 7..9 little endian
                    if len(data) > 10 and data[0] == 0xFD and data[7] == 32 and data[8] == 0 \
                            and data[9] == 0 and counting:
                        lpn[i] += 1
        total_cpu = cpu_seconds(sitl.pid) - c0
        elapsed = time.monotonic() - t0
    for s in socks:
        s.close()
    med = statistics.median(samples) if samples else float("nan")
    print(f"sitl bench: count={a.count} duration={elapsed:.1f}s rate={a.rate:g}Hz "
          f"gcs_link={'off' if a.no_gcs else 'on'} cores={os.cpu_count()}")
    print(f"  CPU (% of one core): median {med:.2f}  mean {100 * total_cpu / elapsed:.2f}  "
          f"per vehicle median {med / a.count:.3f}")
    rates = [n / elapsed for n in lpn]
    print(f"  LOCAL_POSITION_NED per vehicle: median {statistics.median(rates):.1f} Hz "
          f"min {min(rates):.1f} Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
