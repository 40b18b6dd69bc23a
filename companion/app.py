"""``companion run``: the asyncio shell around :class:`companion.drone.DroneCore`.

Structure (no task outlives :func:`run_drone`): one control loop on its own deadline-paced
clock (phase-locked to the position stream when it comes at the loop's rate, see
:mod:`companion.pacing`); one worker that performs the actions the core asks for (arm, take
off, …), so a slow autopilot answer never stalls the setpoint stream; signal handlers that turn
SIGINT/SIGTERM into a bounded landing. Cleanup — close the flight log, the Zenoh session and
MAVSDK — runs in ``finally`` whatever happened.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
import time
from pathlib import Path

from companion.config import SwarmConfig
from companion.drone import DroneCore, TickOut
from companion.errors import ConfigError, LinkError, ProtocolError
from companion.flight.machine import AIRBORNE, STREAMING, Action, Input, State, TransitionRefused
from companion.flightlog import FlightLogWriter
from companion.link.autopilot import Autopilot, AutopilotRefused
from companion.link.neighbours import NeighbourLink
from companion.pacing import TickClock
from companion.sim import log_meta

PREFLIGHT_WAIT_S = 20.0
FINAL_LAND_TIMEOUT_S = 3.0


def mavlink_url(cfg: SwarmConfig, drone_id: int) -> str:
    """``mavlink.url`` with ``{port}`` = ``base_port + id − 1`` (PX4 SITL: 14540 + instance)."""
    return cfg.mavlink.url.replace("{port}", str(cfg.mavlink.base_port + drone_id - 1))


def zenoh_json5(cfg: SwarmConfig, drone_id: int | None) -> str:
    """The Zenoh session config: the configured file, the inline table, or the loopback recipe."""
    z = cfg.zenoh
    if z.config_file:
        try:
            return Path(z.config_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError("zenoh.config_file", f"cannot read {z.config_file}: {exc}") from None
    if z.config is not None:
        return json.dumps(z.config)
    from companion.link.zenoh_link import loopback_config

    return loopback_config(drone_id, z.port_base, lease_ms=z.lease_ms)


class Say:
    """One line per event on stdout, prefixed by the drone id (flushed: the demo reads it)."""

    def __init__(self, drone_id: int) -> None:
        self.prefix = f"drone {drone_id}:"

    def __call__(self, text: str) -> None:
        print(self.prefix, text, flush=True)


class DroneApp:
    def __init__(self, cfg: SwarmConfig, drone_id: int, autopilot: Autopilot,
                 link: NeighbourLink, log_path: Path, autostart: bool = False) -> None:
        self.cfg, self.id = cfg, drone_id
        self.core = DroneCore(cfg, drone_id, autostart)
        self.autopilot, self.link = autopilot, link
        self.say = Say(drone_id)
        self.writer = FlightLogWriter(log_path, {**log_meta(cfg, "companion"),
                                                 "agent_id": drone_id})
        self.actions: asyncio.Queue[Action] = asyncio.Queue()
        self.signals = 0
        self.shutdown_deadline = math.inf
        self.overruns = 0
        self.ticks = 0
        self.publish_errors = 0

    # --- inputs and actions ----------------------------------------------------------------
    def feed(self, inp: Input) -> None:
        try:
            actions = self.core.handle(inp, now_s=time.monotonic())
        except TransitionRefused as exc:
            self.say(f"ignored: {exc}")
            return
        self.say(f"{inp.value} → {self.core.state.label}")
        for a in actions:
            self.actions.put_nowait(a)

    def on_signal(self) -> None:
        self.signals += 1
        if self.signals == 1:
            land = self.cfg.flight.on_signal == "land"
            self.say(f"signal: {'leaving formation to land' if land else 'holding'} "
                     f"(within {self.cfg.flight.shutdown_timeout_s:g} s)")
            self.shutdown_deadline = time.monotonic() + self.cfg.flight.shutdown_timeout_s
            self.feed(Input.SIGNAL_LAND if land else Input.SIGNAL_HOLD)
        else:
            self.say("second signal: landing now and exiting")
            self.shutdown_deadline = 0.0

    async def worker(self) -> None:
        while True:
            action = await self.actions.get()
            try:
                await self.perform(action)
            except LinkError as exc:
                self.say(f"{action.value} failed: {exc}")
            finally:
                self.actions.task_done()

    async def perform(self, action: Action) -> None:
        ap = self.autopilot
        if action is Action.PREFLIGHT:
            problems: list[str] = []
            deadline = time.monotonic() + PREFLIGHT_WAIT_S
            while time.monotonic() < deadline:
                self.core.now_s = time.monotonic()
                problems = self.core.preflight(ap.latest(), ap.status())
                if not problems:
                    break
                await asyncio.sleep(0.2)
            for p in problems:
                self.say(f"preflight: {p}")
            self.feed(Input.PREFLIGHT_FAILED if problems else Input.PREFLIGHT_OK)
            if not problems:
                self.say("ready" + ("" if self.core.autostart else ": waiting for 'start'"))
                if self.core.autostart:
                    self.feed(Input.START)
        elif action is Action.ARM:
            try:
                await ap.arm()
            except AutopilotRefused as exc:
                self.say(str(exc))
                self.feed(Input.ARM_FAILED)
                return
            self.core.on_armed(ap.latest())
            self.feed(Input.ARMED)
        elif action is Action.TAKEOFF:
            try:
                await ap.takeoff(self.cfg.mavlink.takeoff_altitude_m)
            except AutopilotRefused as exc:
                self.say(str(exc))
                self.feed(Input.TAKEOFF_FAILED)
        elif action is Action.START_OFFBOARD:
            sample = ap.latest()
            if sample is not None:
                zero = (0.0, 0.0, 0.0)
                ap.send_setpoint(self.core.kind, sample.pos_ned_m, zero, zero)
            try:
                await ap.start_offboard()
            except AutopilotRefused as exc:
                self.say(str(exc))
                self.feed(Input.OFFBOARD_FAILED)
                return
            self.core.on_offboard_started()
        elif action is Action.LAND:
            await ap.land()
        elif action is Action.HOLD:
            await ap.hold()
        elif action is Action.RETURN:
            await ap.return_to_launch()

    # --- the control loop ----------------------------------------------------------------
    def tick(self) -> None:
        ap, core = self.autopilot, self.core
        sample = ap.latest()
        out: TickOut = core.tick(time.monotonic(), time.time(), sample, ap.status(), self.link)
        for note in out.notes:
            self.say(note)
        for a in out.actions:
            self.actions.put_nowait(a)
        latency_ms = math.nan
        if out.setpoint is not None and core.state in STREAMING and sample is not None:
            sp = out.setpoint
            try:
                ap.send_setpoint(sp.kind, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)
                latency_ms = (time.monotonic() - sample.arrival_s) * 1e3
            except (ValueError, LinkError) as exc:  # the core fails safe on the next ticks
                self.say(f"setpoint not sent: {exc}")
        try:
            if out.state_msg is not None:
                self.link.publish_state(out.state_msg)
                if out.roster_due:
                    self.link.publish_roster(out.state_msg)
            self.link.set_neighbours(*out.neighbours)
        except (ProtocolError, LinkError) as exc:
            self.publish_errors += 1
            if self.publish_errors == 1:
                self.say(f"neighbour link: {exc} (further errors counted, not shown)")
        if out.row is not None:
            out.row["latency_ms"] = latency_ms
            self.writer.write(out.row)

    async def control_loop(self) -> None:
        clock = TickClock(1.0 / self.cfg.control.rate_hz, time.monotonic())
        while not self.core.machine.done:
            self.tick()
            self.ticks += 1
            sample = self.autopilot.latest()
            clock.observe(sample.arrival_s if sample is not None else None)
            now = time.monotonic()
            if now >= self.shutdown_deadline:
                await self.give_up("shutdown took too long")
                return
            if (self.core.state is State.FAILSAFE
                    and now - self.core.entered_s > self.cfg.flight.shutdown_timeout_s):
                await self.give_up("failsafe did not end in a landing")
                return
            deadline = clock.advance(now)
            self.overruns = clock.overruns
            await asyncio.sleep(max(deadline - time.monotonic(), 0.0))

    async def give_up(self, why: str) -> None:
        self.say(f"{why}: commanding land and exiting")
        if self.core.state in AIRBORNE:
            try:
                async with asyncio.timeout(FINAL_LAND_TIMEOUT_S):
                    await self.autopilot.land()
            except (LinkError, TimeoutError) as exc:
                self.say(f"land failed: {exc}")
        self.core.exit_code = 1

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.on_signal)
        worker = asyncio.create_task(self.worker())
        try:
            timeout = self.cfg.mavlink.connect_timeout_s
            self.say(f"connecting to the autopilot (timeout {timeout:g} s)")
            try:
                async with asyncio.timeout(timeout + 2.0):
                    await self.autopilot.connect(timeout)
                await self.autopilot.set_position_rate(self.cfg.control.rate_hz)
            except (LinkError, TimeoutError) as exc:
                self.say(f"cannot connect: {exc or 'timed out'}")
                self.feed(Input.CONNECT_FAILED)
                return 1
            self.feed(Input.CONNECTED)
            await self.control_loop()
            # let the last actions (a hold on SIGTERM, say) reach the autopilot
            try:
                async with asyncio.timeout(FINAL_LAND_TIMEOUT_S):
                    await self.actions.join()
            except TimeoutError:
                self.say("some final actions did not complete")
            code = self.core.exit_code if self.core.exit_code is not None else 1
            self.say(f"done in state {self.core.state.label}, exit {code}")
            return code
        finally:
            worker.cancel()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
            self.writer.close()
            c = self.link.counters()
            self.say(f"link: {c.received} messages received, {c.rejected} rejected; "
                     f"{self.overruns} control overruns in {self.ticks} ticks")


async def run_drone(cfg: SwarmConfig, drone_id: int, *, autostart: bool, url: str | None,
                    log_dir: Path | None) -> int:
    """Fly drone ``drone_id`` with the real MAVSDK and Zenoh links; return the exit code."""
    from companion.link.mavsdk_autopilot import MavsdkAutopilot
    from companion.link.zenoh_link import ZenohNeighbourLink

    url = url or mavlink_url(cfg, drone_id)
    log_path = (log_dir or Path(cfg.log.dir)) / f"agent-{drone_id:03d}.csv"
    link = ZenohNeighbourLink(zenoh_json5(cfg, drone_id), cfg.swarm.name, drone_id)
    autopilot = MavsdkAutopilot(url)
    try:
        app = DroneApp(cfg, drone_id, autopilot, link, log_path, autostart)
        return await app.run()
    finally:
        link.close()
        await autopilot.close()


def main_run(cfg: SwarmConfig, drone_id: int, autostart: bool, url: str | None,
             log_dir: Path | None) -> int:
    try:
        return asyncio.run(run_drone(cfg, drone_id, autostart=autostart, url=url,
                                     log_dir=log_dir))
    except KeyboardInterrupt:
        print(f"drone {drone_id}: interrupted", file=sys.stderr)
        return 130
