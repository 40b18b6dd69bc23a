"""One drone's logic, tick by tick, without I/O: an observation in, a decision out.

:class:`DroneCore` orchestrates; the policies live beside it, each with its constants:
:mod:`~companion.drone.ring_view` (who is in the ring, phases now),
:mod:`~companion.drone.watch` (failsafes, take-off and join progress),
:mod:`~companion.drone.guard` (the separation guard), :mod:`~companion.drone.leaving`
(transit layers) and :mod:`~companion.drone.setpoints` (setpoint shaping). The asyncio shell
(:mod:`companion.shell.app`) builds one :class:`~companion.drone.observation.Observation` per tick,
performs the actions the core returns (arm, take off, …) and reports their outcomes back with
:meth:`DroneCore.handle`, :meth:`DroneCore.on_armed` and :meth:`DroneCore.on_offboard_started`.

Joining is the formation law itself with ``limits.join_speed_m_s`` as its speed limit: from
wherever the drone is, it flies to the curve point at its own phase at bounded speed, so there
is no setpoint jump when it reaches the curve and the full limits take over.
"""

from __future__ import annotations

import math
from dataclasses import replace

from companion.config.schema import SwarmConfig
from companion.drone import ring_view
from companion.drone.aside import StepAside
from companion.drone.guard import COLUMN_CLEAR_FACTOR, NO_PUSH, SeparationGuard
from companion.drone.holding import CHANGE_REPEATS, held_by
from companion.drone.joining import JoinPlan, formation_flying, in_layers, join_slots
from companion.drone.leaving import (
    LEAVE_TIMEOUT_S,
    LeavePlan,
    claims,
    climb_column,
    free_layer,
    layer_altitude_m,
    layer_count,
    transit_layer,
)
from companion.drone.observation import Observation, Setpoint, TickOut
from companion.drone.obstacles import LEAVING, ObstacleWatch, Picture
from companion.drone.overload import LoopWatch
from companion.drone.setpoints import ZERO, floats, shape
from companion.drone.swarm_clock import SwarmClock
from companion.drone.watch import JUMP_FAILSAFE_M, FlightWatch, JoinSettle, JumpWatch
from companion.flight.checks import position_valid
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
from companion.law.control import Limits, StepOut
from companion.law.ops import SCALAR
from companion.law.ring import ring_neighbours
from companion.law.safety import highest_altitude_m
from companion.link.autopilot.protocol import AutopilotStatus, PositionSample, SetpointKind, Vec3
from companion.link.swarm.store import Received
from companion.link.swarm.wire import (
    AP_ARMED,
    AP_IN_AIR,
    AP_LOCAL_OK,
    AP_ORIGIN_OK,
    FLIGHT_MODES,
    FORMATION_HELD,
    MAX_SEQ,
    MAX_U16,
    UNKNOWN_U8,
    AgentState,
)
from companion.logs.flight_log import COLUMNS, NAN, LogRow

ROSTER_PERIOD_S = 0.5
#: What each state wants the autopilot to do, and the flight mode that shows it is done.
WANTED_MODE = {State.LANDING: Action.LAND, State.FAILSAFE: Action.LAND,
               State.HOLDING: Action.HOLD, State.RETURNING: Action.RETURN}
MODE_OF = {Action.LAND: "LAND", Action.HOLD: "HOLD", Action.RETURN: "RETURN_TO_LAUNCH"}
#: An unconfirmed mode command is sent again after this long.
MODE_RETRY_S = 2.0
#: Out of the streaming states in the air (hold, land, failsafe, return) while the autopilot is
#: still in offboard — its mode command on the way — a stop goes out, not nothing: PX4 would fly
#: the last setpoint until COM_OF_LOSS_T, and at cruise the last acceleration is about zero, so
#: on at cruise speed (0.55 m and 0.13 m with 30 drones, measured). Only this long after the
#: stream ended, so that PX4's own offboard-loss action still follows if no mode gets through.
STOP_STREAM_S = 3.0
STOP = Setpoint("velocity", ZERO, ZERO, ZERO)
#: A duplicate of my id heard within this long (local arrival) counts.
DUPLICATE_FRESH_S = 3.0
#: The newcomer of two drones with one id stays this long (on the ground, announcing itself)
#: before it exits, so that the other one hears it too.
DUPLICATE_LINGER_S = 4 * ROSTER_PERIOD_S
#: A drone takes off only after listening this long: three roster periods, time enough to
#: hear another process that already announces its id.
LISTEN_BEFORE_START_S = 3 * ROSTER_PERIOD_S


class _Decision:
    """What a tick accumulates before it is frozen into a :class:`TickOut`."""

    def __init__(self) -> None:
        self.actions: list[Action] = []
        self.notes: list[str] = []


class DroneCore:
    """The flight of drone ``drone_id`` under ``cfg``. Times: monotonic s and UNIX s."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, autostart: bool = False,
                 instance: int = 0) -> None:
        self.cfg, self.id, self.autostart, self.instance = cfg, drone_id, autostart, instance
        self.started_s: float | None = None
        self.machine = FlightMachine()
        self.ctl = cfg.controller()
        self.join_ctl = replace(self.ctl, limits=Limits(cfg.limits.accel_max_m_s2,
                                                        cfg.limits.join_speed_m_s))
        self.kind: SetpointKind = cfg.control.setpoint
        self.curve_top_m = highest_altitude_m(self.ctl.curve, self.ctl.frame)
        self.guard = SeparationGuard(drone_id, cfg.safety.separation_guard_m,
                                     cfg.safety.avoid_speed_m_s)
        self.watch = FlightWatch(cfg)
        self.jumps = JumpWatch()
        self.loop_watch = LoopWatch(1.0 / cfg.control.rate_hz)
        self.obstacles = ObstacleWatch(cfg.safety.orphan_timeout_s, cfg.safety.orphan_action,
                                       drone_id, cfg.flight.neighbour_timeout_s,
                                       curve_top_m=self.curve_top_m)
        still = replace(self.ctl.gains, k_phi=0.0, phase_rate_rad_s=0.0)
        self.hold_ctl = replace(self.ctl, gains=still)  # the formation holds: φ̇ = 0
        self.hold_join_ctl = replace(self.join_ctl, gains=still)
        self.holding_for: str | None = None
        self.holds_own = False  # the formation holds for a reason of this drone's own
        self.clock = SwarmClock()
        self.settle = JoinSettle()
        self.leave = LeavePlan()
        self.layers = layer_count(self.curve_top_m, cfg.limits.geofence_max_altitude_m)
        drones = cfg.swarm.drones
        self.slots = (join_slots(drones, self.ctl.curve, self.ctl.frame, self.curve_top_m,
                                 cfg.limits.geofence_max_altitude_m)
                      if drone_id in drones else None)
        self.join_plan: JoinPlan | None = None
        self.join_decided = False  # whether this join is deconflicted was decided
        self.seq = 0
        self.state_every = cfg.control.state_every_ticks  # (control.state_rate_hz)
        self.entered_s = 0.0
        self.home_ned_m: Vec3 | None = None
        self.offboard_since_s: float | None = None
        self.last_roster_s = -math.inf
        self.rostered: tuple[State, bool] | None = None  # what the roster showed last
        self.roster_repeats = 0
        self.n_live = 1
        self.exit_code: int | None = None
        self._waiting_note = False
        self._dup_warned = False
        self.dup_since_s: float | None = None  # when this drone found it is the newcomer
        self.commanded_s = -math.inf  # when LAND/HOLD/RETURN was last commanded
        self.confirmed = False
        self.ref_ned_m: Vec3 = (NAN, NAN, NAN)  # the last tick's reference on the curve
        self.aside = StepAside()  # its point of the curve held, and a step aside from it

    @property
    def state(self) -> State:
        return self.machine.state

    @property
    def nearest_m(self) -> float:
        """Distance to the nearest other airborne drone at the last tick (inf: none known)."""
        return self.guard.nearest_m

    # --- inputs from outside a tick (action outcomes, signals) ---------------------------
    def handle(self, inp: Input, now_s: float) -> tuple[Action, ...]:
        """Apply one input at ``now_s``; raise :class:`TransitionRefused` if not accepted.
        The machine says what the move does (:data:`~companion.flight.machine.ON_ENTRY`,
        :data:`~companion.flight.machine.ON_ACTION`); this performs it."""
        step = self.machine.step(inp)
        for effect in step.effects:
            self._perform(effect, now_s)
        return step.actions

    def _perform(self, effect: Effect, now_s: float) -> None:
        if effect is Effect.START_STATE_CLOCK:
            self.entered_s = now_s
        elif effect is Effect.RESTART_SETTLE:
            self.settle.reset()
        elif effect is Effect.DROP_STEP_ASIDE:
            self.aside = StepAside()
        elif effect is Effect.NEW_LEAVE_PLAN:
            self.leave = LeavePlan()
        elif effect is Effect.NEW_JOIN:
            self.join_plan, self.join_decided = None, False
        elif effect is Effect.MODE_COMMANDED:
            self.commanded_s = now_s
        elif effect is Effect.OFFBOARD_PENDING:
            self.offboard_since_s = None  # until the shell reports the switch
        elif effect is Effect.EXIT_OK:
            self.exit_code = 0
        elif effect is Effect.EXIT_FAILED:
            self.exit_code = 1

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

    def _try(self, inp: Input, now_s: float, d: _Decision) -> None:
        before = self.state
        try:
            d.actions.extend(self.handle(inp, now_s))
        except TransitionRefused as exc:
            d.notes.append(f"ignored: {exc}")
            return
        d.notes.append(f"{inp.value}: {before.label} → {self.state.label}")

    # --- one tick ------------------------------------------------------------------------
    def tick(self, obs: Observation) -> TickOut:
        now, d = obs.now_s, _Decision()
        if self.started_s is None:
            self.started_s = now
        self._identity(obs, d)
        for cmd in obs.link.commands:
            inp = OPERATOR_COMMANDS.get(cmd.command)
            if inp is not None:
                d.notes.append(f"operator: {cmd.command}")
                if inp is Input.START and not self._members_ok(obs, d):
                    continue
                self._try(inp, now, d)
        if self.autostart and self.state is State.READY and self._members_ok(obs, d, quiet=True):
            self._try(Input.START, now, d)
        overloaded = self.loop_watch.tick(now)
        # (overload.py) once offboard runs: a hold queued behind the offboard start would leave
        # PX4 flying the last join setpoint until its offboard-loss timeout
        if overloaded and self.state in (State.JOINING, State.FORMATION) \
                and self.offboard_since_s is not None:
            d.notes.append(f"{overloaded}: holding (PX4 Hold); start resumes, land lands")
            self._try(Input.HOLD, now, d)
        inp, note = self.watch.check(self.state, self.entered_s, now, obs.sample, obs.status,
                                     self.home_ned_m, self.offboard_since_s)
        if note:
            d.notes.append(note)
        if inp is not None:
            self._try(inp, now, d)
        self._confirm_mode(obs, d)
        jump, note = self.jumps.check(obs.sample)
        if note:
            d.notes.append(note)
            if jump > JUMP_FAILSAFE_M and self.state in AIRBORNE:
                self._try(Input.POSITION_LOST, now, d)
        sample = obs.sample
        if sample is None or not position_valid(sample):
            # nothing to steer by (streaming states have just failed safe)
            return TickOut(tuple(d.actions), tuple(d.notes), self._stop(obs))
        return self._fly(obs, sample, d)

    def _fly(self, obs: Observation, sample: PositionSample, d: _Decision) -> TickOut:
        pos, vel = sample.pos_ned_m, sample.vel_ned_m_s
        phase = float(self.ctl.phase(*pos, xp=SCALAR))
        others = ring_view.newest_others(obs.link, self.id, obs.now_s)
        airborne = ring_view.airborne_positions(others)
        clock_note = self.clock.update(others, obs.now_s, obs.unix_s)
        if clock_note:
            d.notes.append(clock_note)
        pic = self._obstacles(obs, others, d)
        lead_id, lag_id, lead_ph, lag_ph = self._ring(obs, phase, others)
        push = NO_PUSH
        if self.state in STREAMING:
            push, note = self.guard.push(pos, [p for _, p in airborne] + pic.positions,
                                         joining=self._crossing())
            if note:
                d.notes.append(note)
            if self.state in (State.JOINING, State.FORMATION):
                push = self._step_aside(push, pos, pic, [p for _, p in airborne]
                                        + pic.positions, d)

        setpoint: Setpoint | None = None
        row = _empty_row()
        rate, pos_err = 0.0, math.nan
        if self.state is State.JOINING and self._join_legs(obs, others):
            assert self.join_plan is not None
            target, vcmd, acmd = self.join_plan.step(obs.now_s, pos, vel, _states(others),
                                                     self.ctl.gains, self.join_ctl.limits, push)
            d.notes.extend(self.join_plan.notes)
            self.join_plan.notes.clear()
            setpoint = shape(self.kind, pos, target, ZERO, ZERO, vcmd, acmd)
            pos_err = math.dist(pos, target)
        elif self.state in (State.JOINING, State.FORMATION):
            held = self.holding_for is not None
            if self.state is State.JOINING:
                ctl = self.hold_join_ctl if held else self.join_ctl
            else:
                ctl = self.hold_ctl if held else self.ctl
            step: StepOut = ctl.step(pos, vel, lead_ph, lag_ph, SCALAR, push,
                                     phase_rad=self.aside.slot(held, phase))
            rate = float(step.phase_rate_rad_s)
            setpoint = shape(self.kind, pos, step.pos_ref_ned_m, step.vel_ref_ned_m_s,
                             step.acc_ref_ned_m_s2, step.vel_cmd_ned_m_s, step.acc_cmd_ned_m_s2)
            _reference_cells(row, step)
            self.ref_ned_m = floats(step.pos_ref_ned_m)
            pos_err = math.dist(pos, floats(step.pos_ref_ned_m))
            if self.state is State.JOINING and self.settle.on_curve(pos_err, obs.now_s):
                self._try(Input.ON_CURVE, obs.now_s, d)
        elif self.state is State.LEAVING:
            setpoint = self._leaving(obs.now_s, pos, vel, push, airborne, others, pic, d)

        if self.state not in STREAMING:  # (also one that ended this tick)
            setpoint = self._stop(obs)
        self.seq += 1
        n_live = max(1, self.n_live)
        flags, battery, gps, mode = autopilot_cells(obs.status)
        msg = AgentState(
            agent_id=self.id, seq=self.seq & MAX_SEQ, time_s=obs.unix_s, phase_rad=phase,
            phase_rate_rad_s=rate, flight_state=int(self.state), n_live=n_live,
            pos_error_m=pos_err, pos_ned_m=pos, cmd_accepted=min(obs.link.cmd_accepted, MAX_U16),
            cmd_rejected=min(obs.link.cmd_refused, MAX_U16), instance=self.instance,
            uptime_s=self.uptime_s(obs),
            autopilot_flags=flags | (FORMATION_HELD if self.holds_own else 0),
            battery_pct=battery, gps_fix=gps, flight_mode=mode,
            layer=self.leave.layer if self.state is State.LEAVING else 0)
        roster_due = self._roster_due(obs.now_s)
        state_due = roster_due or self.seq % self.state_every == 0
        row.t_s, row.id, row.state = self.clock.swarm_unix_s(obs.unix_s), self.id, self.state.label
        row.phase_rad, row.phase_rate_rad_s, row.n_live = phase, rate, n_live
        row.lead_id = lead_id if lead_id is not None else -1
        row.lag_id = lag_id if lag_id is not None else -1
        row.lead_phase_rad, row.lag_phase_rad = lead_ph, lag_ph
        row.x_m, row.y_m, row.z_m = pos
        row.vx_m_s, row.vy_m_s, row.vz_m_s = vel
        return TickOut(tuple(d.actions), tuple(d.notes), setpoint, msg, state_due, roster_due,
                       (lead_id, lag_id), row)

    def _stop(self, obs: Observation) -> Setpoint | None:
        """:data:`STOP` while the stream has ended in the air and PX4 is still in offboard."""
        if (self.state in AIRBORNE and self.state not in STREAMING
                and obs.status.flight_mode == "OFFBOARD"
                and obs.now_s - self.entered_s <= STOP_STREAM_S):
            return STOP
        return None

    def _roster_due(self, now_s: float) -> bool:
        """The roster goes out every ROSTER_PERIOD_S, and on CHANGE_REPEATS ticks at once when
        the state or the hold changed (the others must see a drone's last state — landed,
        done — before it goes away, and a hold as soon as it starts or ends)."""
        shown = (self.state, self.holds_own)
        if shown != self.rostered:
            self.rostered, self.roster_repeats = shown, CHANGE_REPEATS
        due = now_s - self.last_roster_s >= ROSTER_PERIOD_S or self.roster_repeats > 0
        if due:
            self.last_roster_s = now_s
            self.roster_repeats = max(0, self.roster_repeats - 1)
        return due

    def _crossing(self) -> bool:
        """Joining on paths nobody planned (the guard keeps more distance): by the formation
        law, not on the deconflicted legs or at its slot after them."""
        return self.state is State.JOINING and self.join_plan is None

    def _join_legs(self, obs: Observation, others: dict[int, Received]) -> bool:
        """Whether this join flies the deconflicted legs now (joining.py): decided on its first
        tick — with slots, and no formation flying already — and until entered."""
        if not self.join_decided:
            self.join_decided = True
            flying = formation_flying(self.ctl, _states(others))
            if self.slots is not None and flying is None:
                self.join_plan = JoinPlan(self.id, self.slots, obs.now_s)
                self.join_plan.begin()
        return self.join_plan is not None and not self.join_plan.entered

    def _obstacles(self, obs: Observation, others: dict[int, Received], d: _Decision
                   ) -> Picture:
        """Airborne drones out of the formation: hold the formation, or land (obstacles.py)."""
        pic, notes = self.obstacles.update(obs.link, others, obs.now_s)
        d.notes.extend(notes)
        flying = self.state in (State.JOINING, State.FORMATION)
        if pic.land_reason and flying:
            d.notes.append(f"obstacle: {pic.land_reason}: leaving to land")
            self._try(Input.LAND, obs.now_s, d)
        reason = pic.hold_reason if flying else None
        if flying and reason is None and self.slots is not None:
            joining = in_layers(self.slots, self.curve_top_m, _states(others))
            if joining is not None:
                reason = f"drone {joining} is joining above the curve"
        if flying and reason is None and self.aside.away:
            reason = "stepping aside from a descending or climbing drone's path"
        self.holds_own = reason is not None
        if flying and reason is None:  # holding.py: a hold anywhere holds everyone
            holder = held_by(others)
            if holder is not None:
                reason = f"drone {holder}'s formation holds"
        if reason != self.holding_for:
            d.notes.append(f"formation holds: {reason}" if reason else "formation flies on")
            self.holding_for = reason
        return pic

    def _step_aside(self, push: Vec3, pos: Vec3, pic: Picture, others: list[Vec3],
                    d: _Decision) -> Vec3:
        """``push`` plus the velocity that moves this drone from its point of the curve (the
        last tick's reference: the formation holds while anything descends or climbs) to a
        spot out of every descending and climbing drone's column (aside.py)."""
        clear_m = COLUMN_CLEAR_FACTOR * self.cfg.safety.min_separation_m
        ref = self.ref_ned_m
        spot = self.aside.shift(pos, ref, pic.columns, pic.climbs, others, clear_m,
                                tie_north=self.id % 2 == 1)
        d.notes.extend(self.aside.notes)
        self.aside.notes.clear()
        if spot is None:
            return push
        kp = self.ctl.gains.k_x / self.ctl.gains.k_v
        return (push[0] + kp * (spot[0] - ref[0]), push[1] + kp * (spot[1] - ref[1]), push[2])

    def _confirm_mode(self, obs: Observation, d: _Decision) -> None:
        """A failsafe, land, hold or return is retried until the autopilot is seen in its mode
        (or disarmed: it refuses them then): a command lost with the link is sent again.
        Disarmed is enough: at touchdown the in-air flag can lag the disarm by a second."""
        want = WANTED_MODE.get(self.state)
        st = obs.status
        if want is None or not st.connected or not st.armed:  # disarmed: nothing left to do
            self.confirmed = False
            return
        if st.flight_mode == MODE_OF[want]:
            if not self.confirmed:
                self.confirmed = True
                d.notes.append(f"autopilot in {st.flight_mode}, as commanded")
            return
        self.confirmed = False
        if obs.now_s - self.commanded_s >= MODE_RETRY_S:
            d.notes.append(f"{want.value} not confirmed (autopilot in {st.flight_mode}): "
                           "sending it again")
            d.actions.append(want)
            self.commanded_s = obs.now_s

    def uptime_s(self, obs: Observation) -> float:
        return obs.now_s - (self.started_s if self.started_s is not None else obs.now_s)

    def _members_ok(self, obs: Observation, d: _Decision, quiet: bool = False) -> bool:
        """May take off: listened to the swarm long enough to hear a duplicate of its id
        (:data:`LISTEN_BEFORE_START_S`), and enough of it is live (``swarm.min_members``)."""
        if self.dup_since_s is not None:
            if not quiet:
                d.notes.append("start refused: another companion flies as this drone")
            return False
        if self.uptime_s(obs) < LISTEN_BEFORE_START_S:
            if not quiet:
                d.notes.append(f"start refused: started {self.uptime_s(obs):.1f} s ago, "
                               f"listening to the swarm for {LISTEN_BEFORE_START_S:g} s first")
            return False
        sw = self.cfg.swarm
        expected = set(sw.drones) if sw.drones else None
        seen = obs.link.live if expected is None else obs.link.live & expected
        if len(seen | {self.id}) >= sw.members_needed():
            self._waiting_note = False
            return True
        if not (quiet and self._waiting_note):
            missing = sorted(expected - seen - {self.id}) if expected else []
            d.notes.append(f"{'waiting' if quiet else 'start refused'}: sees "
                           f"{len(seen | {self.id})} of {sw.members_needed()} drones needed "
                           f"(swarm.min_members)" + (f", missing {missing}" if missing else ""))
            self._waiting_note = quiet
        return False

    def _identity(self, obs: Observation, d: _Decision) -> None:
        """Another process announcing my id: the newcomer refuses to fly, the other flies on."""
        if (self.dup_since_s is not None and not self.machine.done
                and obs.now_s - self.dup_since_s >= DUPLICATE_LINGER_S):
            self._try(Input.DUPLICATE_ID, obs.now_s, d)  # announced long enough: go
            return
        dup = obs.link.duplicate
        if dup is None or obs.now_s - dup.rx_mono_s > DUPLICATE_FRESH_S:
            return
        other = dup.state
        other_up = other.flight_state in ring_view.AIRBORNE_CODES
        newcomer = self.state not in AIRBORNE and (
            other_up or (other.uptime_s, other.instance) > (self.uptime_s(obs), self.instance))
        if newcomer and self.state is State.ARMING:
            self._try(Input.DUPLICATE_ID, obs.now_s, d)  # land at once
        elif newcomer and self.dup_since_s is None:
            self.dup_since_s = obs.now_s  # stay on the ground a moment, so the other hears us
            d.notes.append(f"identity: another companion already flies as drone {self.id} "
                           f"(instance {other.instance:08x}, {other.uptime_s:.0f} s up, state "
                           f"{_label(other.flight_state)}): refusing to fly with this id")

        elif not self._dup_warned:
            self._dup_warned = True
            d.notes.append(f"identity: a second companion (instance {other.instance:08x}) "
                           f"announces drone {self.id}; it is the newcomer and must stop")

    def _ring(self, obs: Observation, phase: float, others: dict[int, Received]
              ) -> tuple[int | None, int | None, float, float]:
        """My ring neighbours and their phases now (NaN: fly at the nominal rate)."""
        phases = ring_view.ring_phases(others, obs.now_s)
        in_ring = self.state in IN_RING
        self.n_live = len(phases) + (1 if in_ring else 0)
        if not (in_ring and phases):
            return None, None, math.nan, math.nan
        lead_id, lag_id = ring_neighbours(self.id, phase, phases)
        timeout = self.cfg.flight.neighbour_timeout_s
        lead_ph, lag_ph = (ring_view.fresh_phase(obs.link, i, self.id, obs.now_s, timeout,
                                                 phases) for i in (lead_id, lag_id))
        if math.isnan(lead_ph) or math.isnan(lag_ph):
            lead_ph = lag_ph = math.nan  # half a ring is no ring: fly at the nominal rate
        return lead_id, lag_id, lead_ph, lag_ph

    def _leaving(self, now_s: float, pos: Vec3, vel: Vec3, push: Vec3,
                 airborne: list[tuple[int, Vec3]], others: dict[int, Received],
                 pic: Picture, d: _Decision) -> Setpoint:
        claimed = claims({i: rx.state.layer for i, rx in others.items()
                          if rx.state.flight_state == LEAVING})
        plan, layer = self.leave, self.leave.layer
        if not plan.legs:  # handed out when leaving starts
            own = (sorted(self.cfg.swarm.drones).index(self.id) + 1
                   if self.slots is not None else None)
            layer = transit_layer(pos, self.id, airborne, claimed, self.layers, own)
        elif plan.climbing and claimed.get(layer, self.id) < self.id:  # claimed at once: move
            layer = free_layer(layer, set(claimed), self.layers)
            d.notes.append(f"leaving: drone {claimed[plan.layer]} climbs to layer {plan.layer} "
                           f"too; taking layer {layer}")
        if layer != plan.layer:
            plan.set_layer(layer, layer_altitude_m(layer, self.curve_top_m), pos,
                           self.home_ned_m)
        blind_s = plan.blind(pic.blind, pic.hears, pos, now_s)  # leaving.py: blind, it holds
        climbs = [c for c in (climb_column(rx.state.pos_ned_m, rx.state.layer, self.curve_top_m)
                              for rx in others.values() if rx.state.flight_state == LEAVING)
                  if c is not None]  # a crossing waits beside them too
        target, vcmd, acmd, done = plan.step(
            pos, vel, self.ctl.gains, self.join_ctl.limits, push,
            [p for _, p in airborne] + pic.positions, pic.columns + climbs,
            COLUMN_CLEAR_FACTOR * self.cfg.safety.min_separation_m, pic.unheard)
        d.notes.extend(plan.notes)
        plan.notes.clear()
        safety = self.cfg.safety
        if blind_s > safety.orphan_timeout_s:  # what the others now take it to do
            d.notes.append(f"leaving: heard nobody for {safety.orphan_timeout_s:g} s; "
                           f"{safety.orphan_action} here (safety.orphan_action)")
            self._try(Input.LEFT if safety.orphan_action == "land" else Input.HOLD, now_s, d)
        elif done or (blind_s == 0.0 and now_s - self.entered_s > LEAVE_TIMEOUT_S):
            self._try(Input.LEFT, now_s, d)
        return shape(self.kind, pos, target, ZERO, ZERO, vcmd, acmd)


def _states(others: dict[int, Received]) -> dict[int, tuple[int, Vec3]]:
    return {i: (rx.state.flight_state, rx.state.pos_ned_m) for i, rx in others.items()}


def _empty_row() -> LogRow[float]:
    return LogRow(*([NAN] * len(COLUMNS)))


def _reference_cells(row: LogRow[float], step: StepOut) -> None:
    row.xd_m, row.yd_m, row.zd_m = floats(step.pos_ref_ned_m)
    row.vxd_m_s, row.vyd_m_s, row.vzd_m_s = floats(step.vel_ref_ned_m_s)
    row.ax_cmd_m_s2, row.ay_cmd_m_s2, row.az_cmd_m_s2 = floats(step.acc_cmd_ned_m_s2)
    row.saturated = int(step.saturation)


def _label(code: int) -> str:
    try:
        return State(code).label
    except ValueError:
        return f"?{code}"


def autopilot_cells(st: AutopilotStatus) -> tuple[int, int, int, int]:
    """The autopilot's own view for the roster: flags, battery %, GPS fix, flight-mode code."""
    flags = ((AP_ARMED if st.armed else 0) | (AP_IN_AIR if st.in_air else 0)
             | (AP_LOCAL_OK if st.local_position_ok else 0)
             | (AP_ORIGIN_OK if st.global_origin_ok else 0))
    battery = (UNKNOWN_U8 if not math.isfinite(st.battery_pct)
               else round(min(max(st.battery_pct, 0.0), 100.0)))
    gps = st.gps_fix if 0 <= st.gps_fix <= 8 else UNKNOWN_U8
    mode = FLIGHT_MODES.index(st.flight_mode) if st.flight_mode in FLIGHT_MODES else 0
    return flags, battery, gps, mode
