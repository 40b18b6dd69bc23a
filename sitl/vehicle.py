"""One simulated vehicle, sans-I/O: MAVLink messages in, encoded MAVLink bytes out.

A :class:`Vehicle` owns a :class:`~sitl.state.VehicleState` (``vs``: the truth, one
:class:`~sitl.peer_link.Link` per peer — the offboard/companion link and the ground-station
link —, parameters, faults, counters, the reported mode and estimate, the reported frame) and
composes the parts that work on it:

* :class:`~sitl.navigator.Autopilot` — mode entry, estimate, failsafes, position controller,
  RTL;
* :class:`~sitl.mavlink_io.MavlinkIO` — MAVLink input (dispatch, setpoints, parameters; the
  commands in ``sitl.mav_commands``) and acks;
* ``sitl.telemetry`` — the streams, their encoders and STATUSTEXT;
* :class:`~sitl.fence.Geofence` — the uploaded fence (mission protocol) and its breach check.

The parts never see the vehicle: what one of them decides that another must carry out comes
back here as an intent (:data:`sitl.mavlink_io.Intent`) or a result (a
:class:`~sitl.fence.Breach`), and :class:`Vehicle` routes it.

The fleet (``sitl.fleet``) feeds it received datagrams with :meth:`Vehicle.receive`, advances it
with :meth:`Vehicle.tick`, queues due telemetry with :meth:`Vehicle.telemetry`, and drains
``link.outbox``. Nothing here touches a socket or a clock: times ``now`` are seconds on the
fleet's clock (boot = 0). Frames: see ``sitl.state``.
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import mav_commands, modes, physics
from .airframe.sensing import PROFILES, Sensing
from .faults import ActiveFaults
from .fence import MISSION_HANDLERS, Breach, Geofence
from .fleet_config import DEFAULT_HOME
from .intervals import IntervalHistogram
from .mavlink_io import Command, Intent, MavlinkIO, Mission, NewSetpoint, ParamsChanged
from .modes import Input, State
from .navigator import Autopilot, Demand
from .params import ParamTable, default_params
from .peer_link import Link
from .state import LLA, Counters, VehicleState
from .telemetry import gcs_rates, onboard_rates, send_due, send_heartbeat, send_stream, statustext

BATTERY_DRAIN_PCT_S = 100.0 / 1200.0  # 20 minutes of flight when armed


class Vehicle:
    """A PX4-like vehicle. Times ``now`` are seconds on the fleet's clock (boot = 0)."""

    def __init__(
        self,
        *,
        sysid: int,
        spawn_ne: tuple[float, float],
        origin_ned: physics.Vec3 = (0.0, 0.0, 0.0),
        home_lla: LLA = DEFAULT_HOME,
        seed: int = 0,
        offboard_loss: str = "hold",
        params: dict[str, float] | None = None,
        attitude_hz: float = 50.0,
        lag_s: float = 0.0,
        pos_noise_m: float = 0.0,
        vel_noise_m_s: float = 0.0,
        wind_m_s2: float = 0.0,
        links: tuple[str, ...] = ("offboard", "gcs"),
        battery_pct: float = 100.0,
        sensing: str | None = None,
        rigid_body: bool = False,
    ) -> None:
        self.vs = VehicleState(
            sysid=sysid, spawn=(spawn_ne[0], spawn_ne[1], 0.0), home_lla=home_lla,
            origin=origin_ned, rng=random.Random(seed * 7919 + sysid),
            body=physics.Body(pos=[spawn_ne[0], spawn_ne[1], 0.0]),
            lag_s=lag_s, pos_noise_m=pos_noise_m, vel_noise_m_s=vel_noise_m_s,
            gust=physics.Gust(sigma_m_s2=wind_m_s2),
            params=ParamTable(default_params(sysid, offboard_loss), params),
            links=[Link(n, onboard_rates(attitude_hz) if n == "offboard" else gcs_rates(), sysid)
                   for n in links],
            battery_pct=battery_pct, rigid_body=rigid_body,
            sensing=None if sensing is None else Sensing(PROFILES[sensing], seed * 7919 + sysid),
        )
        self.params_version = 0  # counts parameter changes (the multirotor engine re-reads)
        self.autopilot = Autopilot(self.vs)
        self.io = MavlinkIO(self.vs)
        self.fence = Geofence(self.vs)

    # ---------------------------------------------------------------- the shared state
    @property
    def sysid(self) -> int:
        return self.vs.sysid

    @property
    def spawn(self) -> physics.Vec3:
        return self.vs.spawn

    @property
    def home_lla(self) -> LLA:
        """Latitude/longitude/altitude of the shared frame's origin."""
        return self.vs.home_lla

    @property
    def origin(self) -> physics.Vec3:
        """The reported local frame's origin, in the shared frame."""
        return self.vs.origin

    @property
    def origin_lla(self) -> LLA:
        return self.vs.origin_lla

    @property
    def body(self) -> physics.Body:
        return self.vs.body

    @property
    def params(self) -> ParamTable:
        return self.vs.params

    @property
    def links(self) -> list[Link]:
        return self.vs.links

    @property
    def counters(self) -> Counters:
        return self.vs.counters

    @property
    def events(self) -> list[tuple[float, str]]:
        """(t, text) of mode changes, failsafes and faults."""
        return self.vs.events

    @property
    def now(self) -> float:
        return self.vs.now

    @property
    def battery_pct(self) -> float:
        return self.vs.battery_pct

    @property
    def pos_noise_m(self) -> float:
        return self.vs.pos_noise_m

    @property
    def vel_noise_m_s(self) -> float:
        return self.vs.vel_noise_m_s

    @property
    def faults(self) -> ActiveFaults:
        return self.vs.faults

    @faults.setter
    def faults(self, value: ActiveFaults) -> None:
        self.vs.faults = value

    @property
    def healthy(self) -> bool:
        return self.vs.healthy

    @healthy.setter
    def healthy(self, value: bool) -> None:
        self.vs.healthy = value

    @property
    def on_statustext(self) -> Callable[[int, str], None] | None:
        return self.vs.on_statustext

    @on_statustext.setter
    def on_statustext(self, value: Callable[[int, str], None] | None) -> None:
        self.vs.on_statustext = value

    @property
    def setpoint_intervals(self) -> IntervalHistogram | None:
        return self.vs.setpoint_intervals

    @setpoint_intervals.setter
    def setpoint_intervals(self, value: IntervalHistogram | None) -> None:
        self.vs.setpoint_intervals = value

    # ---------------------------------------------------------------- frames and params
    def set_origin(self, origin_ned: physics.Vec3) -> None:
        """Move the reported local frame's origin (an EKF origin reset, see ``sitl.state``)."""
        self.vs.set_origin(origin_ned)

    def local(self, p: list[float] | physics.Vec3) -> physics.Vec3:
        """Shared-frame point → this vehicle's reported local frame."""
        return self.vs.local(p)

    def shared(self, p: physics.Vec3) -> physics.Vec3:
        """Reported local-frame point → the shared frame."""
        return self.vs.shared(p)

    def param(self, name: str) -> float:
        return self.vs.param(name)

    # ---------------------------------------------------------------- autopilot state
    @property
    def state(self) -> State:
        return self.vs.mode

    @property
    def est_pos(self) -> physics.Vec3:
        """Estimated position, reported local frame (what telemetry and control use)."""
        return self.vs.est_pos

    @property
    def est_vel(self) -> physics.Vec3:
        return self.vs.est_vel

    @property
    def takeoff_alt_m(self) -> float:
        return self.autopilot.takeoff_alt_m

    def setpoints_streaming(self) -> bool:
        return self.autopilot.setpoints_streaming()

    def apply(self, inp: Input) -> modes.Outcome:
        """Run one mode-machine input and perform the entry actions of the new state."""
        return self.autopilot.apply(inp)

    # ---------------------------------------------------------------- MAVLink
    def receive(self, data: bytes, link_index: int) -> None:
        """Parse one datagram from a peer and handle every message in it. Never raises."""
        link = self.vs.links[link_index]
        for msg in self.io.parse(data, link):
            try:
                self._route(self.io.handle(msg, link), link)
            except Exception as e:  # a bug must not kill the fleet
                self.io.failed(e, link)

    def _route(self, intent: Intent, link: Link) -> None:
        """Carry out what handling one message left to do."""
        if isinstance(intent, NewSetpoint):
            self.autopilot.offboard_setpoint(intent.setpoint)
            if self.vs.setpoint_intervals is not None:
                self.vs.setpoint_intervals.event(self.vs.sysid, time.monotonic())
        elif isinstance(intent, Command):
            self._command(intent, link)
        elif isinstance(intent, ParamsChanged):
            self.autopilot.apply_params()
            self.params_version += 1
        elif isinstance(intent, Mission):
            MISSION_HANDLERS[intent.msg.get_type()](self.fence, intent.msg, link)

    def _command(self, c: Command, link: Link) -> None:
        """Run a command's mode-machine input, queue its one COMMAND_ACK, then its stream."""
        reply = c.reply
        refused = False
        if reply.inp is not None:
            out = self.apply(reply.inp)
            refused = not out.accepted
            if refused:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, out.reason, link)
        self.io.ack(link, c.command, mav_commands.ack_result(self.vs, reply, refused), c.src)
        if reply.stream is not None:
            send_stream(self.vs, reply.stream, link)

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """Queue a STATUSTEXT (≤ 50 chars) on one or all links."""
        statustext(self.vs, severity, text, link)

    def send_heartbeat(self) -> None:
        send_heartbeat(self.vs)

    def telemetry(self, now: float) -> None:
        """Queue every stream message that is due at ``now`` on every link."""
        send_due(self.vs, now)

    # ---------------------------------------------------------------- simulation
    def tick(self, now: float, dt: float, external_acc: physics.Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Advance the vehicle by ``dt``: failsafes, mode logic, controller, physics."""
        vs = self.vs
        vs.now = now
        breach = self.fence.check()
        if breach is not None:
            self._breach(breach)
        ap = self.autopilot
        acc, lim = ap.update()
        gust = vs.gust.step(vs.rng, dt)
        dist = (gust[0] + external_acc[0], gust[1] + external_acc[1],
                gust[2] + external_acc[2])
        armed = vs.mode is not State.DISARMED
        physics.step(vs.body, acc, dt, lim, armed, vs.lag_s, dist)
        ap.after_step(dt)
        if armed:
            vs.battery_pct = max(0.0, vs.battery_pct - BATTERY_DRAIN_PCT_S * dt)

    def demand_tick(self, now: float) -> Demand:
        """The multirotor's half of :meth:`tick` before its physics: failsafes, mode logic and
        the estimate, then what the position controller is asked for."""
        self._pre(now)
        return self.autopilot.update_demand()

    def pre_tick(self, now: float) -> None:
        """:meth:`demand_tick` without the demand (between position-control steps)."""
        self._pre(now)
        self.autopilot.update_logic()

    def post_tick(self, dt: float) -> None:
        """After the physics step: the land detector and friends, the battery."""
        vs = self.vs
        self.autopilot.after_step(dt)
        if vs.mode is not State.DISARMED:
            vs.battery_pct = max(0.0, vs.battery_pct - BATTERY_DRAIN_PCT_S * dt)

    def _pre(self, now: float) -> None:
        self.vs.now = now
        breach = self.fence.check()
        if breach is not None:
            self._breach(breach)

    def _breach(self, b: Breach) -> None:
        """Act on a geofence breach: the event, a critical STATUSTEXT, GF_ACTION's input."""
        self.vs.events.append((self.vs.now, f"geofence breach: {b.why} -> {b.words}"))
        self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Geofence breached, {b.words}")
        if b.inp is not None:
            self.vs.counters.failsafes += 1
            self.apply(b.inp)
