"""A whole swarm of real :class:`~companion.shell.app.DroneApp` shells on fakes and simulated time.

Each drone is the production shell (core, action worker, control loop, shutdown) with a
:class:`~companion.testing.fake_autopilot.FakeAutopilot`, a
:class:`~companion.testing.fake_bus.FakeNeighbourLink` on one shared
:class:`~companion.testing.fake_bus.InMemoryBus` and a
:class:`~companion.testing.manual_clock.ManualClock` whose jumps step every vehicle's physics::

    swarm = FakeSwarm(parse_config({...}), 3)

    async def scenario(s: FakeSwarm) -> None:
        await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.command("land")
        await s.until(s.all_done, 60.0)

    swarm.play(scenario)      # asyncio.run on simulated time
    swarm.exit_codes()        # what each companion's run() returned
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np

from companion.config.schema import SwarmConfig
from companion.flight.machine import State
from companion.link.autopilot.protocol import Vec3
from companion.link.swarm.wire import OperatorCommand
from companion.logs.flight_log import COLUMNS, FlightLog, LogRow, log_meta
from companion.shell.app import DroneApp
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_bus import FakeNeighbourLink, InMemoryBus
from companion.testing.manual_clock import ManualClock

SWARM = "unit"
POLL_S = 0.1


@dataclass
class RowList:
    """A flight-log sink that keeps the rows (and notes whether it was closed).

    Set ``failed`` to a reason to play a sink that stopped (a full disk): rows are then dropped.
    """

    rows: list[LogRow[float]] = field(default_factory=list)
    closed: bool = False
    failed: str | None = None

    def write(self, row: LogRow[float]) -> None:
        if self.failed is None:
            self.rows.append(row)

    def close(self) -> None:
        self.closed = True


@dataclass
class FakeDrone:
    app: DroneApp
    autopilot: FakeAutopilot
    link: FakeNeighbourLink
    log: RowList
    lines: list[str]
    exit_code: int | None = None

    @property
    def state(self) -> State:
        return self.app.core.state


class SkewedClock:
    """A drone's clocks on the shared timeline, its wall clock ``skew_s`` off."""

    def __init__(self, base: ManualClock, skew_s: float) -> None:
        self.base, self.skew_s = base, skew_s

    def monotonic(self) -> float:
        return self.base.monotonic()

    def unix(self) -> float:
        return self.base.unix() + self.skew_s

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        await self.base.sleep(seconds, wake)


def grid_homes(n: int) -> list[Vec3]:
    """One row of take-off spots 2.5 m apart, 5 m south of the origin."""
    return [(-5.0, (i - (n - 1) / 2) * 2.5, 0.0) for i in range(n)]


class FakeSwarm:
    """Drones ``1..n`` (more with :meth:`spawn`) on one bus and one simulated timeline.

    ``clock_skews_s[i - 1]`` shifts drone *i*'s wall clock (its ``unix()``) by that many
    seconds, as on a field where companions boot without network time; monotonic time is one.
    """

    def __init__(self, cfg: SwarmConfig, n: int, *, autostart: bool = True,
                 homes: list[Vec3] | None = None, clock: ManualClock | None = None,
                 autopilot: Callable[[int, Vec3], FakeAutopilot] | None = None,
                 clock_skews_s: list[float] | None = None, ids: list[int] | None = None) -> None:
        self.cfg = cfg
        self.clock = clock or ManualClock()
        self.bus = InMemoryBus(clock=self.clock.monotonic)
        self.drones: dict[int, FakeDrone] = {}
        self.extra: list[FakeDrone] = []
        self._vehicles: list[FakeAutopilot] = []
        #: the closest a flying vehicle came to any other, landed or not, from their true
        #: positions (every time step)
        self.min_flying_separation_m = math.inf
        self.clock.on_advance.append(self._separation)
        self._counter = 0x5EED << 32
        self._autostart, self._autopilot = autostart, autopilot
        homes = homes or grid_homes(n)
        skews = clock_skews_s or [0.0] * len(homes)
        for i, home, skew in zip(ids or range(1, len(homes) + 1), homes, skews, strict=True):
            self.drones[i] = self._make(i, home, skew)

    def _make(self, drone_id: int, home: Vec3, skew_s: float) -> FakeDrone:
        make = self._autopilot
        ap = make(drone_id, home) if make else FakeAutopilot(home_ned_m=home)
        ap.now_s, ap.sleep = self.clock.now_s, self.clock.sleep
        self.clock.on_advance.append(ap.step)
        self._vehicles.append(ap)
        return self._companion(drone_id, ap, skew_s)

    def _companion(self, drone_id: int, ap: FakeAutopilot, skew_s: float) -> FakeDrone:
        link = self.bus.link(SWARM, drone_id)
        log, lines = RowList(), list[str]()
        clock = self.clock if skew_s == 0.0 else SkewedClock(self.clock, skew_s)
        app = DroneApp(self.cfg, drone_id, ap, link, log, autostart=self._autostart,
                       clock=clock, say=lines.append)
        return FakeDrone(app, ap, link, log, lines)

    def _separation(self, _dt_s: float) -> None:
        vs = self._vehicles
        for i, a in enumerate(vs):
            for b in vs[i + 1:]:
                if a.in_air or b.in_air:
                    self.min_flying_separation_m = min(self.min_flying_separation_m,
                                                       math.dist(a.pos, b.pos))

    def kill(self, drone_id: int) -> None:
        """The companion dies (SIGKILL): its task ends, its vehicle is left to PX4's own
        offboard-loss action, its liveliness goes."""
        d = self.drones[drone_id]
        for t in self._tasks:
            if t.get_name() == f"drone-{id(d)}":
                t.cancel()
        self.bus.crash(SWARM, drone_id)

    def restart(self, drone_id: int) -> FakeDrone:
        """A companion killed with :meth:`kill` started again on its vehicle (which may still
        be flying); it replaces the dead one in :attr:`drones`."""
        d = self._companion(drone_id, self.drones[drone_id].autopilot, 0.0)
        self.drones[drone_id] = d
        if self._running:
            self._tasks.append(asyncio.create_task(self._fly(d), name=f"drone-{id(d)}"))
        return d

    def spawn(self, drone_id: int, home: Vec3, skew_s: float = 0.0) -> FakeDrone:
        """Another drone process (e.g. a second one with an id already flying), started now
        if the swarm is already playing, else with the others."""
        d = self._make(drone_id, home, skew_s)
        self.extra.append(d)
        if self._running:
            self._tasks.append(asyncio.create_task(self._fly(d), name=f"drone-{id(d)}"))
        return d

    # --- running ---------------------------------------------------------------------------
    def play(self, scenario: Callable[[FakeSwarm], Awaitable[None]],
             limit_s: float = 600.0, handle_signals: bool = False) -> None:
        """Run every drone's shell and ``scenario`` on simulated time until the scenario ends."""
        asyncio.run(self._play(scenario, limit_s, handle_signals))

    _running = False
    _handle_signals = False

    async def _fly(self, d: FakeDrone) -> None:
        d.exit_code = await d.app.run(handle_signals=self._handle_signals)

    async def _play(self, scenario: Callable[[FakeSwarm], Awaitable[None]], limit_s: float,
                    handle_signals: bool) -> None:
        self._handle_signals, self._running = handle_signals, True
        everyone = [*self.drones.values(), *self.extra]
        self._tasks = [asyncio.create_task(self._fly(d), name=f"drone-{id(d)}")
                       for d in everyone]
        try:
            await self.clock.run(scenario(self), limit_s)
        finally:
            self._running = False
            for t in self._tasks:
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            for d in [*self.drones.values(), *self.extra]:
                d.link.close()

    async def until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (simulated) until ``done()`` or ``timeout_s``; whether it came true."""
        end = self.clock.now_s + timeout_s
        while not done():
            if self.clock.now_s >= end:
                return False
            await self.clock.sleep(POLL_S)
        return True

    async def wait(self, seconds: float) -> None:
        await self.clock.sleep(seconds)

    # --- looking and commanding ------------------------------------------------------------
    def states(self) -> list[State]:
        return [d.state for d in self.drones.values()]

    def all_in(self, state: State) -> bool:
        return all(s is state for s in self.states())

    def all_exited(self) -> bool:
        return all(d.exit_code is not None for d in self.drones.values())

    def exit_codes(self) -> list[int | None]:
        return [d.exit_code for d in self.drones.values()]

    def command(self, name: str, target: int | None = None) -> None:
        self._counter += 1  # (session 0x5EED: command_gate.py)
        self.bus.send_command(SWARM, OperatorCommand(name, target, self._counter,
                                                     self.clock.unix()))

    def rows(self) -> list[LogRow[float]]:
        return [r for d in self.drones.values() for r in d.log.rows]

    def log(self) -> FlightLog:
        rows = self.rows()
        cols = {c: np.array([getattr(r, c) for r in rows],
                            dtype=object if c == "state" else np.float64) for c in COLUMNS}
        order = np.lexsort((cols["id"], cols["t_s"]))
        meta = log_meta(self.cfg, "companion")
        return FlightLog({k: v[order] for k, v in cols.items()},
                         {i: {**meta, "agent_id": i} for i in self.drones})


def closest_approach_m(rows: list[LogRow[float]], states: tuple[str, ...]) -> float:
    """Smallest distance between two drones logged at the same instant in one of ``states``."""
    by_time: dict[float, list[Vec3]] = {}
    for r in rows:
        if r.state in states:
            by_time.setdefault(round(r.t_s, 3), []).append((r.x_m, r.y_m, r.z_m))
    return min((math.dist(a, b) for pts in by_time.values()
                for i, a in enumerate(pts) for b in pts[i + 1:]), default=math.inf)
