"""The bundled vehicles' own flight logs: one PX4-style ULog per vehicle (``--ulog-dir DIR``).

Each vehicle writes ``DIR/vehicle-<sysid>.ulg`` (format: :mod:`sitl.ulog`) as PX4's logger
would, with PX4's topic and field names and types (PX4's ``msg/*.msg``, laid out by PX4's
generator rules):

* ``vehicle_local_position`` (~50 Hz): the *estimate* the autopilot flies on and the companion
  sees (noise and ``jump`` faults included; a jump counts as an estimator reset with its
  delta), in the vehicle's own local NED frame, ``ax..az`` the applied acceleration,
  ``heading`` the yaw, ``ref_lat/ref_lon/ref_alt`` the local frame's origin;
* ``trajectory_setpoint`` (~50 Hz, while armed): in OFFBOARD the setpoint being flown
  (position, velocity, acceleration; NaN where the setpoint does not use a group, jerk NaN),
  in the auto modes the mode's position target (LAND and the RTL descent: x, y and a sink
  speed ``velocity[2]``);
* ``vehicle_status`` (on change, checked at ~50 Hz, and at 1 Hz): ``arming_state`` 1
  disarmed / 2 armed, ``nav_state`` with PX4's numbers (4 AUTO_LOITER = Hold, 5 AUTO_RTL,
  14 OFFBOARD, 17 AUTO_TAKEOFF, 18 AUTO_LAND), ``failsafe`` after an offboard-loss failsafe.

Timestamps are µs since boot (the fleet's start). Also written: INFO ``sys_name`` ``PX4``,
``ver_hw``, ``ver_sw``, ``ver_sw_release``, ``sys_os_name``, ``sys_toolchain``; every vehicle
parameter (``MAV_SYS_ID`` among them) as PARAMETER; each STATUSTEXT as a LOGGING message.
Files are flushed (with a SYNC message) every second and closed on stop; a write error stops
that vehicle's log with one warning on stderr, never the fleet.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable
from pathlib import Path

from .modes import State
from .state import RtlPhase
from .telemetry import EARTH_RADIUS_M, PX4_VERSION
from .ulog import Format, ULogWriter, px4_layout
from .vehicle import Vehicle

LOG_HZ = 50.0
STATUS_PERIOD_S = 1.0
FLUSH_PERIOD_S = 1.0
NAN = math.nan
NAV_STATE = {State.DISARMED: 4, State.HOLD: 4, State.TAKEOFF: 17, State.OFFBOARD: 14,
             State.LAND: 18, State.RTL: 5}
NAV_MASK = sum(1 << n for n in set(NAV_STATE.values()))
ARMING_STANDBY, ARMING_ARMED = 1, 2
REASON_COMMAND_EXTERNAL, REASON_AUTO_DISARM_LAND, REASON_AUTO_DISARM_PREFLIGHT = 4, 7, 8
VEHICLE_TYPE_ROTARY_WING, MAV_TYPE_QUADROTOR = 1, 2
# PX4 encodes ver_sw_release as 0xMMmmpptt; type 255 = release
VER_SW_RELEASE = (PX4_VERSION[0] << 24) | (PX4_VERSION[1] << 16) | (PX4_VERSION[2] << 8) | 255

LOCAL_POSITION = (
    "uint64_t timestamp", "uint64_t timestamp_sample", "bool xy_valid", "bool z_valid",
    "bool v_xy_valid", "bool v_z_valid", "float x", "float y", "float z", "float[2] delta_xy",
    "uint8_t xy_reset_counter", "float delta_z", "uint8_t z_reset_counter", "float vx",
    "float vy", "float vz", "float z_deriv", "float[2] delta_vxy", "uint8_t vxy_reset_counter",
    "float delta_vz", "uint8_t vz_reset_counter", "float ax", "float ay", "float az",
    "float heading", "float heading_var", "float unaided_heading", "float delta_heading",
    "uint8_t heading_reset_counter", "bool heading_good_for_control", "float tilt_var",
    "bool xy_global", "bool z_global", "uint64_t ref_timestamp", "double ref_lat",
    "double ref_lon", "float ref_alt", "float dist_bottom", "float dist_bottom_var",
    "bool dist_bottom_valid", "uint8_t dist_bottom_sensor_bitfield", "float eph", "float epv",
    "float evh", "float evv", "bool dead_reckoning", "float vxy_max", "float vz_max",
    "float hagl_min", "float hagl_max",
)
TRAJECTORY_SETPOINT = (
    "uint64_t timestamp", "float[3] position", "float[3] velocity", "float[3] acceleration",
    "float[3] jerk", "float yaw", "float yawspeed",
)
VEHICLE_STATUS = (
    "uint64_t timestamp", "uint64_t armed_time", "uint64_t takeoff_time", "uint8_t arming_state",
    "uint8_t latest_arming_reason", "uint8_t latest_disarming_reason",
    "uint64_t nav_state_timestamp", "uint8_t nav_state_user_intention", "uint8_t nav_state",
    "uint8_t executor_in_charge", "uint32_t valid_nav_states_mask",
    "uint32_t can_set_nav_states_mask", "uint16_t failure_detector_status", "uint8_t hil_state",
    "uint8_t vehicle_type", "bool failsafe", "bool failsafe_and_user_took_over",
    "uint8_t failsafe_defer_state", "bool gcs_connection_lost",
    "uint8_t gcs_connection_lost_counter", "bool high_latency_data_link_lost", "bool is_vtol",
    "bool is_vtol_tailsitter", "bool in_transition_mode", "bool in_transition_to_fw",
    "uint8_t system_type", "uint8_t system_id", "uint8_t component_id",
    "bool safety_button_available", "bool safety_off", "bool power_input_valid",
    "bool usb_connected", "bool open_drone_id_system_present",
    "bool open_drone_id_system_healthy", "bool parachute_system_present",
    "bool parachute_system_healthy", "bool avoidance_system_required",
    "bool avoidance_system_valid", "bool rc_calibration_in_progress", "bool calibration_enabled",
    "bool pre_flight_checks_pass",
)
TOPICS = {"vehicle_local_position": LOCAL_POSITION, "trajectory_setpoint": TRAJECTORY_SETPOINT,
          "vehicle_status": VEHICLE_STATUS}


def reorder(definition: tuple[str, ...], fmt: Format) -> list[int]:
    """Indices into a flat tuple of values in ``definition`` order, giving ``fmt``'s order."""
    start, pos = 0, {}
    for text in definition:
        type_, name = text.split()
        n = int(type_.partition("[")[2].rstrip("]") or 0)
        pos[name] = list(range(start, start + max(1, n)))
        start += max(1, n)
    return [i for f in fmt.fields if f.name in pos for i in pos[f.name]]


def _vec(v: tuple[float, float, float] | None) -> tuple[float, float, float]:
    return (NAN, NAN, NAN) if v is None else v


class VehicleULog:
    """One vehicle's ULog. Call :meth:`sample` at ~50 Hz with the fleet time in seconds."""

    def __init__(self, v: Vehicle, path: Path) -> None:
        self.v, self.path = v, path
        self.failed = False
        w = self.w = ULogWriter(path.open("wb"), start_us=0)
        fmts = {name: w.add_format(name, px4_layout(defn)) for name, defn in TOPICS.items()}
        self.order = {name: reorder(TOPICS[name], fmts[name]) for name in TOPICS}
        for key, value in (("sys_name", "PX4"), ("ver_hw", "SWARM_SITL"), ("ver_sw", "swarm-sitl"),
                           ("sys_os_name", "Linux"), ("sys_toolchain", "CPython")):
            w.add_info(key, value)
        w.add_info("ver_sw_release", VER_SW_RELEASE, "uint32_t")
        for p in v.params.params:
            w.add_parameter(p.name, int(p.value) if p.is_int else float(p.value))
        self.ids = {name: w.subscribe(name) for name in TOPICS}
        self.ref_lla = self._origin_lla()
        self.jump = (0.0, 0.0, 0.0)
        self.resets, self.delta = 0, (0.0, 0.0, 0.0)
        self.last_status: tuple[int, int] | None = None
        self.status_t = -math.inf
        self.armed_us = self.takeoff_us = self.nav_us = 0
        self.disarm_reason, self.failsafe, self.failsafes = 0, False, v.counters.failsafes
        prev_cb = v.on_statustext

        def on_statustext(severity: int, text: str) -> None:
            if prev_cb is not None:
                prev_cb(severity, text)
            self._guard(lambda: self.w.log(severity, round(self.v.now * 1e6), text))

        v.on_statustext = on_statustext

    def _origin_lla(self) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.v.home_lla
        o = self.v.origin
        lat = lat0 + math.degrees(o[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(o[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - o[2]

    def _guard(self, action: Callable[[], None]) -> None:
        if self.failed:
            return
        try:
            action()
        except OSError as exc:
            self.failed = True
            print(f"sitl: warning: {self.path}: {exc.strerror or exc}; this vehicle's ULog "
                  "stops here", file=sys.stderr, flush=True)

    def sample(self, t_s: float, flush: bool) -> None:
        """Log local position, setpoint and (if due) status at ``t_s``; flush if asked."""

        def run() -> None:
            t_us = round(t_s * 1e6)
            self._local_position(t_us)
            if self.v.state is not State.DISARMED:
                self._setpoint(t_us)
            self._status(t_s, t_us)
            if flush:
                self.w.sync()
                self.w.flush()

        self._guard(run)

    def _local_position(self, t_us: int) -> None:
        v, b = self.v, self.v.body
        (x, y, z), (vx, vy, vz), (ax, ay, az) = v.est_pos, v.est_vel, b.acc
        jump = v.faults.jump
        if jump != self.jump:  # a position jump is what PX4 reports as an estimator reset
            self.delta = (jump[0] - self.jump[0], jump[1] - self.jump[1], jump[2] - self.jump[2])
            self.jump, self.resets = jump, (self.resets + 1) & 0xFF
        (dx, dy, dz), r = self.delta, self.resets
        eph, evh = max(v.pos_noise_m, 0.01), max(v.vel_noise_m_s, 0.01)
        lat, lon, alt = self.ref_lla
        values = (t_us, t_us, True, True, True, True, x, y, z, dx, dy, r, dz, r, vx, vy, vz, vz,
                  0.0, 0.0, 0, 0.0, 0, ax, ay, az, b.yaw_rad, 1e-4, b.yaw_rad, 0.0, 0, True,
                  1e-4, True, True, 0, lat, lon, alt, max(0.0, -b.pos[2]), 1e-4, True, 0, eph,
                  eph, evh, evh, False, 0.0, 0.0, 0.0, 0.0)
        self.w.write(self.ids["vehicle_local_position"],
                     *[values[i] for i in self.order["vehicle_local_position"]])

    def _setpoint(self, t_us: int) -> None:
        v, ap = self.v, self.v.autopilot
        yaw = yawspeed = NAN
        if v.state is State.OFFBOARD:
            sp = ap.setpoint
            pos, vel, acc = _vec(sp.pos), _vec(sp.vel), _vec(sp.acc)
            yaw = NAN if sp.yaw is None else sp.yaw
            yawspeed = NAN if sp.yaw_rate is None else sp.yaw_rate
        else:
            pos, vel, acc = v.local(ap.target), (NAN, NAN, NAN), (NAN, NAN, NAN)
            descending = v.state is State.RTL and v.vs.rtl_phase is RtlPhase.DESCEND
            if v.state is State.LAND or descending:
                pos, vel = (pos[0], pos[1], NAN), (NAN, NAN, v.param("MPC_LAND_SPEED"))
        values = (t_us, *pos, *vel, *acc, NAN, NAN, NAN, yaw, yawspeed)
        self.w.write(self.ids["trajectory_setpoint"],
                     *[values[i] for i in self.order["trajectory_setpoint"]])

    def _status(self, t_s: float, t_us: int) -> None:
        v = self.v
        key = (ARMING_STANDBY if v.state is State.DISARMED else ARMING_ARMED, NAV_STATE[v.state])
        changed = key != self.last_status
        if changed:
            self._on_change(key, t_us)
        if self.takeoff_us == 0 and key[0] == ARMING_ARMED and not v.body.on_ground:
            self.takeoff_us = t_us
        if not changed and t_s - self.status_t < STATUS_PERIOD_S - 1e-6:
            return
        self.last_status, self.status_t = key, t_s
        nav = key[1]
        intention = NAV_STATE[State.OFFBOARD] if self.failsafe else nav
        values = (t_us, self.armed_us, self.takeoff_us, key[0], REASON_COMMAND_EXTERNAL,
                  self.disarm_reason, self.nav_us, intention, nav, 0, NAV_MASK, NAV_MASK, 0, 0,
                  VEHICLE_TYPE_ROTARY_WING, self.failsafe, False, 0, v.faults.cut, 0, False,
                  False, False, False, False, MAV_TYPE_QUADROTOR, v.sysid, 1, False, True, True,
                  False, False, False, False, False, False, False, False, False, v.healthy)
        self.w.write(self.ids["vehicle_status"], *[values[i] for i in self.order["vehicle_status"]])

    def _on_change(self, key: tuple[int, int], t_us: int) -> None:
        """Bookkeeping of a mode or arming change: times, failsafe flag, disarm reason."""
        v, prev = self.v, self.last_status
        self.nav_us = t_us
        self.failsafe = v.counters.failsafes != self.failsafes  # this change was the failsafe
        self.failsafes = v.counters.failsafes
        armed, was_armed = key[0] == ARMING_ARMED, prev is not None and prev[0] == ARMING_ARMED
        if armed and not was_armed:
            self.armed_us, self.takeoff_us = t_us, 0
        elif was_armed and not armed:
            last = v.events[-1][1] if v.events else ""
            auto = "(TOUCHDOWN)" in last or "(AUTO_DISARM)" in last
            self.disarm_reason = (REASON_COMMAND_EXTERNAL if not auto else
                                  REASON_AUTO_DISARM_LAND if v.autopilot.has_flown else
                                  REASON_AUTO_DISARM_PREFLIGHT)

    def close(self) -> None:
        if not self.failed:
            self._guard(self.w.close)
        with contextlib.suppress(OSError):  # after a write error: what is buffered is lost
            self.w.sink.close()


class FleetULog:
    """The ULogs of a fleet: one :class:`VehicleULog` per vehicle in ``directory``."""

    def __init__(self, directory: str | Path, vehicles: list[Vehicle], physics_hz: float) -> None:
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        self.logs: list[VehicleULog] = []
        try:
            for v in vehicles:
                self.logs.append(VehicleULog(v, out / f"vehicle-{v.sysid}.ulg"))
        except BaseException:
            self.close()
            raise
        self.every = max(1, round(physics_hz / LOG_HZ))
        self.ticks = 0
        self.next_flush_s = FLUSH_PERIOD_S

    def tick(self, t_s: float) -> None:
        """Call once per physics step (after the vehicles stepped) with the fleet time."""
        self.ticks += 1
        if self.ticks % self.every:
            return
        flush = t_s >= self.next_flush_s
        if flush:
            self.next_flush_s = t_s + FLUSH_PERIOD_S
        for log in self.logs:
            log.sample(t_s, flush)

    def close(self) -> None:
        for log in self.logs:
            log.close()
