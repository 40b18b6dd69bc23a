"""The fleet: N vehicles on one asyncio loop, their UDP sockets, faults and ground truth.

This is the only module that touches sockets. Use it in-process from a test::

    cfg = FleetConfig(count=3, base_port=free_base, gcs_port=0)
    async with Fleet(cfg) as fleet:      # sockets open, physics running
        fleet.inject(sysid=2, effect="link", value="cut", duration_s=3)
        ...
    fleet.summary()                      # min separation, counters

or as a process with ``python -m swarm_sitl`` (see sitl/__main__.py and sitl/process.py). The
pairwise distances (minimum separation, downwash) are ``sitl.proximity``'s, the ground-truth
CSV ``sitl.truth_log``'s.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
from dataclasses import dataclass, field
from typing import Any

from . import faults as faults_mod
from . import proximity
from .faults import ActiveFaults, Fault
from .fleet_config import FleetConfig, validate
from .intervals import IntervalHistogram
from .multirotor import Multirotors
from .proximity import SEPARATION_HZ, Separation
from .px4_ulog import FleetULog
from .truth_log import TRUTH_COLUMNS, TruthLog
from .vehicle import Vehicle

__all__ = ["DRAIN_MAX", "TRUTH_COLUMNS", "Fleet", "Separation"]

#: Datagrams read from one socket in one go before the loop's other work gets a turn.
DRAIN_MAX = 1000
NO_FAULTS = ActiveFaults()  # a vehicle's faults while none is active (``is`` beats ``.any``)


class _Endpoint:
    """One UDP socket of a vehicle's link, read until it is empty whenever it is readable.

    PX4's MAVLink receiver is a thread of its own that keeps up with its link. asyncio's datagram
    transport reads one datagram per pass of the loop, and a pass of a busy fleet is long (up
    to 20 physics steps of every vehicle), so a vehicle read that way flies old setpoints and
    commands. Draining the socket keeps every vehicle on its newest setpoint however far behind
    it is.
    """

    def __init__(self, fleet: Fleet, vi: int, li: int, sock: socket.socket,
                 loop: asyncio.AbstractEventLoop) -> None:
        self.fleet, self.vi, self.li, self.sock, self.loop = fleet, vi, li, sock, loop
        self.closed = False
        loop.add_reader(sock.fileno(), self._readable)

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _readable(self) -> None:
        for _ in range(DRAIN_MAX):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP unreachable after a send: nobody listening there yet
                self.fleet.stats["send_errors"] += 1
                continue
            self.fleet._rx(self.vi, self.li, data, addr)

    def sendto(self, data: bytes, dest: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, dest)
        except OSError:  # a full buffer or an unreachable peer: UDP drops it, PX4 too
            self.fleet.stats["send_errors"] += 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.loop.remove_reader(self.sock.fileno())
            self.sock.close()


@dataclass
class _LinkIO:
    ep: _Endpoint
    dest: tuple[str, int]
    frozen_tx: list[bytes] = field(default_factory=list)
    frozen_rx: list[tuple[bytes, tuple[str, int]]] = field(default_factory=list)


class Fleet:
    """N vehicles, one event loop. Times are seconds since :meth:`start` (``now_s``)."""

    def __init__(self, cfg: FleetConfig) -> None:
        self.cfg = validate(cfg)
        spawns = cfg.spawn_points()
        links = ("offboard", "gcs") if cfg.gcs_port else ("offboard",)
        self.vehicles: list[Vehicle] = []
        for i, (n, e) in enumerate(spawns):
            origin = (n, e, 0.0) if cfg.local_origin == "spawn" else (0.0, 0.0, 0.0)
            self.vehicles.append(Vehicle(
                sysid=i + 1, spawn_ne=(n, e), origin_ned=origin, home_lla=cfg.home,
                seed=cfg.seed, offboard_loss=cfg.offboard_loss, params=dict(cfg.params),
                attitude_hz=cfg.attitude_hz, lag_s=cfg.lag_s, pos_noise_m=cfg.pos_noise_m,
                vel_noise_m_s=cfg.vel_noise_m_s, wind_m_s2=cfg.wind_m_s2, links=links,
                battery_pct=cfg.battery_pct, sensing=cfg.sensing,
                rigid_body=cfg.model == "multirotor",
            ))
        for v in self.vehicles:
            v.faults = NO_FAULTS
        self.multirotors = Multirotors(self.vehicles, cfg) if cfg.model == "multirotor" else None
        self.faults: list[Fault] = list(cfg.faults)
        self._fault_times: list[float] = faults_mod.transitions(self.faults)
        self.rng = random.Random(cfg.seed)
        self.stats: dict[str, int] = {"send_errors": 0, "fault_dropped": 0, "ticks": 0,
                                      "overruns": 0}
        self.separation = Separation()
        self.setpoint_intervals = IntervalHistogram()  # wall clock, as the vehicles see them
        for v in self.vehicles:
            v.setpoint_intervals = self.setpoint_intervals
        self._io: list[list[_LinkIO]] = []
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._truth: TruthLog | None = None
        self._ulog: FleetULog | None = None
        self._downwash = [0.0] * len(self.vehicles)
        self.stopped = asyncio.Event()

    # ------------------------------------------------------------------ public API
    def vehicle(self, sysid: int) -> Vehicle:
        """The vehicle with system id ``sysid`` (1-based)."""
        return self.vehicles[sysid - 1]

    @property
    def now_s(self) -> float:
        """Seconds since the fleet became ready (the time base of fault ``at``)."""
        return self._loop.time() - self._t0 if self._loop else 0.0

    def local_ports(self) -> list[list[int]]:
        """Per vehicle, the local UDP port of each of its links (offboard first)."""
        return [[0 if lk.ep.closed else lk.ep.port for lk in links] for links in self._io]

    def schedule_fault(self, fault: Fault) -> None:
        """Add a fault; ``fault.at_s`` is in seconds since ready (past times apply at once)."""
        if fault.vehicle > len(self.vehicles):
            raise ValueError(f"no vehicle {fault.vehicle}")
        self.faults.append(fault)
        self._fault_times = faults_mod.transitions(self.faults)
        self._update_faults()

    def inject(self, sysid: int, effect: str, value: Any, duration_s: float | None = None,
               delay_s: float = 0.0) -> Fault:
        """Start a fault now (or after ``delay_s``). ``sysid`` 0 = every vehicle."""
        d: dict[str, Any] = {"vehicle": sysid or "all", "at": self.now_s + delay_s,
                             effect: value}
        if duration_s is not None:
            d["for"] = duration_s
        if effect == "jump" and not isinstance(value, str):
            d["jump"] = ",".join(str(x) for x in value)
        f = faults_mod.from_mapping(d)
        self.schedule_fault(f)
        return f

    def counters(self) -> dict[str, int]:
        """Bad-input and fault counters summed over the fleet."""
        tot: dict[str, int] = {}
        for v in self.vehicles:
            for k, n in v.counters.as_dict().items():
                tot[k] = tot.get(k, 0) + n
        tot.update({k: n for k, n in self.stats.items() if k != "ticks"})
        return tot

    def summary(self) -> dict[str, Any]:
        """Exit summary: duration, separation, counters (what is printed and logged)."""
        return {"duration_s": round(self.now_s, 3), "vehicles": len(self.vehicles),
                **self.separation.as_dict(), "counters": self.counters(),
                "setpoint_interval_ms": self.setpoint_intervals.as_dict()}

    async def __aenter__(self) -> Fleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Open every socket and start the simulation task; returns when ready."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        cfg = self.cfg
        bind_host = cfg.host if cfg.host.startswith("127.") else "0.0.0.0"
        try:
            for i in range(len(self.vehicles)):
                row: list[_LinkIO] = []
                self._io.append(row)  # (closed by _close_sockets if a later one fails)
                dests = [(cfg.host, cfg.base_port + i)]
                if cfg.gcs_port:
                    dests.append((cfg.host, cfg.gcs_port))
                for li, dest in enumerate(dests):
                    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    try:
                        sock.setblocking(False)
                        sock.bind((bind_host, 0))
                    except OSError:
                        sock.close()
                        raise
                    row.append(_LinkIO(_Endpoint(self, i, li, sock, loop), dest))
        except BaseException:
            self._close_sockets()
            raise
        if cfg.truth_log:
            self._truth = TruthLog(cfg.truth_log, cfg.home)
        if cfg.ulog_dir:
            try:
                self._ulog = FleetULog(cfg.ulog_dir, self.vehicles, cfg.physics_hz)
            except OSError:
                self._close_sockets()
                raise
        self._t0 = loop.time()
        self._update_faults()
        for v in self.vehicles:
            v.send_heartbeat()
        self._flush_all()
        self._task = asyncio.create_task(self._run(), name="sitl-fleet")

    async def stop(self) -> None:
        """Stop the simulation, close sockets, finish the ground-truth and ULogs. Idempotent."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._close_sockets()
        if self._ulog is not None:
            self._ulog.close()
            self._ulog = None
        if self._truth is not None:
            self._truth.close(self.summary())
            self._truth = None
        self.stopped.set()

    async def wait(self) -> None:
        """Wait until the simulation task ends (``duration_s`` reached, or stopped)."""
        if self._task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(self._task)

    # ------------------------------------------------------------------ internals
    def _close_sockets(self) -> None:
        for row in self._io:
            for lk in row:
                lk.ep.close()
        self._io = []

    async def _run(self) -> None:
        assert self._loop is not None
        loop = self._loop
        dt = 1.0 / self.cfg.physics_hz
        sep_every = max(1, round(self.cfg.physics_hz / SEPARATION_HZ))
        truth_dt = 1.0 / self.cfg.truth_hz
        next_truth = 0.0
        t_sim = 0.0  # fixed-step simulation time, tracks the wall clock
        tick = 0
        while True:
            now = loop.time() - self._t0
            if self.cfg.duration_s is not None and now >= self.cfg.duration_s:
                return
            steps = 0
            while t_sim + dt <= now + 1e-9:
                t_sim += dt
                steps += 1
                if tick % sep_every == 0:
                    self._pairs(t_sim)
                tick += 1
                self.stats["ticks"] += 1
                if self._fault_times and t_sim >= self._fault_times[0]:
                    self._update_faults(t_sim)
                self._tick_vehicles(t_sim, dt)
                if self._ulog is not None:
                    self._ulog.tick(t_sim)
                if self._truth is not None and t_sim >= next_truth:
                    next_truth += truth_dt
                    self._truth.rows(t_sim, self.vehicles)
                if steps >= 20:  # far behind (suspended?): drop time instead of spinning
                    self.stats["overruns"] += 1
                    t_sim = now
                    break
            for v in self.vehicles:
                v.telemetry(t_sim)
            self._flush_all()
            await asyncio.sleep(max(0.0, t_sim + dt - (loop.time() - self._t0)))

    def _tick_vehicles(self, t: float, dt: float) -> None:
        if self.multirotors is not None:
            self.multirotors.tick(t, dt)
            return
        dw = self._downwash
        for i, v in enumerate(self.vehicles):
            v.tick(t, dt, (0.0, 0.0, dw[i]) if dw[i] else (0.0, 0.0, 0.0))

    def _pairs(self, t: float) -> None:
        """Pairwise distances: minimum separation bookkeeping and downwash."""
        if len(self.vehicles) < 2:
            return
        cfg = self.cfg
        self._downwash = proximity.pairs(
            self.separation, [v.body.pos for v in self.vehicles],
            [not v.body.on_ground for v in self.vehicles], t,
            cfg.downwash_m_s2 if self.multirotors is None else 0.0,
            cfg.downwash_radius_m)

    def _update_faults(self, t: float | None = None) -> None:
        t = self.now_s if t is None else t
        self._fault_times = [x for x in faults_mod.transitions(self.faults) if x > t]
        for i, v in enumerate(self.vehicles):
            new = faults_mod.combine(self.faults, v.sysid, t)
            old = v.faults
            if new != old:
                if old.any or new.any:
                    v.events.append((t, f"faults {new}"))
                v.faults = new if new.any else NO_FAULTS
                if old.freeze and not new.freeze and i < len(self._io):
                    self._release_frozen(i)

    def _release_frozen(self, vi: int) -> None:
        v = self.vehicles[vi]
        for li, lk in enumerate(self._io[vi]):
            rx, lk.frozen_rx = lk.frozen_rx, []
            for data, addr in rx:
                lk.dest = addr
                v.receive(data, li)
            tx, lk.frozen_tx = lk.frozen_tx, []
            for pkt in tx:
                lk.ep.sendto(pkt, lk.dest)
        self._flush(vi)

    def _rx(self, vi: int, li: int, data: bytes, addr: tuple[str, int]) -> None:
        v = self.vehicles[vi]
        f = v.faults
        if f is not NO_FAULTS and f.any:
            if f.cut or (f.drop and self.rng.random() < f.drop):
                self.stats["fault_dropped"] += 1
                return
            if f.freeze:
                self._io[vi][li].frozen_rx.append((data, addr))
                return
            if f.latency_s > 0 and self._loop is not None:
                self._loop.call_later(f.latency_s, self._deliver, vi, li, data, addr)
                return
        self._deliver(vi, li, data, addr)

    def _deliver(self, vi: int, li: int, data: bytes, addr: tuple[str, int]) -> None:
        if vi >= len(self._io):
            return  # stopped meanwhile
        self._io[vi][li].dest = addr  # PX4 replies to whoever talks to it
        self.vehicles[vi].receive(data, li)
        self._flush(vi)

    def _flush_all(self) -> None:
        for vi, v in enumerate(self.vehicles[:len(self._io)]):
            if any(link.outbox.packets for link in v.links):
                self._flush(vi)

    def _flush(self, vi: int) -> None:
        v = self.vehicles[vi]
        f: ActiveFaults = v.faults
        for lio, link in zip(self._io[vi], v.links, strict=True):
            pk = link.outbox.packets
            if not pk:
                continue
            link.outbox.packets = []
            ep = lio.ep
            if f is not NO_FAULTS and f.any:
                if f.cut:
                    self.stats["fault_dropped"] += len(pk)
                    continue
                if f.drop:
                    keep = [p for p in pk if self.rng.random() >= f.drop]
                    self.stats["fault_dropped"] += len(pk) - len(keep)
                    pk = keep
                if f.freeze:
                    lio.frozen_tx.extend(pk)
                    continue
                if f.latency_s > 0 and self._loop is not None:
                    self._loop.call_later(f.latency_s, self._send_late, ep, pk, lio.dest)
                    continue
            dest = lio.dest
            for p in pk:
                ep.sendto(p, dest)

    @staticmethod
    def _send_late(ep: _Endpoint, pk: list[bytes], dest: tuple[str, int]) -> None:
        if not ep.closed:
            for p in pk:
                ep.sendto(p, dest)
