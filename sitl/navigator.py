"""The simulated autopilot of one vehicle: estimate, mode entry, failsafes, position control, RTL.

Each physics tick the vehicle (``sitl.vehicle``) asks :meth:`Autopilot.update` for an
acceleration command and its limits, steps the body, then calls :meth:`Autopilot.after_step`.
In order, :meth:`~Autopilot.update`

1. raises the vehicle's own mode-machine events (``sitl.modes``): the offboard-loss failsafe
   (no setpoint for COM_OF_LOSS_T → HOLD or LAND by COM_OBL_RC_ACT), takeoff altitude reached,
   touchdown at the end of LAND/RTL (landed for 0.3 s), and the automatic disarm of a vehicle
   left on the ground in HOLD/OFFBOARD (COM_DISARM_LAND after a flight, COM_DISARM_PRFLT
   before one);
2. forms the *estimate* the autopilot flies on and reports: truth in the reported local frame,
   plus Gaussian noise and the ``jump`` fault offset;
3. runs PX4's position-controller cascade (``physics.control``: position P → velocity P with
   feed-forward → acceleration) on the mode's target. OFFBOARD follows the last setpoint with the
   MPC_* maximum limits; the auto modes (HOLD, TAKEOFF, LAND, RTL) use the cruise limits
   (MPC_XY_CRUISE, MPC_TKO_SPEED, MPC_LAND_SPEED, at most 3 m/s² horizontally).

RTL runs in phases (:class:`RtlPhase`): START → CLIMB to RTL_RETURN_ALT (or stay higher) →
RETURN at that altitude to above the spawn point → DESCEND at MPC_LAND_SPEED; touchdown (only
once RETURN has begun) disarms.

Targets are kept in the shared frame (``target``); the estimate is in the vehicle's reported
local frame (``VehicleState.local``/``VehicleState.shared`` convert). The autopilot works on
the vehicle's :class:`~sitl.state.VehicleState`: it writes the mode, the RTL phase and the
estimate there, and says what it does with STATUSTEXT and an immediate HEARTBEAT on every mode
change (``sitl.telemetry``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import modes, physics
from .faults import accuracy_error
from .modes import Input, State
from .params import PX4_OBL_ACT_LAND
from .state import ZERO, RtlPhase, VehicleState
from .telemetry import send_heartbeat, statustext

SETPOINT_STREAM_TIMEOUT_S = 0.5  # PX4: offboard needs a setpoint younger than this (> 2 Hz)
TAKEOFF_REACHED_M = 0.1  # altitude error at which TAKEOFF hands over to HOLD
TOUCHDOWN_LANDED_S = 0.3  # landed this long at the end of LAND / RTL = touchdown
RTL_ALT_REACHED_M = 0.3  # RTL climb done within this of the return altitude
RTL_HOME_REACHED_M = 0.3  # RTL return done within this (horizontal) of home
AUTO_ACC_HOR_MAX_M_S2 = 3.0  # horizontal acceleration cap in the auto modes
ON_GROUND_TARGET_D_M = -0.05  # a HOLD target at most this high, on the ground: stay idle


@dataclass
class Setpoint:
    """Last offboard setpoint, in the vehicle's reported local frame (None = not used)."""

    pos: physics.Vec3 | None = None
    vel: physics.Vec3 | None = None
    acc: physics.Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


class Demand(NamedTuple):
    """The position controller's input: setpoints (None = not used), yaw, limits; ``idle``:
    no thrust demanded (disarmed, or armed and waiting on the ground). A NamedTuple: one is
    made per vehicle per tick."""

    limits: physics.Limits
    pos: physics.Vec3 | None = None
    vel: physics.Vec3 | None = None
    acc: physics.Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    idle: bool = False


class Autopilot:
    """Targets and controller of one vehicle; its mode, RTL phase and estimate are in ``vs``
    (read by telemetry, the fence and the logs)."""

    def __init__(self, vs: VehicleState) -> None:
        self.vs = vs
        vs.mode = State.DISARMED
        self.setpoint = Setpoint()
        self.last_setpoint_t = -math.inf
        self.target: physics.Vec3 = vs.spawn  # hold / takeoff / land target (shared frame)
        self.target_takeoff: physics.Vec3 = vs.spawn
        vs.takeoff_alt_override = None
        vs.rtl_phase = RtlPhase.START
        self.landed_since: float | None = 0.0
        self.has_flown = False
        self.armed_at = 0.0
        self._last_estimate_t = 0.0
        self._accuracy_err: physics.Vec3 = (0.0, 0.0, 0.0)  # an eph fault's (faults.py)
        vs.est_pos = vs.local(vs.body.pos)
        vs.est_vel = ZERO
        self.apply_params()

    # ---------------------------------------------------------------- parameters and inputs
    def apply_params(self) -> None:
        """Recompute the controller limits from the MPC_* parameters (after any change)."""
        g = self.vs.param
        self.limits = physics.Limits(
            acc_hor_max_m_s2=g("MPC_ACC_HOR_MAX"), acc_up_max_m_s2=g("MPC_ACC_UP_MAX"),
            acc_down_max_m_s2=g("MPC_ACC_DOWN_MAX"), vel_hor_max_m_s=g("MPC_XY_VEL_MAX"),
            vel_up_max_m_s=g("MPC_Z_VEL_MAX_UP"), vel_down_max_m_s=g("MPC_Z_VEL_MAX_DN"),
        )
        cruise = min(g("MPC_XY_CRUISE"), g("MPC_XY_VEL_MAX"))
        self.auto_limits = physics.Limits(
            acc_hor_max_m_s2=min(AUTO_ACC_HOR_MAX_M_S2, g("MPC_ACC_HOR_MAX")),
            acc_up_max_m_s2=g("MPC_ACC_UP_MAX"), acc_down_max_m_s2=g("MPC_ACC_DOWN_MAX"),
            vel_hor_max_m_s=cruise, vel_up_max_m_s=g("MPC_TKO_SPEED"),
            vel_down_max_m_s=g("MPC_LAND_SPEED"),
        )

    @property
    def takeoff_alt_m(self) -> float:
        if self.vs.takeoff_alt_override is not None:
            return self.vs.takeoff_alt_override
        return self.vs.param("MIS_TAKEOFF_ALT")

    def offboard_setpoint(self, sp: Setpoint) -> None:
        """A new (validated) offboard setpoint arrived now."""
        self.setpoint = sp
        self.last_setpoint_t = self.vs.now

    def setpoints_streaming(self) -> bool:
        """PX4's rule: the last setpoint is younger than 0.5 s (stream > 2 Hz)."""
        return self.vs.now - self.last_setpoint_t < SETPOINT_STREAM_TIMEOUT_S

    # ---------------------------------------------------------------- mode machine
    def context(self) -> modes.Context:
        return modes.Context(
            landed=self.vs.body.landed, healthy=self.vs.healthy,
            setpoints_streaming=self.setpoints_streaming(),
        )

    def apply(self, inp: Input) -> modes.Outcome:
        """Run one mode-machine input and perform the entry actions of the new state."""
        prev = self.vs.mode
        out = modes.step(prev, inp, self.context())
        if not out.accepted:
            return out
        self.vs.mode = out.state
        if out.state is not prev or inp in (Input.TAKEOFF, Input.HOLD):
            self._enter(out.state, prev, inp)
        return out

    def _enter(self, st: State, prev: State, inp: Input) -> None:
        v = self.vs
        if st is State.DISARMED:
            by_landing = inp is Input.TOUCHDOWN or inp is Input.AUTO_DISARM
            statustext(v, mavlink.MAV_SEVERITY_INFO, "Disarmed" + (" by landing" if by_landing
                                                                  else ""))
        elif prev is State.DISARMED:
            self.armed_at = v.now
            self.has_flown = False
            statustext(v, mavlink.MAV_SEVERITY_INFO, "Armed")
        entry = _ENTRY.get(st)
        if entry is not None:
            entry(self, prev)
        if st is not prev:
            v.events.append((v.now, f"{prev.value}->{st.value} ({inp.value})"))
            if (st is not State.DISARMED and prev is not State.DISARMED) or st is State.HOLD:
                statustext(v, mavlink.MAV_SEVERITY_INFO, f"{modes.mode_name(st)} mode")
            send_heartbeat(v)  # report the new mode at once (MAVSDK waits for it)

    def _enter_hold(self, prev: State) -> None:
        p, on_ground = self.vs.body.pos, self.vs.body.on_ground
        self.target = (p[0], p[1], p[2] if not on_ground else 0.0)
        if prev is State.TAKEOFF:
            self.target = self.target_takeoff

    def _enter_takeoff(self, prev: State) -> None:
        p, alt = self.vs.body.pos, self.takeoff_alt_m
        self.target_takeoff = (p[0], p[1], -alt if self.vs.body.on_ground else min(p[2], -alt))
        self.target = self.target_takeoff

    def _enter_land(self, prev: State) -> None:
        p = self.vs.body.pos
        self.target = (p[0], p[1], 0.0)

    def _enter_rtl(self, prev: State) -> None:
        self.vs.rtl_phase = RtlPhase.START

    def _mode_events(self) -> None:
        """The inputs the vehicle raises itself: failsafe, takeoff done, touchdown, disarm."""
        v, st, now = self.vs, self.vs.mode, self.vs.now
        landed_for = now - self.landed_since if self.landed_since is not None else -1.0
        if st is State.OFFBOARD and now - self.last_setpoint_t > v.param("COM_OF_LOSS_T"):
            land = int(v.param("COM_OBL_RC_ACT")) == PX4_OBL_ACT_LAND
            v.counters.failsafes += 1
            statustext(v, mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard lost, " +
                         ("landing" if land else "holding"))
            self.apply(Input.OFFBOARD_LOSS_LAND if land else Input.OFFBOARD_LOSS_HOLD)
        elif st is State.TAKEOFF and \
                abs(self.vs.est_pos[2] - v.local(self.target)[2]) < TAKEOFF_REACHED_M:
            self.apply(Input.TAKEOFF_DONE)
        elif st in (State.LAND, State.RTL) and landed_for >= TOUCHDOWN_LANDED_S:
            if st is State.RTL and self.vs.rtl_phase < RtlPhase.RETURN:
                return
            statustext(v, mavlink.MAV_SEVERITY_INFO, "Landing detected")
            self.apply(Input.TOUCHDOWN)
        elif st in (State.HOLD, State.OFFBOARD) and landed_for >= 0.0:
            limit = v.param("COM_DISARM_LAND" if self.has_flown else "COM_DISARM_PRFLT")
            since = max(self.landed_since or 0.0, self.armed_at)
            if limit > 0 and now - since >= limit:
                self.apply(Input.AUTO_DISARM)

    # ---------------------------------------------------------------- each physics tick
    def update(self) -> tuple[physics.Vec3, physics.Limits]:
        """Mode events, new estimate, then the acceleration command and its limits."""
        self._mode_events()
        self._estimate()
        return self._control()

    def update_demand(self) -> Demand:
        """Mode events, new estimate, then the position controller's demand (multirotor)."""
        self.update_logic()
        return self.demand()

    def update_logic(self) -> None:
        """Mode events and a new estimate (the multirotor, between its control steps)."""
        self._mode_events()
        self._estimate()

    def after_step(self, dt: float) -> None:
        """After the physics step: offboard yaw, the has-flown flag and the land detector."""
        v, b = self.vs, self.vs.body
        sp = self.setpoint
        if self.vs.mode is State.OFFBOARD and not v.rigid_body:
            b.yaw_rad = physics.step_yaw(b.yaw_rad, sp.yaw, sp.yaw_rate, dt)
        if self.vs.mode is not State.DISARMED and not b.on_ground:
            self.has_flown = True
        if b.landed:
            if self.landed_since is None:
                self.landed_since = v.now
        else:
            self.landed_since = None

    def _estimate(self) -> None:
        """Truth in the reported local frame, plus noise and the position-jump fault."""
        v = self.vs
        jn, je, jd = v.faults.jump
        pn, pe, pd = v.local(v.body.pos)
        vn, ve, vd = v.body.vel
        if v.pos_noise_m > 0.0:
            g = v.rng.gauss
            s = v.pos_noise_m
            pn, pe, pd = pn + g(0, s), pe + g(0, s), pd + g(0, s)
        if v.vel_noise_m_s > 0.0:
            g = v.rng.gauss
            s = v.vel_noise_m_s
            vn, ve, vd = vn + g(0, s), ve + g(0, s), vd + g(0, s)
        dt = v.now - self._last_estimate_t
        if v.sensing is not None:  # the GNSS/EKF error model (sitl.airframe.sensing)
            (en, ee, ed), (wn, we, wd) = v.sensing.step(dt)
            pn, pe, pd, vn, ve, vd = pn + en, pe + ee, pd + ed, vn + wn, ve + we, vd + wd
        self._last_estimate_t = v.now
        an, ae, ad = self._accuracy_err = accuracy_error(self._accuracy_err, v.faults, dt,
                                                         v.rng.gauss)
        self.vs.est_pos = (pn + jn + an, pe + je + ae, pd + jd + ad)
        self.vs.est_vel = (vn, ve, vd)

    def _control(self) -> tuple[physics.Vec3, physics.Limits]:
        """Acceleration command (NED, no gravity) for the current mode, and its limits."""
        pe, ve = self.vs.est_pos, self.vs.est_vel
        if self.vs.mode is State.OFFBOARD:  # the hot path: what demand() says, without it
            sp = self.setpoint
            return physics.control(pe, ve, sp.pos, sp.vel, sp.acc, self.limits), self.limits
        d = self.demand()
        if d.idle:
            return ZERO, d.limits
        return physics.control(pe, ve, d.pos, d.vel, d.acc, d.limits), d.limits

    def demand(self) -> Demand:
        """What the position controller is asked for in the current mode (reported local frame).

        The point model turns it into an acceleration (``physics.control``); the multirotor
        flies it through PX4's cascade (``sitl.airframe``).
        """
        st = self.vs.mode
        pe = self.vs.est_pos
        if st is State.DISARMED:
            return Demand(self.limits, idle=True)
        if st is State.OFFBOARD:
            sp = self.setpoint
            return Demand(self.limits, pos=sp.pos, vel=sp.vel, acc=sp.acc, yaw=sp.yaw,
                          yaw_rate=sp.yaw_rate)
        if st is State.HOLD and self.vs.body.on_ground and self.target[2] >= ON_GROUND_TARGET_D_M:
            return Demand(self.limits, idle=True)  # idle on the ground
        if st is State.LAND:
            return self._descend(pe, self.vs.local(self.target))
        if st is State.RTL:
            return self._rtl(pe)
        return Demand(self.auto_limits, self.vs.local(self.target))

    def _descend(self, pe: physics.Vec3, above: physics.Vec3) -> Demand:
        """Hold North/East over ``above`` and sink at MPC_LAND_SPEED."""
        return Demand(self.auto_limits, (above[0], above[1], pe[2]),
                      (0.0, 0.0, self.vs.param("MPC_LAND_SPEED")))

    def _rtl(self, pe: physics.Vec3) -> Demand:
        v = self.vs
        home = v.local(v.spawn)
        alt_d = min(-v.param("RTL_RETURN_ALT"), v.local(v.body.pos)[2])
        if self.vs.rtl_phase is RtlPhase.START:  # climb to the return altitude
            self.target = v.shared((pe[0], pe[1], alt_d))
            self.vs.rtl_phase = RtlPhase.CLIMB
        if self.vs.rtl_phase is RtlPhase.CLIMB:
            tgt = v.local(self.target)
            if abs(pe[2] - tgt[2]) < RTL_ALT_REACHED_M:
                self.target = v.shared((home[0], home[1], tgt[2]))
                self.vs.rtl_phase = RtlPhase.RETURN
                statustext(v, mavlink.MAV_SEVERITY_INFO, "RTL: return at altitude")
        if self.vs.rtl_phase is RtlPhase.RETURN and \
                math.hypot(pe[0] - home[0], pe[1] - home[1]) < RTL_HOME_REACHED_M:
            self.vs.rtl_phase = RtlPhase.DESCEND
            statustext(v, mavlink.MAV_SEVERITY_INFO, "RTL: landing")
        if self.vs.rtl_phase is RtlPhase.DESCEND:
            return self._descend(pe, home)
        return Demand(self.auto_limits, v.local(self.target))


# mode entry actions beyond arming/disarming (state -> action(autopilot, previous state))
_ENTRY: dict[State, Callable[[Autopilot, State], None]] = {
    State.HOLD: Autopilot._enter_hold,
    State.TAKEOFF: Autopilot._enter_takeoff,
    State.LAND: Autopilot._enter_land,
    State.RTL: Autopilot._enter_rtl,
}
