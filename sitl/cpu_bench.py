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

from .process import SitlProcess, free_udp_base

CLK_TCK = os.sysconf("SC_CLK_TCK")
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
LPN_ID_BYTES = LPN.to_bytes(3, "little")  # msgid field of a MAVLink 2 header (bytes 7..9)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, in seconds, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class _Peers:
    """One plain UDP MAVLink peer per vehicle on ``base + i``; counts LOCAL_POSITION_NED."""

    def __init__(self, count: int, base: int) -> None:
        self.socks = []
        self.sel = selectors.DefaultSelector()
        for i in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", base + i))
            s.setblocking(False)
            self.socks.append(s)
            self.sel.register(s, selectors.EVENT_READ, i)
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.addrs: list[tuple[str, int] | None] = [None] * count
        self.lpn = [0] * count

    def request(self, interval_us: int) -> None:
        """HEARTBEAT + (re)request the LOCAL_POSITION_NED rate, like MAVSDK does."""
        for i, ad in enumerate(self.addrs):
            if ad is None:
                continue
            self.socks[i].sendto(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE, 3).pack(self.mav), ad)
            self.socks[i].sendto(mavlink.MAVLink_command_long_message(
                i + 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, LPN, interval_us,
                0, 0, 0, 0, 0).pack(self.mav), ad)

    def drain(self, counting: bool, timeout_s: float) -> None:
        """Read what arrived (learning each vehicle's address); count LOCAL_POSITION_NED."""
        for key, _ in self.sel.select(timeout=timeout_s):
            i = key.data
            while True:
                try:
                    data, ad = self.socks[i].recvfrom(2048)
                except BlockingIOError:
                    break
                self.addrs[i] = ad
                # MAVLink 2 header: msgid is bytes 7..9 little endian
                if counting and len(data) > 10 and data[0] == mavlink.PROTOCOL_MARKER_V2 \
                        and data[7:10] == LPN_ID_BYTES:
                    self.lpn[i] += 1

    def close(self) -> None:
        for s in self.socks:
            s.close()


def _measure(a: argparse.Namespace, pid: int, peers: _Peers) -> tuple[list[float], float, float]:
    """Warm up, then sample the SITL's CPU once a second: (samples %, total CPU s, elapsed s)."""
    interval_us = int(1e6 / a.rate)
    t_end_warm = time.monotonic() + a.warmup
    t_end = t_end_warm + a.duration
    samples: list[float] = []
    next_sample = t_end_warm + 1.0
    c0 = t0 = last_c = last_t = 0.0
    last_hb = 0.0
    counting = False
    while (now := time.monotonic()) < t_end:
        if now - last_hb >= 1.0:
            last_hb = now
            peers.request(interval_us)
        if not counting and now >= t_end_warm:
            counting = True
            peers.lpn = [0] * len(peers.lpn)
            c0, t0 = cpu_seconds(pid), now
            last_c, last_t = c0, now
        if counting and now >= next_sample:
            c = cpu_seconds(pid)
            samples.append(100.0 * (c - last_c) / (now - last_t))
            last_c, last_t = c, now
            next_sample += 1.0
        peers.drain(counting, 0.05)
    return samples, cpu_seconds(pid) - c0, time.monotonic() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.bench")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=50.0, help="LOCAL_POSITION_NED Hz")
    ap.add_argument("--no-gcs", action="store_true", help="disable the ground-station link")
    ap.add_argument("--model", choices=["point", "multirotor"], default="point",
                    help="the SITL's vehicle model (vehicles stay on the ground)")
    a = ap.parse_args(argv)

    base = free_udp_base(a.count)
    peers = _Peers(a.count, base)
    try:
        with SitlProcess(count=a.count, base_port=base,
                         gcs_port=0 if a.no_gcs else None, args=["--model", a.model]) as sitl:
            samples, total_cpu, elapsed = _measure(a, sitl.pid, peers)
    finally:
        peers.close()
    med = statistics.median(samples) if samples else float("nan")
    print(f"sitl bench: model={a.model} count={a.count} duration={elapsed:.1f}s rate={a.rate:g}Hz "
          f"gcs_link={'off' if a.no_gcs else 'on'} cores={os.cpu_count()}")
    print(f"  CPU (% of one core): median {med:.2f}  mean {100 * total_cpu / elapsed:.2f}  "
          f"per vehicle median {med / a.count:.3f}")
    rates = [n / elapsed for n in peers.lpn]
    print(f"  LOCAL_POSITION_NED per vehicle: median {statistics.median(rates):.1f} Hz "
          f"min {min(rates):.1f} Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
