"""``companion run``: the asyncio shell around :class:`companion.drone.DroneCore`.

Structure (no task outlives :meth:`DroneApp.run`): one control loop on its own deadline-paced
clock (phase-locked to the position stream when it comes at the loop's rate, see
:mod:`companion.shell.pacing`); one worker that performs the actions the core asks for (arm, take
off, …), so a slow autopilot answer never stalls the setpoint stream; signal handlers that turn
SIGINT/SIGTERM into a bounded landing. Cleanup — close the flight log, the Zenoh session and
MAVSDK — runs in ``finally`` whatever happened.

Everything outside is injected — the autopilot, the neighbour link, the flight-log sink, the
clock and where lines are said — so the unit tests run this very shell against
:mod:`companion.testing`'s fakes on simulated time.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Protocol

from companion.checklist.facts import checklist, log_dir_facts, swarm_facts
from companion.checklist.lines import Verdict
from companion.checklist.verdicts import failed, summary
from companion.config.schema import SwarmConfig
from companion.drone import DroneCore, Observation, TickOut
from companion.drone.orphan_plan import VehicleFacts
from companion.errors import LinkError, ProtocolError
from companion.flight.machine import AIRBORNE, STREAMING, Action, Input, State, TransitionRefused
from companion.link.autopilot.protocol import Autopilot, AutopilotRefused
from companion.link.swarm.neighbours import NeighbourLink
from companion.logs.flight_log import LogRow
from companion.shell.clock import Clock, SystemClock, wait_for
from companion.shell.journal import DroneLog
from companion.shell.pacing import SAMPLE_LEAD, SAMPLE_WINDOW, TickClock
from companion.shell.sdnotify import SdNotify

RUN_CHECKLIST_WAIT_S = 20.0
FINAL_LAND_TIMEOUT_S = 3.0
#: Extra time the connect call gets beyond ``mavlink.connect_timeout_s`` before it is cut.
CONNECT_SLACK_S = 2.0
#: Exit code after a signal ended the companion before it was connected.
EXIT_INTERRUPTED = 130
#: Exit code after a normal ending whose flight log is incomplete (it could not be written).
EXIT_LOG_INCOMPLETE = 3
ZERO = (0.0, 0.0, 0.0)


class RowSink(Protocol):
    """Where the flight log goes. ``write`` never raises; ``failed`` is ``None`` while rows are
    kept, else why logging stopped (disk full, …)."""

    failed: str | None

    def write(self, row: LogRow[float]) -> None: ...

    def close(self) -> None: ...


class DroneApp:
    """One drone's companion: the core, its actions, its control loop, its shutdown."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, autopilot: Autopilot,
                 link: NeighbourLink, log: RowSink, *, autostart: bool = False,
                 clock: Clock | None = None, say: Callable[[str], None] | None = None,
                 notifier: SdNotify | None = None) -> None:
        self.cfg, self.id = cfg, drone_id
        self.core = DroneCore(cfg, drone_id, autostart, link.instance)
        self.autopilot, self.link, self.log = autopilot, link, log
        self.clock: Clock = clock or SystemClock()
        self.say = say or DroneLog(drone_id)
        if isinstance(self.say, DroneLog):
            self.say.state_of = lambda: self.core.state.label
        self.notifier = notifier or SdNotify(None)  # systemd's READY/WATCHDOG (sdnotify.py)
        self.actions: asyncio.Queue[Action] = asyncio.Queue()
        self.signals = 0
        self.shutdown_deadline_s = math.inf
        self.gave_up = False
        self.overruns = 0
        self.ticks = 0
        self._wake: asyncio.Future[None] | None = None  # ends the control loop's wait early
        self._wake_after_s = math.inf
        self.publish_errors = 0
        self.log_warned = False
        #: Where the flight log is written (preflight checks its disk); ``None``: not a file.
        self.log_dir: Path | None = None
        self._signalled = asyncio.Event()
        self._perform: dict[Action, Callable[[], Awaitable[None]]] = {
            Action.PREFLIGHT: self._preflight, Action.ARM: self._arm,
            Action.TAKEOFF: self._takeoff, Action.START_OFFBOARD: self._start_offboard,
            Action.LAND: autopilot.land, Action.HOLD: autopilot.hold,
            Action.RETURN: autopilot.return_to_launch,
        }

    @property
    def exit_code(self) -> int:
        """0 after a normal ending, 1 after a failure, a give-up or no ending at all; 3 after a
        normal ending whose flight log could not be written to the end."""
        code = self.core.exit_code
        if self.gave_up or code is None:
            return 1
        return EXIT_LOG_INCOMPLETE if code == 0 and self.log.failed is not None else code

    def warn(self, text: str) -> None:
        """Say ``text`` at warning level (a fault, a refusal, a failsafe)."""
        say = self.say
        say(text, logging.WARNING) if isinstance(say, DroneLog) else say(text)

    # --- inputs and actions ----------------------------------------------------------------
    def feed(self, inp: Input) -> None:
        """An input from outside a tick (an action's outcome, a signal)."""
        try:
            actions = self.core.handle(inp, self.clock.monotonic())
        except TransitionRefused as exc:
            self.warn(f"ignored: {exc}")
            return
        moved = f"{inp.value} → {self.core.state.label}"
        (self.warn if self.core.state is State.FAILSAFE else self.say)(moved)
        for a in actions:
            self.actions.put_nowait(a)

    def on_signal(self) -> None:
        self.signals += 1
        self._signalled.set()
        if self.signals == 1:
            land = self.cfg.flight.on_signal == "land"
            self.say(f"signal: {'leaving formation to land' if land else 'holding'} "
                     f"(within {self.cfg.flight.shutdown_timeout_s:g} s)")
            self.shutdown_deadline_s = (self.clock.monotonic()
                                        + self.cfg.flight.shutdown_timeout_s)
            self.feed(Input.SIGNAL_LAND if land else Input.SIGNAL_HOLD)
        else:
            self.say("second signal: landing now and exiting")
            self.shutdown_deadline_s = -math.inf

    async def worker(self) -> None:
        while True:
            action = await self.actions.get()
            try:
                await self.perform(action)
            except LinkError as exc:
                self.warn(f"{action.value} failed: {exc}")
            finally:
                self.actions.task_done()

    async def perform(self, action: Action) -> None:
        """Carry out one action of the core's; its outcome goes back in as an input."""
        run = self._perform.get(action)
        if run is not None:  # EXIT_OK / EXIT_FAILED are the core's own business
            await run()

    async def _preflight(self) -> None:
        """``companion preflight``'s checklist (checklist/facts.py), after listening to the
        swarm (another companion of this id is heard before anything touches the vehicle:
        drone/identity.py); a fail refuses to arm. Says the fence, warns, fails, the count."""
        core = self.core
        while core.state is State.PREFLIGHT and core.identity.listening(
                self.clock.monotonic(), core.started_s):
            await self.clock.sleep(0.05)  # (it listens 1.5 s: LISTEN_BEFORE_START_S)
        if core.identity.dup_since_s is not None or core.state is not State.PREFLIGHT:
            return  # refused to fly with this id (the core exits), or stopped meanwhile
        lines, params = await checklist(self.cfg, self.id, self.autopilot, self.clock,
                                        lambda: swarm_facts(self.link, self.clock),
                                        log_dir_facts(self.log_dir), wait_s=RUN_CHECKLIST_WAIT_S,
                                        upload=True)
        core.vehicle = VehicleFacts.of(params)  # announced: the others plan its orphan
        for line in lines:
            if line.verdict is not Verdict.PASS or line.name == "px4.geofence":
                self.say(f"preflight: {line}")
        self.say(f"preflight: {summary(lines)}")
        problems = failed(lines)
        self.feed(Input.PREFLIGHT_FAILED if problems else Input.PREFLIGHT_OK)
        if not problems:
            self.say("ready" + ("" if self.core.autostart else ": waiting for 'start'"))
            self.notifier.ready()

    async def _arm(self) -> None:
        st = self.autopilot.status()
        if st.armed and st.in_air:  # a restarted companion: its vehicle kept flying
            self.say("the vehicle is armed and in the air already: rejoining the formation")
            self.core.on_rejoin(self.autopilot.latest())
            self.feed(Input.ARMED)
            return
        try:
            await self.autopilot.arm()
        except AutopilotRefused as exc:
            self.warn(str(exc))
            self.feed(Input.ARM_FAILED)
            return
        self.core.on_armed(self.autopilot.latest())
        self.feed(Input.ARMED)

    async def _takeoff(self) -> None:
        if self.autopilot.status().in_air:  # rejoining: no take-off
            self.feed(Input.TAKEOFF_DONE)
            return
        try:
            await self.autopilot.takeoff(self.cfg.mavlink.takeoff_altitude_m)
        except AutopilotRefused as exc:
            self.warn(str(exc))
            self.feed(Input.TAKEOFF_FAILED)

    async def _start_offboard(self) -> None:
        ap = self.autopilot
        sample = ap.latest()
        if sample is not None:  # PX4 takes offboard only with a setpoint stream running
            ap.send_setpoint(self.core.kind, sample.pos_ned_m, ZERO, ZERO)
        try:
            await ap.start_offboard()
        except AutopilotRefused as exc:
            self.warn(str(exc))
            self.feed(Input.OFFBOARD_FAILED)
            return
        self.core.on_offboard_started(self.clock.monotonic())

    # --- the control loop ----------------------------------------------------------------
    def observe(self) -> Observation:
        """This tick's observation: one read of the autopilot and one of the link."""
        ap = self.autopilot
        return Observation(self.clock.monotonic(), self.clock.unix(), ap.latest(), ap.status(),
                           self.link.snapshot())

    def tick(self) -> None:
        obs = self.observe()
        out = self.core.tick(obs)
        for note in out.notes:
            self.say(note)
        for a in out.actions:
            self.actions.put_nowait(a)
        latency_ms = self._stream(out, obs)
        self._publish(out)
        if out.row is not None:
            out.row.latency_ms = latency_ms
            self.log.write(out.row)
            self.check_log()

    def check_log(self) -> None:
        """Say once that the flight log stopped (disk full, …); the flight goes on regardless."""
        if self.log.failed is not None and not self.log_warned:
            self.log_warned = True
            self.warn(f"flight log stopped, flying on: {self.log.failed}")

    def _stream(self, out: TickOut, obs: Observation) -> float:
        """Send the tick's setpoint; the sample→setpoint latency in ms (NaN: none sent, or a
        stop after the stream ended: companion.drone.mode_confirm.STOP_STREAM_S)."""
        sp, sample = out.setpoint, obs.sample
        if sp is None:
            return math.nan
        try:
            self.autopilot.send_setpoint(sp.kind, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)
        except (ValueError, LinkError) as exc:  # the core fails safe on the next ticks
            self.warn(f"setpoint not sent: {exc}")
            return math.nan
        if sample is None or self.core.state not in STREAMING:
            return math.nan
        return (self.clock.monotonic() - sample.arrival_s) * 1e3

    def _publish(self, out: TickOut) -> None:
        try:
            if out.state_msg is not None:
                if out.state_due:
                    self.link.publish_state(out.state_msg)
                if out.roster_due:
                    self.link.publish_roster(out.state_msg)
            self.link.set_neighbours(*out.neighbours)
        except (ProtocolError, LinkError) as exc:
            self.publish_errors += 1
            if self.publish_errors == 1:
                self.warn(f"neighbour link: {exc} (further errors counted, not shown)")

    async def control_loop(self) -> None:
        """Tick until the flight is over: at each deadline of the phase-locked clock, or
        earlier when the position sample it waits for arrives (the autopilot's ``on_sample``
        hook), so a sample waits a thread hop for its setpoint, not the clock's lead."""
        clock = self.clock
        period_s = 1.0 / self.cfg.control.rate_hz
        pace = TickClock(period_s, clock.monotonic(), lead_s=SAMPLE_LEAD * period_s)
        loop = asyncio.get_running_loop()

        def on_sample() -> None:  # on the autopilot's thread
            with contextlib.suppress(RuntimeError):  # the loop closed under a late sample
                loop.call_soon_threadsafe(self._sample_arrived)

        self.autopilot.on_sample = on_sample
        try:
            while not self.core.machine.done:
                self.tick()
                self.ticks += 1
                sample = self.autopilot.latest()
                pace.observe(sample.arrival_s if sample is not None else None)
                now = clock.monotonic()
                self.notifier.watchdog(now)
                why = self._why_give_up(now)
                if why:
                    await self.give_up(why)
                    return
                deadline = pace.advance(now)
                self.overruns = pace.overruns
                # a sample earlier than half a period before the deadline, or than half a
                # period after this tick, came late for this one: it makes no second tick
                self._wake_after_s = max(deadline, now + period_s) - SAMPLE_WINDOW * period_s
                self._wake = loop.create_future()
                await clock.sleep(max(deadline - clock.monotonic(), 0.0), self._wake)
        finally:
            self.autopilot.on_sample = None
            self._wake = None

    def _sample_arrived(self) -> None:
        """A new position sample (on the loop): tick now if it is the one the next tick
        waits for."""
        wake = self._wake
        if wake is not None and not wake.done() and self.clock.monotonic() >= self._wake_after_s:
            wake.set_result(None)

    def _why_give_up(self, now_s: float) -> str | None:
        if self.signals >= 2:
            return "second signal"
        if now_s >= self.shutdown_deadline_s:
            return "shutdown took too long"
        if (self.core.state is State.FAILSAFE
                and now_s - self.core.entered_s > self.cfg.flight.shutdown_timeout_s):
            return "failsafe did not end in a landing"
        return None

    async def give_up(self, why: str) -> None:
        self.warn(f"{why}: commanding land and exiting")
        if self.core.state in AIRBORNE:
            try:
                await wait_for(self.clock, self.autopilot.land(), FINAL_LAND_TIMEOUT_S)
            except (LinkError, TimeoutError) as exc:
                self.warn(f"land failed: {exc}")
        self.gave_up = True

    async def _connect(self) -> int | None:
        """Connect; ``None`` when connected, else the exit code (1 failed, 130 a signal)."""
        timeout = self.cfg.mavlink.connect_timeout_s
        self.say(f"connecting to the autopilot (timeout {timeout:g} s)")

        async def connect() -> None:
            await self.autopilot.connect(timeout)
            await self.autopilot.set_position_rate(self.cfg.control.rate_hz)

        attempt = asyncio.ensure_future(wait_for(self.clock, connect(),
                                                 timeout + CONNECT_SLACK_S))
        signalled = asyncio.ensure_future(self._signalled.wait())
        try:
            await asyncio.wait({attempt, signalled}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            signalled.cancel()
        if not attempt.done():  # a signal while connecting ends the wait at once
            attempt.cancel()
            with contextlib.suppress(asyncio.CancelledError, LinkError, TimeoutError):
                await attempt
            self.say("interrupted while connecting")
            return EXIT_INTERRUPTED
        try:
            attempt.result()
        except (LinkError, TimeoutError) as exc:
            self.warn(f"cannot connect: {exc or 'timed out'}")
            self.feed(Input.CONNECT_FAILED)
            return 1
        self.feed(Input.CONNECTED)
        return None

    async def run(self, handle_signals: bool = True) -> int:
        """Connect, fly until done, return the exit code. Closes the flight log.

        ``handle_signals``: take SIGINT/SIGTERM (one process, one drone); tests that fly
        several shells in one event loop call :meth:`on_signal` themselves.
        """
        loop = asyncio.get_running_loop()
        signals = (signal.SIGINT, signal.SIGTERM) if handle_signals else ()
        for sig in signals:
            loop.add_signal_handler(sig, self.on_signal)
        worker = asyncio.create_task(self.worker())
        try:
            failed = await self._connect()
            if failed is not None:
                return failed
            await self.control_loop()
            try:  # let the last actions (a hold on SIGTERM, say) reach the autopilot
                await wait_for(self.clock, self.actions.join(), FINAL_LAND_TIMEOUT_S)
            except TimeoutError:
                self.warn("some final actions did not complete")
            self.say(f"done in state {self.core.state.label}, exit {self.exit_code}")
            return self.exit_code
        finally:
            worker.cancel()
            self.notifier.stopping()
            for sig in signals:
                loop.remove_signal_handler(sig)
            self.log.close()
            c = self.link.counters()
            self.say(f"link: {c.received} messages received, {c.rejected} rejected; "
                     f"{self.overruns} control overruns in {self.ticks} ticks; separation "
                     f"guard active {self.core.guard.activations} times")
