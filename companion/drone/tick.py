"""One drone's logic, tick by tick, without I/O: an observation in, a decision out.

:class:`DroneCore` orchestrates; the policies live beside it, each with its constants (the
package's docstring lists them). What a move of the flight machine does to this bookkeeping is
the machine's to say (:data:`~companion.flight.machine.ON_ENTRY`,
:data:`~companion.flight.machine.ON_ACTION`); :meth:`DroneCore.handle` performs it.
"""

from __future__ import annotations

import math

from companion.config.schema import SwarmConfig
from companion.drone import air_hold, ring_view
from companion.drone.accuracy import AccuracyWatch, clearances, wire_accuracy
from companion.drone.air_hold import AirHold, HoldWhy
from companion.drone.announce import Announcer, empty_row, reference_cells, state_cells
from companion.drone.aside import StepAside
from companion.drone.controllers import Laws
from companion.drone.guard import COLUMN_CLEAR_FACTOR, NO_PUSH, SeparationGuard
from companion.drone.holding import hold_reason
from companion.drone.identity import IdentityWatch
from companion.drone.joining import JoinLegs, join_slots
from companion.drone.leaving import LeavePlan
from companion.drone.mode_confirm import ModeConfirm, stop_setpoint
from companion.drone.observation import Observation, Setpoint, TickOut
from companion.drone.obstacles import ObstacleWatch, Picture
from companion.drone.orphan_plan import VehicleFacts
from companion.drone.overload import LoopWatch, stall
from companion.drone.ring_view import states_of
from companion.drone.scene import Decision, Scene
from companion.drone.setpoints import ZERO, floats, leg_kind, shape
from companion.drone.swarm_clock import SwarmClock
from companion.drone.transit import Transit
from companion.drone.watch import JUMP_FAILSAFE_M, FlightWatch, JoinSettle, JumpWatch
from companion.flight.checks import ACCURACY_FAILSAFE, FAILSAFE_CODES, position_valid
from companion.flight.machine import (
    AIRBORNE,
    IN_RING,
    OPERATOR_COMMANDS,
    STREAMING,
    Action,
    Effect,
    FlightMachine,
    Input,
    State,
    TransitionRefused,
)
from companion.law.control import SAT_APPROACH, Controller, StepOut
from companion.law.ops import SCALAR
from companion.law.safety import accuracy_needed_m, formation_spacing_m, highest_altitude_m
from companion.link.autopilot.protocol import PositionSample, Vec3
from companion.link.swarm.store import Received
from companion.logs.flight_log import NAN, LogRow

FLYING = (State.JOINING, State.FORMATION)


class DroneCore:
    """The flight of drone ``drone_id`` under ``cfg``. Times: monotonic s and UNIX s."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, autostart: bool = False,
                 instance: int = 0) -> None:
        self.cfg, self.id, self.autostart, self.instance = cfg, drone_id, autostart, instance
        self.started_s: float | None = None
        self.machine = FlightMachine()
        self.laws = Laws.of(cfg)
        self.kind = cfg.control.setpoint
        self.curve_top_m = highest_altitude_m(self.ctl.curve, self.ctl.frame)
        #: a column's clearance sideways (guard.py): stepping aside, landing where it is
        self.clear_m = COLUMN_CLEAR_FACTOR * cfg.safety.min_separation_m
        self.guard = SeparationGuard(drone_id, cfg.safety.separation_guard_m,
                                     cfg.safety.avoid_speed_m_s,
                                     approach_1_s=self.ctl.gains.k_x / self.ctl.gains.k_v)
        self.watch = FlightWatch(cfg)
        self.accuracy = AccuracyWatch(accuracy_needed_m(formation_spacing_m(
            self.ctl.curve, len(cfg.swarm.drones)), cfg.safety.min_separation_m))
        self.failsafe = 0  # the last failsafe's code (flight/checks.py's FAILSAFE_REASONS)
        self.jumps = JumpWatch()
        self.loop_watch = LoopWatch(1.0 / cfg.control.rate_hz)
        self.obstacles = ObstacleWatch(cfg.safety.orphan_timeout_s, drone_id,
                                       cfg.flight.neighbour_timeout_s,
                                       curve_top_m=self.curve_top_m)
        self.vehicle = VehicleFacts()  # its PX4's offboard-loss behaviour (orphan_plan.py)
        self.identity = IdentityWatch(cfg, drone_id, instance)
        self.modes = ModeConfirm()
        self.announcer = Announcer(drone_id, instance, cfg.control.state_every_ticks)
        drones = cfg.swarm.drones
        slots = (join_slots(drones, self.ctl.curve, self.ctl.frame, self.curve_top_m,
                            cfg.limits.geofence_max_altitude_m)
                 if drone_id in drones else None)
        self.join = JoinLegs(drone_id, slots, self.curve_top_m, self.clear_m)
        self.transit = Transit(cfg=cfg, drone_id=drone_id, curve_top_m=self.curve_top_m,
                               gains=self.ctl.gains, limits=self.join_ctl.limits,
                               kind=self.kind, ranked=slots is not None)
        self.holding_for: str | None = None
        self.air_hold = AirHold()  # held in the air with a land to come (air_hold.py)
        self.blind = False  # at the last tick it heard none of the drones in the air
        self.holds_own = False  # the formation holds for a reason of this drone's own
        self.clock = SwarmClock()
        self.settle = JoinSettle()
        self.aside = StepAside()  # its point of the curve held, and a step aside from it
        self.entered_s, self.n_live = 0.0, 1
        self.home_ned_m: Vec3 | None = None
        self.offboard_since_s: float | None = None
        self.exit_code: int | None = None
        self.ref_ned_m: Vec3 = (NAN, NAN, NAN)  # the last tick's reference on the curve

    @property
    def state(self) -> State:
        return self.machine.state

    @property
    def ctl(self) -> Controller:
        """The formation law (full limits)."""
        return self.laws.formation

    @property
    def join_ctl(self) -> Controller:
        """The formation law at the join speed."""
        return self.laws.join

    @property
    def leave(self) -> LeavePlan:
        """The current way down (transit layer and legs)."""
        return self.transit.plan

    # --- inputs from outside a tick (action outcomes, signals) ---------------------------
    def handle(self, inp: Input, now_s: float) -> tuple[Action, ...]:
        """Apply one input at ``now_s``; raise :class:`TransitionRefused` if not accepted.
        The machine says what the move does (:data:`~companion.flight.machine.ON_ENTRY`,
        :data:`~companion.flight.machine.ON_ACTION`); this performs it."""
        step = self.machine.step(inp)
        if step.after is State.FAILSAFE and step.before is not State.FAILSAFE:
            self.failsafe = FAILSAFE_CODES.get(inp, self.failsafe)
        for effect in step.effects:
            self._perform(effect, now_s)
        if inp is Input.START and step.before is State.HOLDING:
            self.loop_watch.restart()  # the operator's resume: the loop judged afresh
        if step.after is not step.before:
            self.air_hold.entered(step.after, inp, self.blind)
        return step.actions

    def _perform(self, effect: Effect, now_s: float) -> None:
        if effect is Effect.START_STATE_CLOCK:
            self.entered_s = now_s
        elif effect is Effect.RESTART_SETTLE:
            self.settle.reset()
        elif effect is Effect.DROP_STEP_ASIDE:
            self.aside = StepAside()
        elif effect is Effect.NEW_LEAVE_PLAN:
            self.transit.reset()
        elif effect is Effect.NEW_JOIN:
            self.join.reset()
        elif effect is Effect.MODE_COMMANDED:
            self.modes.commanded(now_s)
        elif effect is Effect.OFFBOARD_PENDING:
            self.offboard_since_s = None  # until the shell reports the switch
        elif effect in (Effect.EXIT_OK, Effect.EXIT_FAILED):
            self.exit_code = 0 if effect is Effect.EXIT_OK else 1

    def on_armed(self, sample: PositionSample | None) -> None:
        """Armed: where it stands now is where it will come back to land."""
        if sample is not None:
            self.home_ned_m = sample.pos_ned_m

    def on_rejoin(self, sample: PositionSample | None) -> None:
        """Started with the vehicle in the air: it will land below where it is now (the frame's
        zero height: PX4's land finds the ground)."""
        if sample is not None:
            self.home_ned_m = (sample.pos_ned_m[0], sample.pos_ned_m[1], 0.0)

    def on_offboard_started(self, now_s: float) -> None:
        self.offboard_since_s = now_s

    def _try(self, inp: Input, now_s: float, d: Decision) -> bool:
        before = self.state
        try:
            d.actions.extend(self.handle(inp, now_s))
        except TransitionRefused as exc:
            d.notes.append(f"ignored: {exc}")
            return False
        d.notes.append(f"{inp.value}: {before.label} → {self.state.label}")
        return True

    # --- one tick ------------------------------------------------------------------------
    def tick(self, obs: Observation) -> TickOut:
        now, d = obs.now_s, Decision()
        if self.started_s is None:
            self.started_s = now
        dup = self.identity.check(obs, self.state, self.machine.done, self.uptime_s(obs),
                                  d.notes)
        if dup is not None:
            self._try(dup, now, d)
        self._operator(obs, d)
        self._watch(obs, d)
        sample = obs.sample
        if sample is None or not position_valid(sample):
            # nothing to steer by (streaming states have just failed safe)
            return TickOut(tuple(d.actions), tuple(d.notes),
                           stop_setpoint(obs, self.state, self.entered_s))
        return self._fly(obs, sample, d)

    def _operator(self, obs: Observation, d: Decision) -> None:
        """The operator's commands of this tick, then ``--autostart``."""
        for cmd in obs.link.commands:
            inp = OPERATOR_COMMANDS.get(cmd.command)
            if inp is not None:
                d.notes.append(f"operator: {cmd.command}")
                gate_ok = inp is not Input.START or self._may_start(obs, d)
                took = gate_ok and self._try(inp, obs.now_s, d)  # (refusals: the roster says)
                self.announcer.tally(cmd.counter, gate_ok, took)
                if took and inp is Input.HOLD and self.state is State.HOLDING:
                    self.air_hold.hold(HoldWhy.OPERATOR)
        if self.autostart and self.state is State.READY and self._may_start(obs, d, quiet=True):
            self._try(Input.START, obs.now_s, d)

    def _watch(self, obs: Observation, d: Decision) -> None:
        """An overloaded loop, the flight watch, the autopilot's mode, a position jump."""
        now = obs.now_s
        overloaded = self.loop_watch.tick(now)
        stalled = stall(self.loop_watch.gap_s, self.cfg.flight.position_timeout_s)
        if stalled:  # the receive side stopped too: the newest sample's age counts from now
            self.watch.resumed_s, overloaded = now, overloaded or stalled
        # (overload.py) once offboard runs (a hold queued behind its start leaves PX4 on the last
        # join setpoint); a stall mid-leave holds, then leaves by the layers, not lands in place
        leaving = stalled and self.state is State.LEAVING
        if (leaving or (overloaded and self.state in FLYING)) and self.offboard_since_s is not None:
            then = "then leaving on" if leaving else "start resumes, land lands"
            d.notes.append(f"{overloaded}: holding (PX4 Hold); {then}")
            if self._try(Input.HOLD, now, d) and leaving:
                self.air_hold.hold_then_leave(HoldWhy.OVERLOAD, now)
            elif not leaving:
                self.air_hold.hold(HoldWhy.OVERLOAD)
        inp, note = self.watch.check(self.state, self.entered_s, now, obs.sample, obs.status,
                                     self.home_ned_m, self.offboard_since_s)
        if note:
            d.notes.append(note)
        if inp is not None:
            self._try(inp, now, d)
        again = self.modes.check(obs, self.state, d.notes)
        if again is not None:
            d.actions.append(again)
        jump, note = self.jumps.check(obs.sample)
        if note:
            d.notes.append(note)
            if jump > JUMP_FAILSAFE_M and self.state in AIRBORNE:
                self._try(Input.POSITION_LOST, now, d)
        degraded, note = self.accuracy.check(obs.status, now)
        d.notes.extend([note] if note else [])
        if degraded and self.state in FLYING and self._try(Input.HOLD, now, d):  # accuracy.py
            self.air_hold.hold_then_leave(HoldWhy.ACCURACY, now)
            self.failsafe = ACCURACY_FAILSAFE

    def _fly(self, obs: Observation, sample: PositionSample, d: Decision) -> TickOut:
        scene, row = self._scene(obs, sample, d), empty_row()
        setpoint, rate, pos_err = self._steer(obs, scene, row, d)
        if self.state not in STREAMING:  # (also one that ended this tick)
            setpoint = stop_setpoint(obs, self.state, self.entered_s)
        return self._report(obs, scene, d, setpoint, (rate, pos_err), row)

    def _scene(self, obs: Observation, sample: PositionSample, d: Decision) -> Scene:
        pos = sample.pos_ned_m
        phase = float(self.ctl.phase(*pos, xp=SCALAR))
        others = ring_view.newest_others(obs.link, self.id, obs.now_s)
        airborne = ring_view.airborne_positions(others)
        clock_note = self.clock.update(others, obs.now_s, obs.unix_s)
        d.notes.extend([clock_note] if clock_note else [])
        pic = self._obstacles(obs, others, d)
        self.n_live, ring = ring_view.ring_of(obs.link, others, self.id, phase,
                                              self.state in IN_RING, obs.now_s,
                                              self.cfg.flight.neighbour_timeout_s)
        push = NO_PUSH
        if self.state in STREAMING:
            crowd = [p for _, p in airborne] + pic.positions
            crossing = self.state is State.JOINING and self.join.plan is None  # by the law
            n = max(len(airborne) + 1, self.n_live, len(self.cfg.swarm.drones))
            unsure, joiners = ring_view.doubtful(others, obs.now_s)
            push, note = self.guard.push(pos, crowd, joining=crossing,
                                         extra_m=clearances(others, self.accuracy.need_m),
                                         spacing_m=formation_spacing_m(self.ctl.curve, n),
                                         unsure=unsure + pic.positions, joiners=joiners)
            d.notes.extend([note] if note else [])
            if self.state in FLYING:  # and the step aside from its point of the curve
                g = self.ctl.gains
                push = self.aside.push(push, pos, self.ref_ned_m, pic.columns, pic.climbs, crowd,
                                       self.clear_m, tie_north=self.id % 2 == 1,
                                       kp_1_s=g.k_x / g.k_v)
                d.notes.extend(self.aside.take_notes())
        return Scene(pos=pos, vel=sample.vel_ned_m_s, phase_rad=phase, others=others,
                      airborne=airborne, pic=pic, ring=ring, push=push,
                      approach=self.guard.approach if self.state in STREAMING else [])

    def _steer(self, obs: Observation, s: Scene, row: LogRow[float], d: Decision
               ) -> tuple[Setpoint | None, float, float]:
        """This tick's setpoint, phase rate (rad/s) and distance to the reference (m)."""
        if self.state is State.JOINING and self.join.flying(self.ctl, obs.now_s,
                                                              states_of(s.others), s.pos):
            plan = self.join.plan
            assert plan is not None
            target, vcmd, acmd = plan.step(obs.now_s, s.pos, s.vel, states_of(s.others),
                                           self.ctl.gains, self.join_ctl.limits, s.push)
            d.notes.extend(plan.notes)
            plan.notes.clear()
            # go-to legs, as the way down: with feedback in PX4 (setpoints.leg_kind)
            return (shape(leg_kind(self.kind), s.pos, target, ZERO, vcmd, acmd, any(s.push),
                          leg=True), 0.0, math.dist(s.pos, target))
        if self.state in FLYING:
            return self._follow_law(obs, s, row, d)
        way_down = self.state in (State.LEAVING, State.HOLDING)
        return self._way_down(obs, s, d) if way_down else None, 0.0, math.nan

    def _way_down(self, obs: Observation, s: Scene, d: Decision) -> Setpoint | None:
        """Leaving by the transit layers (transit.py), or held in the air (PX4 Hold, no
        setpoint) with a land to come (air_hold.py): never straight down onto a drone below."""
        known = air_hold.known_positions(obs.link, s.others, s.pic.positions, self.id)
        below = air_hold.nothing_below(s.pos, known, self.clear_m)
        setpoint, hold = None, self.air_hold
        if self.state is State.LEAVING:
            plan = self.leave
            if hold.land_here and not below and plan.held_at is not None:  # step aside first
                plan.held_at = air_hold.aside_spot(s.pos, known, self.clear_m) or plan.held_at
            setpoint, inp = self.transit.fly(obs.now_s, s.pos, s.vel, s.push, s.airborne,
                                             s.others, s.pic, self.home_ned_m,
                                             (self.entered_s, self.vehicle.plan), d.notes)
            inp = hold.leaving(inp, self.leave.held_at is not None, s.pic.blind, below)
        else:
            inp = hold.decide(self.state, obs.now_s, s.pic.hears, below)
        d.notes.extend(hold.take_notes())
        if inp is not None:
            self._try(inp, obs.now_s, d)
            if inp is Input.HOLD and self.state is State.HOLDING:  # blind past the timeout
                hold.hold(HoldWhy.BLIND)
        return setpoint

    def _follow_law(self, obs: Observation, s: Scene, row: LogRow[float], d: Decision
                    ) -> tuple[Setpoint, float, float]:
        """The formation law (joining: at the join speed), held while the formation holds."""
        held = self.holding_for is not None
        _, _, lead_ph, lag_ph = s.ring
        step: StepOut = self.laws.pick(self.state, held).step(
            s.pos, s.vel, lead_ph, lag_ph, SCALAR, s.push,
            phase_rad=self.aside.slot(held, s.phase_rad), approach_ned=s.approach)
        setpoint = shape(self.kind, s.pos, step.pos_ref_ned_m, step.vel_ref_ned_m_s,
                         step.vel_cmd_ned_m_s, step.acc_cmd_ned_m_s2,
                         any(s.push) or bool(int(step.saturation) & SAT_APPROACH))
        reference_cells(row, step)
        self.ref_ned_m = floats(step.pos_ref_ned_m)
        pos_err = math.dist(s.pos, floats(step.pos_ref_ned_m))
        if self.state is State.JOINING and self.settle.on_curve(pos_err, obs.now_s):
            self._try(Input.ON_CURVE, obs.now_s, d)
        return setpoint, float(step.phase_rate_rad_s), pos_err

    def _report(self, obs: Observation, s: Scene, d: Decision, setpoint: Setpoint | None,
                rate_err: tuple[float, float], row: LogRow[float]) -> TickOut:
        """The tick's message to the others, its log row, and the decision frozen."""
        rate, pos_err = rate_err
        n_live = max(1, self.n_live)
        msg = self.announcer.message(
            state=self.state, status=obs.status, link=obs.link, unix_s=obs.unix_s,
            uptime_s=self.uptime_s(obs), phase_rad=s.phase_rad, phase_rate_rad_s=rate,
            n_live=n_live, pos_error_m=pos_err, pos_ned_m=s.pos, holds_own=self.holds_own,
            layer=self.transit.plan.layer if self.state is State.LEAVING else 0,
            hold_why=int(self.air_hold.why) if self.state is State.HOLDING else 0,
            state_age_s=obs.now_s - self.entered_s, vehicle=self.vehicle,
            accuracy_m=wire_accuracy(obs.status),
            guard=self.guard.active and self.state in STREAMING,
            failsafe=self.failsafe)
        roster_due = self.announcer.roster_due(obs.now_s, self.state, self.holds_own)
        state_due = self.announcer.state_due(roster_due)
        state_cells(row, t_s=self.clock.swarm_unix_s(obs.unix_s), drone_id=self.id,
                    state=self.state, phase_rad=s.phase_rad, phase_rate_rad_s=rate,
                    n_live=n_live, ring=s.ring, pos_ned_m=s.pos, vel_ned_m_s=s.vel)
        return TickOut(actions=tuple(d.actions), notes=tuple(d.notes), setpoint=setpoint,
                       state_msg=msg, state_due=state_due, roster_due=roster_due,
                       neighbours=(s.ring[0], s.ring[1]), row=row)

    def _obstacles(self, obs: Observation, others: dict[int, Received], d: Decision
                   ) -> Picture:
        """Airborne drones out of the formation: hold the formation, or land (obstacles.py)."""
        pic, notes = self.obstacles.update(obs.link, others, obs.now_s)
        d.notes.extend(notes)
        self.blind = pic.blind
        flying = self.state in FLYING
        if pic.land_reason and flying:
            d.notes.append(f"obstacle: {pic.land_reason}: leaving to land")
            self._try(Input.LAND, obs.now_s, d)
        reason, self.holds_own = (
            hold_reason(pic.hold_reason, self.join.slots, self.curve_top_m, others,
                        self.aside.away) if flying else (None, False))
        if reason != self.holding_for:
            d.notes.append(f"formation holds: {reason}" if reason else "formation flies on")
            self.holding_for = reason
        return pic

    def uptime_s(self, obs: Observation) -> float:
        return obs.now_s - (obs.now_s if self.started_s is None else self.started_s)

    def _may_start(self, obs: Observation, d: Decision, quiet: bool = False) -> bool:
        return self.identity.may_start(obs, self.uptime_s(obs), d.notes, quiet)
