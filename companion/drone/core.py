"""One drone's logic, tick by tick, without I/O: observations in, setpoint and actions out.

:class:`DroneCore` owns the flight state machine, the controller and the ring choice. The
asyncio shell (:mod:`companion.app`) feeds it the latest position sample, the autopilot's
status and the neighbour link, performs the actions it returns (arm, take off, …) and reports
their outcome back as inputs. Unit tests drive it with fakes and a simulated clock.

Joining is the formation law itself with ``limits.join_speed_m_s`` as its speed limit: from
wherever the drone is, it flies to the curve point at its own phase at bounded speed, so there
is no setpoint jump when it reaches the curve and the full limits take over.

Leaving keeps drones apart when the whole swarm lands at once: each drone first climbs
straight up to its own transit layer, crosses at that height to above its take-off spot, and
only then lands. Layers are ``LAYER_GAP_M`` apart, starting ``LAYER_GAP_M`` above the curve's
top, and handed out by the drones' heights when they leave (the highest drone gets the highest
layer, from the roster's positions), so climbs never pass each other; drones share a layer only
when the geofence ceiling leaves fewer layers than drones. The separation guard
(:func:`companion.core.control.separation_push`) covers what layering cannot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from companion.config import SwarmConfig
from companion.core.control import Limits, StepOut, goto_step, separation_push
from companion.core.ops import SCALAR
from companion.core.ring import extrapolate_phase, ring_neighbours
from companion.core.safety import highest_altitude_m
from companion.flight.checks import (
    outside_geofence,
    position_stale,
    position_valid,
    preflight_problems,
)
from companion.flight.machine import (
    AIRBORNE,
    IN_RING,
    OPERATOR_COMMANDS,
    STREAMING,
    Action,
    FlightMachine,
    Input,
    State,
    TransitionRefused,
)
from companion.link.autopilot import AutopilotStatus, PositionSample, SetpointKind, Vec3
from companion.link.neighbours import NeighbourLink
from companion.link.wire import AgentState

JOIN_TOLERANCE_M = 0.3
JOIN_SETTLE_S = 1.0
TAKEOFF_FRACTION = 0.9
TAKEOFF_TIMEOUT_S = 40.0
LEAVE_TOLERANCE_M = 0.4
LEAVE_TIMEOUT_S = 60.0
LINK_GRACE_S = 1.5
OFFBOARD_GRACE_S = 2.0
ROSTER_PERIOD_S = 0.5
ROSTER_MAX_AGE_S = 3.0
CARROT_M = 1.0
LAYER_GAP_M = 1.0
JOIN_GUARD_FACTOR = 1.5
RING_CODES = frozenset(int(s) for s in IN_RING)
AIRBORNE_CODES = frozenset(int(s) for s in AIRBORNE)


@dataclass(frozen=True, slots=True)
class Setpoint:
    kind: SetpointKind
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3


@dataclass
class TickOut:
    """What one tick decided. ``row`` is the flight-log row (the shell adds ``latency_ms``)."""

    actions: list[Action] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    setpoint: Setpoint | None = None
    state_msg: AgentState | None = None
    roster_due: bool = False
    neighbours: tuple[int | None, int | None] = (None, None)
    row: dict[str, Any] | None = None


class DroneCore:
    """The flight of drone ``drone_id`` under ``cfg``. Times: monotonic s and UNIX s."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, autostart: bool = False) -> None:
        self.cfg, self.id, self.autostart = cfg, drone_id, autostart
        self.machine = FlightMachine()
        self.ctl = cfg.controller()
        self.join_ctl = replace(self.ctl, limits=Limits(cfg.limits.accel_max_m_s2,
                                                        cfg.limits.join_speed_m_s))
        self.leave_limits = self.join_ctl.limits
        self.kind: SetpointKind = cfg.control.setpoint
        self.seq = 0
        self.now_s = 0.0
        self.entered_s = 0.0
        self.home_ned_m: Vec3 | None = None
        self.leave_legs: list[Vec3] = []
        self._others: list[tuple[int, Vec3]] = []  # airborne drones seen this tick
        self.offboard_since: float | None = None
        self._link_down_since: float | None = None
        self._settle_since: float | None = None
        self._last_roster = -math.inf
        self.n_live = 1
        self.exit_code: int | None = None
        self.nearest_m = math.inf
        self._guarding = False

    @property
    def state(self) -> State:
        return self.machine.state

    # --- inputs --------------------------------------------------------------------------
    def handle(self, inp: Input, out: TickOut | None = None,
               now_s: float | None = None) -> tuple[Action, ...]:
        """Apply one input; raise :class:`TransitionRefused` if the state does not take it.

        ``now_s`` (monotonic) is the time of the input when it comes from outside a tick.
        """
        if now_s is not None:
            self.now_s = now_s
        before = self.machine.state
        actions = self.machine.handle(inp)
        if self.machine.state is not before:
            self.entered_s = self.now_s
            self._settle_since = None
            if self.machine.state is State.LEAVING:
                self.leave_legs = []
        for a in actions:
            if a is Action.START_OFFBOARD:
                self.offboard_since = None  # until the shell reports the switch
            elif a is Action.EXIT_OK:
                self.exit_code = 0
            elif a is Action.EXIT_FAILED:
                self.exit_code = 1
        if out is not None:
            out.actions.extend(actions)
            out.notes.append(f"{inp.value}: {before.label} → {self.machine.state.label}")
        return actions

    def try_handle(self, inp: Input, out: TickOut) -> bool:
        try:
            self.handle(inp, out)
        except TransitionRefused as exc:
            out.notes.append(f"ignored: {exc}")
            return False
        return True

    def preflight(self, sample: PositionSample | None, status: AutopilotStatus) -> list[str]:
        return preflight_problems(self.cfg, sample, status, self.now_s)

    def on_armed(self, sample: PositionSample | None) -> None:
        if sample is not None:
            self.home_ned_m = sample.pos_ned_m

    def on_offboard_started(self) -> None:
        self.offboard_since = self.now_s

    # --- one tick ------------------------------------------------------------------------
    def tick(self, now_s: float, unix_s: float, sample: PositionSample | None,
             status: AutopilotStatus, link: NeighbourLink) -> TickOut:
        self.now_s = now_s
        out = TickOut()
        for cmd in link.poll_commands():
            inp = OPERATOR_COMMANDS.get(cmd.command)
            if inp is not None:
                out.notes.append(f"operator: {cmd.command}")
                self.try_handle(inp, out)
        self._observe(sample, status, out)

        if sample is None or not position_valid(sample):
            return out  # nothing to steer by (streaming states have just failed safe)
        pos, vel = sample.pos_ned_m, sample.vel_ned_m_s
        phase = float(self.ctl.phase(*pos, xp=SCALAR))
        lead_ph = lag_ph = math.nan
        lead_id = lag_id = None
        others = self._newest_others(link, unix_s)
        phases = self._ring_phases(others, unix_s)
        in_ring = self.state in IN_RING
        self.n_live = len(phases) + (1 if in_ring else 0)
        if in_ring and phases:
            lead_id, lag_id = ring_neighbours(self.id, phase, phases)
            lead_ph = self._fresh_phase(link, lead_id, unix_s, phases)
            lag_ph = self._fresh_phase(link, lag_id, unix_s, phases)
            if math.isnan(lead_ph) or math.isnan(lag_ph):
                lead_ph = lag_ph = math.nan  # half a ring is no ring: fly at the nominal rate
        out.neighbours = (lead_id, lag_id)
        push = self._separation(others, pos, out) if self.state in STREAMING else (
            0.0, 0.0, 0.0)

        step: StepOut | None = None
        rate, pos_err = 0.0, math.nan
        row: dict[str, Any] = {}
        if self.state in (State.JOINING, State.FORMATION):
            ctl = self.join_ctl if self.state is State.JOINING else self.ctl
            step = ctl.step(pos, vel, lead_ph, lag_ph, SCALAR, push)
            rate = float(step.phase_rate_rad_s)
            out.setpoint = self._setpoint(pos, step.pos_ref_ned_m, step.vel_ref_ned_m_s,
                                          step.acc_ref_ned_m_s2, step.vel_cmd_ned_m_s,
                                          step.acc_cmd_ned_m_s2)
            row.update(self._ref_columns(step.pos_ref_ned_m, step.vel_ref_ned_m_s,
                                         step.acc_cmd_ned_m_s2, int(step.saturation)))
            pos_err = math.dist(pos, _floats(step.pos_ref_ned_m))
            if self.state is State.JOINING:
                self._check_joined(pos_err, out)
        elif self.state is State.LEAVING:
            out.setpoint = self._leave(pos, vel, push, out)

        self.seq += 1
        out.state_msg = AgentState(self.id, self.seq & 0xFFFF_FFFF, unix_s, phase, rate,
                                   int(self.state), max(1, self.n_live), pos_err, pos)
        out.roster_due = now_s - self._last_roster >= ROSTER_PERIOD_S
        if out.roster_due:
            self._last_roster = now_s
        row.update({
            "t_s": unix_s, "id": self.id, "state": self.state.label, "phase_rad": phase,
            "phase_rate_rad_s": rate, "lead_id": lead_id if lead_id is not None else -1,
            "lead_phase_rad": lead_ph, "lag_id": lag_id if lag_id is not None else -1,
            "lag_phase_rad": lag_ph, "n_live": max(1, self.n_live),
            "x_m": pos[0], "y_m": pos[1], "z_m": pos[2],
            "vx_m_s": vel[0], "vy_m_s": vel[1], "vz_m_s": vel[2],
        })
        out.row = row
        return out

    # --- helpers -------------------------------------------------------------------------
    def _newest_others(self, link: NeighbourLink, unix_s: float) -> dict[int, AgentState]:
        """Every other live drone's newest state (full-rate if newer than the roster's),
        dropping those older than ``ROSTER_MAX_AGE_S``."""
        newest = {}
        for agent_id, st in link.roster().items():
            if agent_id == self.id:
                continue
            latest = link.latest(agent_id)
            if latest is not None and latest.state.time_s > st.time_s:
                st = latest.state
            if unix_s - st.time_s <= ROSTER_MAX_AGE_S:
                newest[agent_id] = st
        return newest

    @staticmethod
    def _ring_phases(others: dict[int, AgentState], unix_s: float) -> dict[int, float]:
        """Phases now of the other drones that take part in the ring."""
        return {
            agent_id: extrapolate_phase(st.phase_rad, st.phase_rate_rad_s, st.time_s, unix_s,
                                        ROSTER_MAX_AGE_S)
            for agent_id, st in others.items() if st.flight_state in RING_CODES
        }

    def _fresh_phase(self, link: NeighbourLink, agent_id: int, unix_s: float,
                     phases: dict[int, float]) -> float:
        """A neighbour's phase extrapolated to now, or NaN if its news is too old."""
        if agent_id == self.id:
            return math.nan
        latest = link.latest(agent_id)
        timeout = self.cfg.flight.neighbour_timeout_s
        if latest is not None and self.now_s - latest.rx_mono_s <= timeout:
            st = latest.state
            return extrapolate_phase(st.phase_rad, st.phase_rate_rad_s, st.time_s, unix_s,
                                     timeout)
        # not subscribed yet (just re-linked): the roster's phase, if it is recent enough
        roster = link.roster().get(agent_id)
        if roster is not None and unix_s - roster.time_s <= timeout:
            return phases[agent_id]
        return math.nan

    def _observe(self, sample: PositionSample | None, status: AutopilotStatus,
                 out: TickOut) -> None:
        st, now = self.state, self.now_s
        if st not in (State.CONNECTING, State.DONE) and not status.connected:
            if self._link_down_since is None:
                self._link_down_since = now
            elif now - self._link_down_since > LINK_GRACE_S:
                self.try_handle(Input.LINK_LOST, out)
                return
        else:
            self._link_down_since = None
        if st in STREAMING:
            if position_stale(sample, now, self.cfg.flight.position_timeout_s):
                self.try_handle(Input.POSITION_LOST, out)
                return
            if (self.offboard_since is not None and now - self.offboard_since > OFFBOARD_GRACE_S
                    and status.flight_mode != "OFFBOARD"):
                out.notes.append(f"autopilot left offboard (mode {status.flight_mode})")
                self.try_handle(Input.OFFBOARD_LOST, out)
                return
        if sample is None or not position_valid(sample):
            return
        fenced = st in AIRBORNE and st is not State.FAILSAFE
        if fenced and outside_geofence(self.cfg, sample.pos_ned_m):
            self.try_handle(Input.GEOFENCE, out)
            return
        if st is State.TAKING_OFF:
            home_d = self.home_ned_m[2] if self.home_ned_m else 0.0
            climbed = home_d - sample.pos_ned_m[2]
            if climbed >= TAKEOFF_FRACTION * self.cfg.mavlink.takeoff_altitude_m:
                self.try_handle(Input.TAKEOFF_DONE, out)
            elif now - self.entered_s > TAKEOFF_TIMEOUT_S:
                self.try_handle(Input.TAKEOFF_FAILED, out)
        elif st is State.FORMATION:
            limit = self.cfg.flight.formation_duration_s
            if limit > 0 and now - self.entered_s >= limit:
                self.try_handle(Input.FORMATION_TIME_UP, out)
        elif (st in (State.LANDING, State.RETURNING, State.FAILSAFE)
              and not status.armed and not status.in_air):
            self.try_handle(Input.LANDED, out)

    def _check_joined(self, err: float, out: TickOut) -> None:
        if err > JOIN_TOLERANCE_M:
            self._settle_since = None
        elif self._settle_since is None:
            self._settle_since = self.now_s
        elif self.now_s - self._settle_since >= JOIN_SETTLE_S:
            self.try_handle(Input.ON_CURVE, out)

    def _transit_altitude(self, pos: Vec3) -> float:
        """My layer: by my height's rank among the airborne drones (ties broken by id)."""
        lim = self.cfg.limits
        base = highest_altitude_m(self.ctl.curve, self.ctl.frame) + LAYER_GAP_M
        layers = max(1, int((lim.geofence_max_altitude_m - 1.0 - base) // LAYER_GAP_M) + 1)
        me = (-pos[2], self.id)
        rank = sum(1 for i, p in self._others if math.isfinite(p[2]) and (-p[2], i) < me)
        return base + LAYER_GAP_M * (rank % layers)

    def _separation(self, others: dict[int, AgentState], pos: Vec3, out: TickOut) -> Vec3:
        """The guard's push away from any airborne drone closer than the guard distance."""
        self._others = [(i, st.pos_ned_m) for i, st in others.items()
                        if st.flight_state in AIRBORNE_CODES]
        sc = self.cfg.safety
        # joining drones cross the swarm on paths nobody planned: give them a wider berth
        guard = sc.separation_guard_m * (JOIN_GUARD_FACTOR if self.state is State.JOINING
                                         else 1.0)
        push, self.nearest_m = separation_push(pos, [p for _, p in self._others], guard,
                                               sc.avoid_speed_m_s, tie_up=self.id % 2 == 1)
        guarding = push != (0.0, 0.0, 0.0)
        if guarding and not self._guarding:
            out.notes.append(f"separation guard: another drone {self.nearest_m:.2f} m away")
        self._guarding = guarding
        return push

    def _leave(self, pos: Vec3, vel: Vec3, push: Vec3, out: TickOut) -> Setpoint:
        if not self.leave_legs:
            home = self.home_ned_m or pos
            down = -self._transit_altitude(pos)
            self.leave_legs = [(pos[0], pos[1], down), (home[0], home[1], down)]
        target = self.leave_legs[0]
        vcmd, acmd, _ = goto_step(pos, vel, target, self.ctl.gains, self.leave_limits, SCALAR,
                                  push)
        arrived = math.dist(pos, target) < LEAVE_TOLERANCE_M and math.hypot(*vel) < 0.3
        if arrived and len(self.leave_legs) > 1:
            self.leave_legs.pop(0)
        elif arrived or self.now_s - self.entered_s > LEAVE_TIMEOUT_S:
            self.try_handle(Input.LEFT, out)
        zero = (0.0, 0.0, 0.0)
        return self._setpoint(pos, target, zero, zero, vcmd, acmd)

    def _setpoint(self, pos: Vec3, ref_pos: Any, ref_vel: Any, ref_acc: Any, vel_cmd: Any,
                  acc_cmd: Any) -> Setpoint:
        f = _floats
        if self.kind == "acceleration":
            return Setpoint("acceleration", f(ref_pos), f(vel_cmd), f(acc_cmd))
        if self.kind == "velocity":
            return Setpoint("velocity", f(ref_pos), f(vel_cmd), f(acc_cmd))
        # pva for PX4's own controller: the reference itself, or a carrot 1 m ahead on the
        # way when it is far (so PX4 does not rush to a distant point)
        rp = f(ref_pos)
        gap = math.dist(pos, rp)
        if gap <= CARROT_M:
            return Setpoint("pva", rp, f(ref_vel), f(ref_acc))
        k = CARROT_M / gap
        carrot = (pos[0] + k * (rp[0] - pos[0]), pos[1] + k * (rp[1] - pos[1]),
                  pos[2] + k * (rp[2] - pos[2]))
        return Setpoint("pva", carrot, f(vel_cmd), (0.0, 0.0, 0.0))

    @staticmethod
    def _ref_columns(ref_pos: Any, ref_vel: Any, acc_cmd: Any, sat: int) -> dict[str, Any]:
        return {
            "xd_m": ref_pos[0], "yd_m": ref_pos[1], "zd_m": ref_pos[2],
            "vxd_m_s": ref_vel[0], "vyd_m_s": ref_vel[1], "vzd_m_s": ref_vel[2],
            "ax_cmd_m_s2": acc_cmd[0], "ay_cmd_m_s2": acc_cmd[1], "az_cmd_m_s2": acc_cmd[2],
            "saturated": sat,
        }


def _floats(v: Any) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))
