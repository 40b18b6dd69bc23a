"""Benchmark (not a test): CPU of one ``sitl`` process per vehicle at 50 Hz position telemetry.

    python -m bench sitl --count 30 --duration 20                    # on the ground
    python -m bench sitl --count 30 --duration 20 --flying --no-gcs  # as in a rehearsal

Starts ``python -m swarm_sitl`` as a subprocess (ground-station link on, to a free port nobody
listens on, as in a field setup without QGC; ``--no-gcs``: off, as the rehearsals run it),
connects one plain UDP peer per vehicle that sends a HEARTBEAT and
SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 20 ms) every second, then samples the SITL process's
CPU time from /proc/PID/stat once a second. Prints the median CPU % of one core, total and per
vehicle, and the measured LOCAL_POSITION_NED rate per vehicle.

Without ``--flying`` the vehicles stay disarmed on the ground and every other stream keeps
PX4's onboard default rate. With ``--flying`` each peer does what a companion does to its
vehicle: it slows the streams the companion never reads (ATTITUDE, ODOMETRY,
GLOBAL_POSITION_INT) to 1 Hz, answers every LOCAL_POSITION_NED with one acceleration setpoint
(SET_POSITION_TARGET_LOCAL_NED as MAVSDK's ``set_acceleration_ned`` encodes it: a PD law to a
point 5 m above its first position that circles at 1 m radius), and arms and switches to
OFFBOARD; measuring starts after ``--warmup`` (default 8 s with ``--flying``), when all are in
the air (the report says how many were).
"""

from __future__ import annotations

import argparse
import math
import os
import selectors
import socket
import statistics
import struct
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from .process import SitlProcess, free_udp_base

CLK_TCK = os.sysconf("SC_CLK_TCK")
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
LPN_ID_BYTES = LPN.to_bytes(3, "little")  # msgid field of a MAVLink 2 header (bytes 7..9)
HB_ID_BYTES = mavlink.MAVLINK_MSG_ID_HEARTBEAT.to_bytes(3, "little")
LPN_STRUCT = struct.Struct("<I6f")
UNUSED_STREAMS = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ODOMETRY,
                  mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)  # what the companion slows
UNUSED_INTERVAL_US = 1_000_000  # companion.link.autopilot.mavsdk_autopilot.UNUSED_STREAM_HZ
ACC_ONLY = 0xC3F  # type_mask of MAVSDK's set_acceleration_ned: position, velocity, yaw ignored
K_X, K_V = 4.0, 5.0  # the companion's default gains (as bench/baseline_mavsdk.py)
CLIMB_M, CIRCLE_M, CIRCLE_RAD_S = 5.0, 1.0, 0.5
PX4_MAIN_OFFBOARD = 6


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, in seconds, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class _Peers:
    """One plain UDP MAVLink peer per vehicle on ``base + i``; counts LOCAL_POSITION_NED."""

    def __init__(self, count: int, base: int, flying: bool = False) -> None:
        self.flying = flying
        self.home: list[tuple[float, float, float] | None] = [None] * count
        self.down_m = [0.0] * count
        self.offboard = [False] * count
        self.setpoints = self.airborne_at_start = 0
        self.t0 = time.monotonic()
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
            self._command(i, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, interval_us)
            if not self.flying:
                continue
            for mid in UNUSED_STREAMS:
                self._command(i, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, UNUSED_INTERVAL_US)
            if not self.offboard[i] and self.home[i] is not None:
                self._command(i, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                self._command(i, mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_OFFBOARD)

    def _command(self, i: int, cmd: int, *params: float) -> None:
        ps = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.socks[i].sendto(mavlink.MAVLink_command_long_message(
            i + 1, 1, cmd, 0, *ps).pack(self.mav), self.addrs[i])  # type: ignore[arg-type]

    def _on_position(self, i: int, data: bytes, ad: tuple[str, int]) -> None:
        """One acceleration setpoint per position sample, as the companion sends them."""
        payload = data[10:10 + data[1]].ljust(LPN_STRUCT.size, b"\0")
        _, x, y, z, vx, vy, vz = LPN_STRUCT.unpack_from(payload)
        self.down_m[i] = z
        home = self.home[i]
        if home is None:
            home = self.home[i] = (x, y, z)
        w = CIRCLE_RAD_S * (time.monotonic() - self.t0)
        tx = home[0] + CIRCLE_M * math.cos(w)
        ty = home[1] + CIRCLE_M * math.sin(w)
        tz = home[2] - CLIMB_M
        self.socks[i].sendto(mavlink.MAVLink_set_position_target_local_ned_message(
            0, i + 1, 1, mavlink.MAV_FRAME_LOCAL_NED, ACC_ONLY, 0, 0, 0, 0, 0, 0,
            K_X * (tx - x) - K_V * vx, K_X * (ty - y) - K_V * vy, K_X * (tz - z) - K_V * vz,
            0, 0).pack(self.mav), ad)
        self.setpoints += 1

    def airborne(self) -> int:
        """Vehicles more than 1 m above the ground, by their last LOCAL_POSITION_NED."""
        return sum(1 for h, z in zip(self.home, self.down_m, strict=True)
                   if h is not None and z < h[2] - 1.0)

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
                if len(data) <= 10 or data[0] != mavlink.PROTOCOL_MARKER_V2:
                    continue
                mid = data[7:10]
                if mid == LPN_ID_BYTES:
                    self.lpn[i] += counting
                    if self.flying:
                        self._on_position(i, data, ad)
                elif mid == HB_ID_BYTES and self.flying:  # custom_mode: main mode in bits 16..23
                    self.offboard[i] = (data[12] == PX4_MAIN_OFFBOARD)

    def close(self) -> None:
        for s in self.socks:
            s.close()


def _py_spy() -> str:
    """py-spy beside this interpreter (a venv's), else on PATH."""
    here = os.path.join(os.path.dirname(sys.executable), "py-spy")
    return here if os.path.exists(here) else "py-spy"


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
    spy: subprocess.Popen[bytes] | None = None
    while (now := time.monotonic()) < t_end:
        if now - last_hb >= 1.0:
            last_hb = now
            peers.request(interval_us)
        if not counting and now >= t_end_warm:
            counting = True
            peers.lpn = [0] * len(peers.lpn)
            peers.setpoints, peers.airborne_at_start = 0, peers.airborne()
            if a.py_spy:  # the profile of the measured window (py-spy's collapsed stacks)
                spy = subprocess.Popen([_py_spy(), "record", "--pid", str(pid), "--format", "raw",
                                        "--duration", f"{a.duration:.0f}", "-o", a.py_spy],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            c0, t0 = cpu_seconds(pid), now
            last_c, last_t = c0, now
        if counting and now >= next_sample:
            c = cpu_seconds(pid)
            samples.append(100.0 * (c - last_c) / (now - last_t))
            last_c, last_t = c, now
            next_sample += 1.0
        peers.drain(counting, 0.05)
    if spy is not None:
        spy.wait()
    return samples, cpu_seconds(pid) - c0, time.monotonic() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench sitl")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds")
    ap.add_argument("--warmup", type=float, default=None,
                    help="seconds before measuring (default 3, with --flying 8)")
    ap.add_argument("--rate", type=float, default=50.0, help="LOCAL_POSITION_NED Hz")
    ap.add_argument("--no-gcs", action="store_true", help="disable the ground-station link")
    ap.add_argument("--model", choices=["point", "multirotor"], default="point",
                    help="the SITL's vehicle model")
    ap.add_argument("--flying", action="store_true",
                    help="fly every vehicle in OFFBOARD on one setpoint per position sample")
    ap.add_argument("--py-spy", metavar="FILE",
                    help="record the SITL's profile over the measured window (py-spy, raw)")
    a = ap.parse_args(argv)
    if a.warmup is None:
        a.warmup = 8.0 if a.flying else 3.0

    base = free_udp_base(a.count)
    peers = _Peers(a.count, base, a.flying)
    load0 = os.getloadavg()[0]
    own0 = sum(os.times()[:2])
    try:
        with SitlProcess(count=a.count, base_port=base,
                         gcs_port=0 if a.no_gcs else None, args=["--model", a.model]) as sitl:
            samples, total_cpu, elapsed = _measure(a, sitl.pid, peers)
    finally:
        peers.close()
    own_s = sum(os.times()[:2]) - own0
    med = statistics.median(samples) if samples else float("nan")
    print(f"sitl bench: model={a.model} count={a.count} duration={elapsed:.1f}s rate={a.rate:g}Hz "
          f"gcs_link={'off' if a.no_gcs else 'on'} flying={'yes' if a.flying else 'no'} "
          f"cores={os.cpu_count()} load average {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    print(f"  CPU (% of one core): median {med:.2f}  mean {100 * total_cpu / elapsed:.2f}  "
          f"per vehicle median {med / a.count:.3f}")
    rates = [n / elapsed for n in peers.lpn]
    print(f"  LOCAL_POSITION_NED per vehicle: median {statistics.median(rates):.1f} Hz "
          f"min {min(rates):.1f} Hz")
    if a.flying:
        print(f"  flying: {peers.airborne_at_start}/{a.count} airborne at the start, "
              f"{peers.airborne()}/{a.count} at the end; setpoints sent "
              f"{peers.setpoints / elapsed / a.count:.1f} Hz per vehicle; this bench's own CPU "
              f"{100 * own_s / (elapsed + a.warmup):.1f} % of a core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
