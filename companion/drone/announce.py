"""What a drone tells the others each tick: its :class:`~companion.link.swarm.wire.AgentState`,
when it goes out (at ``control.state_rate_hz``, and the roster every :data:`ROSTER_PERIOD_S`),
and the autopilot's own view packed into the roster's cells; and the tick's flight-log row."""

from __future__ import annotations

import math

from companion.drone.holding import CHANGE_REPEATS
from companion.drone.orphan_plan import VehicleFacts
from companion.drone.ring_view import Ring
from companion.drone.setpoints import floats
from companion.flight.machine import State
from companion.law.control import StepOut
from companion.link.autopilot.protocol import AutopilotStatus, Vec3
from companion.link.swarm.store import LinkSnapshot
from companion.link.swarm.wire import (
    AP_ARMED,
    AP_IN_AIR,
    AP_LOCAL_OK,
    AP_ORIGIN_OK,
    FLIGHT_MODES,
    FORMATION_HELD,
    GUARD_ACTIVE,
    MAX_SEQ,
    MAX_U16,
    MAX_UPTIME_S,
    REFUSED_NOT_NOW,
    REFUSED_START_GATE,
    UNKNOWN_F,
    UNKNOWN_U8,
    AgentState,
    command_tag,
)
from companion.logs.flight_log import COLUMNS, NAN, LogRow

ROSTER_PERIOD_S = 0.5


class Announcer:
    """Drone ``drone_id``'s messages: numbered, and due at the state rate or the roster's."""

    def __init__(self, drone_id: int, instance: int, state_every: int) -> None:
        self.id, self.instance = drone_id, instance
        self.seq = 0
        self.state_every = state_every  # (control.state_rate_hz)
        self.last_roster_s = -math.inf
        self.rostered: tuple[State, bool] | None = None  # what the roster showed last
        self.roster_repeats = 0
        #: operator commands taken and refused by the flight (the link counts the malformed),
        #: and the last refusal: (REFUSALS code, command_tag)
        self.taken = self.refused = 0
        self.refusal = (0, 0)

    def tally(self, counter: int, gate_ok: bool, took: bool) -> None:
        """An operator command (``counter``) taken, or refused by the start gate (not
        ``gate_ok``) or the flight machine."""
        if took:
            self.taken += 1
            return
        self.refused += 1
        self.refusal = (REFUSED_NOT_NOW if gate_ok else REFUSED_START_GATE, command_tag(counter))

    def message(self, *, state: State, status: AutopilotStatus, link: LinkSnapshot,
                unix_s: float, uptime_s: float, phase_rad: float, phase_rate_rad_s: float,
                n_live: int, pos_error_m: float, pos_ned_m: Vec3, holds_own: bool,
                layer: int, hold_why: int, state_age_s: float, vehicle: VehicleFacts,
                accuracy_m: tuple[float, float] = (UNKNOWN_F, UNKNOWN_F), guard: bool = False,
                failsafe: int = 0) -> AgentState:
        """The next message (its ``seq`` one more than the last one's)."""
        self.seq += 1
        flags, battery, gps, mode = autopilot_cells(status)
        return AgentState(
            agent_id=self.id, seq=self.seq & MAX_SEQ, time_s=unix_s, phase_rad=phase_rad,
            phase_rate_rad_s=phase_rate_rad_s, flight_state=int(state), n_live=n_live,
            pos_error_m=pos_error_m, pos_ned_m=pos_ned_m,
            cmd_accepted=min(self.taken, MAX_U16),
            cmd_rejected=min(link.cmd_refused + self.refused, MAX_U16), instance=self.instance,
            uptime_s=uptime_s, autopilot_flags=flags | (FORMATION_HELD if holds_own else 0)
            | (GUARD_ACTIVE if guard else 0),
            battery_pct=battery, gps_fix=gps, flight_mode=mode, layer=layer,
            hold_why=hold_why, state_age_s=min(max(state_age_s, 0.0), MAX_UPTIME_S),
            obl_action=vehicle.obl_action, obl_loss_s=vehicle.obl_loss_s,
            land_speed_m_s=vehicle.land_speed_m_s, refused_code=self.refusal[0],
            refused_tag=self.refusal[1], eph_m=accuracy_m[0], epv_m=accuracy_m[1],
            failsafe=failsafe)

    def roster_due(self, now_s: float, state: State, holds_own: bool) -> bool:
        """The roster goes out every ROSTER_PERIOD_S, and on CHANGE_REPEATS ticks at once when
        the state or the hold changed (the others must see a drone's last state — landed,
        done — before it goes away, and a hold as soon as it starts or ends)."""
        shown = (state, holds_own)
        if shown != self.rostered:
            self.rostered, self.roster_repeats = shown, CHANGE_REPEATS
        due = now_s - self.last_roster_s >= ROSTER_PERIOD_S or self.roster_repeats > 0
        if due:
            self.last_roster_s = now_s
            self.roster_repeats = max(0, self.roster_repeats - 1)
        return due

    def state_due(self, roster_due: bool) -> bool:
        """The state goes to the neighbours with the roster, and every ``state_every`` ticks."""
        return roster_due or self.seq % self.state_every == 0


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


def empty_row() -> LogRow[float]:
    return LogRow(*([NAN] * len(COLUMNS)))


def reference_cells(row: LogRow[float], step: StepOut) -> None:
    """The formation law's reference and command, into ``row``."""
    row.xd_m, row.yd_m, row.zd_m = floats(step.pos_ref_ned_m)
    row.vxd_m_s, row.vyd_m_s, row.vzd_m_s = floats(step.vel_ref_ned_m_s)
    row.ax_cmd_m_s2, row.ay_cmd_m_s2, row.az_cmd_m_s2 = floats(step.acc_cmd_ned_m_s2)
    row.saturated = int(step.saturation)


def state_cells(row: LogRow[float], *, t_s: float, drone_id: int, state: State,
                phase_rad: float, phase_rate_rad_s: float, n_live: int, ring: Ring,
                pos_ned_m: Vec3, vel_ned_m_s: Vec3) -> None:
    """The drone's own state and its ring neighbours, into ``row``."""
    lead_id, lag_id, lead_ph, lag_ph = ring
    row.t_s, row.id, row.state = t_s, drone_id, state.label
    row.phase_rad, row.phase_rate_rad_s, row.n_live = phase_rad, phase_rate_rad_s, n_live
    row.lead_id = lead_id if lead_id is not None else -1
    row.lag_id = lag_id if lag_id is not None else -1
    row.lead_phase_rad, row.lag_phase_rad = lead_ph, lag_ph
    row.x_m, row.y_m, row.z_m = pos_ned_m
    row.vx_m_s, row.vy_m_s, row.vz_m_s = vel_ned_m_s
