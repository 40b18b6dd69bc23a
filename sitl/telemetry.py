"""Telemetry: the vehicle's MAVLink streams, their default rates and their encoders.

Every stream is a message id with an encoder in :data:`ENCODERS` (``encoder(state, mav)``
queues one message on the link's encoder ``mav``). Each :class:`~sitl.peer_link.Link` keeps a
period per stream (``intervals``, seeded from :func:`onboard_rates` or :func:`gcs_rates`,
changed by SET_MESSAGE_INTERVAL) and the time it is next due; :func:`send_due` queues every
stream that is due (a link whose earliest due time, ``Link.wake_s``, lies ahead is not looked
at). A stream that falls behind skips ahead instead of bursting. While the
``telemetry=stop`` fault is active only HEARTBEAT is sent. REQUEST_MESSAGE sends any stream once
(:func:`send_stream`), AUTOPILOT_VERSION only on request. The streams sent at high rates
(HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, ODOMETRY, GLOBAL_POSITION_INT, SYS_STATUS,
EXTENDED_SYS_STATE) are packed by ``sitl.mavlink_wire`` without building pymavlink message
objects, byte for byte as pymavlink would (the others through pymavlink's ``*_send``).

Positions and velocities are the autopilot's *estimate* (with noise, faults and, with
``--sensing``, the GNSS/EKF error of ``sitl.airframe.sensing``), except GPS_RAW_INT, which
reports the receiver's fix: the true position, plus the profile's error with ``--sensing``.
ESTIMATOR_STATUS carries the profile's accuracy, ODOMETRY its position variance. ATTITUDE is
the multirotor's true attitude and rates, or the point model's tilt for its acceleration.
Latitude/longitude/altitude come from the vehicle's own local origin
(``VehicleState.origin_lla``, see ``sitl.geodesy``), as PX4 derives its global position from the
EKF origin; HOME_POSITION is the spawn point. GPS_GLOBAL_ORIGIN (the
origin itself) goes out on every link when the origin is set (:func:`send_due`, as PX4 does)
and on REQUEST_MESSAGE, which is how MAVSDK's ``get_gps_global_origin`` asks for it.

Everything here reads a :class:`~sitl.state.VehicleState` and queues on its links; STATUSTEXT
(:func:`statustext`) is sent from here too, by every part that has something to say.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from . import faults, modes, physics
from . import mavlink_wire as wire
from .modes import State
from .peer_link import Link
from .state import RtlPhase, VehicleState

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
ESTIMATOR_STATUS = mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS
ESTIMATOR_FLAGS = (  # what PX4's EKF2 reports as valid in flight with GNSS
    mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ
    | mavlink.ESTIMATOR_VELOCITY_VERT | mavlink.ESTIMATOR_POS_HORIZ_REL
    | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS
    | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS
)
TRUTH_ACCURACY_M = 0.001  # reported without --sensing, where the estimate is the truth

SENSORS = (  # present, enabled and (unless unhealthy) healthy
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (  # AUTOPILOT_VERSION.capabilities: a PX4-like subset
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_RESERVED2  # bit 16, always sent by this SITL
)
PX4_VERSION = (1, 15, 0)  # flight_sw_version reported: PX4 v1.15.0, official release
EARTH_RADIUS_M = 6_378_137.0  # spherical earth, for rough figures only (positions: sitl.geodesy)
BATTERY_FULL_MV, BATTERY_EMPTY_MV = 16_800, 14_000
BATTERY_CURRENT_ARMED_CA, BATTERY_CURRENT_IDLE_CA = 1500, 50  # BATTERY_STATUS, 10 mA units
UNKNOWN_TEMPERATURE = 32767  # INT16_MAX: temperature not known
UNUSED_CELL = 65535  # UINT16_MAX: no such cell
UNKNOWN = -1  # current consumed / energy consumed / current: not known
GPS_EPH_CM, GPS_EPV_CM, GPS_SATELLITES = 80, 120, 12
ODOMETRY_QUALITY_PCT = 100
NO_COVARIANCE: tuple[float, ...] = (math.nan,) + (0.0,) * 20  # ODOMETRY: covariance unknown
MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version
MIN_STREAM_INTERVAL_S = 0.002  # SET_MESSAGE_INTERVAL faster than 500 Hz is capped
STATUSTEXT_MAX_CHARS = 50
ON_GROUND: int = mavlink.MAV_LANDED_STATE_ON_GROUND
TAKING_OFF: int = mavlink.MAV_LANDED_STATE_TAKEOFF
IN_AIR: int = mavlink.MAV_LANDED_STATE_IN_AIR
LANDING: int = mavlink.MAV_LANDED_STATE_LANDING


def onboard_rates(attitude_hz: float) -> dict[int, float]:
    """PX4 'onboard' link default rates (Hz); ATTITUDE configurable."""
    return {
        HEARTBEAT: 1.0, LOCAL_POSITION_NED: 30.0, ODOMETRY: 30.0, ATTITUDE: attitude_hz,
        GLOBAL_POSITION_INT: 50.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0,
        HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, GPS_RAW_INT: 1.0, ESTIMATOR_STATUS: 1.0,
    }


def gcs_rates() -> dict[int, float]:
    """Lower rates on the ground-station link (like PX4's 'normal' mode)."""
    return {
        HEARTBEAT: 1.0, LOCAL_POSITION_NED: 2.0, ATTITUDE: 10.0, GLOBAL_POSITION_INT: 5.0,
        SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5,
        GPS_RAW_INT: 1.0,
    }


# ---------------------------------------------------------------- scheduling
def send_due(v: VehicleState, now: float) -> None:
    """Queue every stream message that is due at ``now`` on every link (and a new origin)."""
    stopped = v.faults.telemetry_stopped
    if v.origin_pending and not stopped:
        v.origin_pending = False
        for lk in v.links:
            gps_global_origin(v, lk.mav)
    soon = now + 1e-6
    for lk in v.links:
        if soon < lk.wake_s:  # no stream due yet on this link (most ticks)
            continue
        nd = lk.next_due
        wake = math.inf
        for mid, iv in lk.intervals.items():
            if iv <= 0.0:
                continue
            due = nd.get(mid, 0.0)
            if soon < due:
                wake = due if due < wake else wake
                continue
            nd[mid] = due = due + iv if due + iv > now else now + iv
            wake = due if due < wake else wake
            if stopped and mid != HEARTBEAT:
                continue
            send_stream(v, mid, lk)
        lk.wake_s = wake


def send_stream(v: VehicleState, mid: int, link: Link) -> None:
    """Queue one message of stream ``mid`` (a key of :data:`ENCODERS`) on ``link``."""
    if mid == LOCAL_POSITION_NED:  # the hot path, skip the dict
        local_position(v, link.mav)
        return
    ENCODERS[mid](v, link.mav)


def send_heartbeat(v: VehicleState) -> None:
    """HEARTBEAT on every link now (also sent at once on every mode change)."""
    for lk in v.links:
        heartbeat(v, lk.mav)


def statustext(v: VehicleState, severity: int, text: str, link: Link | None = None) -> None:
    """Queue a STATUSTEXT (≤ 50 chars) on one or all links, and tell ``v.on_statustext``."""
    raw = text.encode("ascii", "replace")[:STATUSTEXT_MAX_CHARS]
    for lk in [link] if link is not None else v.links:
        lk.mav.statustext_send(severity, raw)
    if v.on_statustext is not None:
        v.on_statustext(severity, text)


# ---------------------------------------------------------------- encoders
def landed_state(v: VehicleState) -> int:
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
    st = v.mode
    if st is State.DISARMED or (v.body.landed and st is not State.TAKEOFF):
        return ON_GROUND
    if st is State.TAKEOFF:
        return TAKING_OFF
    if st is State.LAND or (st is State.RTL and v.rtl_phase is RtlPhase.DESCEND):
        return LANDING
    return IN_AIR


def _boot_ms(v: VehicleState) -> int:
    return int(v.now * 1000) & 0xFFFFFFFF


def _lla(v: VehicleState, p: physics.Vec3) -> tuple[int, int, int]:
    """Local-frame NED point → (lat 1e7 deg, lon 1e7 deg, alt mm AMSL)."""
    lat, lon, alt = v.geo.lla(p)
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1000)


def _attitude_now(v: VehicleState) -> physics.Vec3:
    """(roll, pitch, yaw) rad: the tilt that produces the applied acceleration (0 disarmed)."""
    b = v.body
    if b.att is not None:  # the multirotor's true attitude (ATTITUDE is the EKF's: near it)
        return physics.quat_to_euler(b.att)
    if v.mode is State.DISARMED:
        return 0.0, 0.0, b.yaw_rad
    return physics.attitude_from_acc((b.acc[0], b.acc[1], b.acc[2]), b.yaw_rad)


def _battery_mv(v: VehicleState) -> int:
    return int(BATTERY_EMPTY_MV + (BATTERY_FULL_MV - BATTERY_EMPTY_MV) * v.battery_pct / 100)


def heartbeat(v: VehicleState, m: Any) -> None:
    st = v.mode
    status = mavlink.MAV_STATE_ACTIVE if st is not State.DISARMED else mavlink.MAV_STATE_STANDBY
    wire.HEARTBEAT.send(m, modes.custom_mode(st), mavlink.MAV_TYPE_QUADROTOR,
                        mavlink.MAV_AUTOPILOT_PX4, modes.base_mode(st), status, MAVLINK_VERSION)


def local_position(v: VehicleState, m: Any) -> None:
    p, vel = v.est_pos, v.est_vel
    wire.LOCAL_POSITION_NED.send(m, _boot_ms(v), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def attitude(v: VehicleState, m: Any) -> None:
    r, p, y = _attitude_now(v)
    wx, wy, wz = v.body.rates
    wire.ATTITUDE.send(m, _boot_ms(v), r, p, y, wx, wy, wz)


def odometry(v: VehicleState, m: Any) -> None:
    p, vel = v.est_pos, v.est_vel
    r, pt, y = _attitude_now(v)
    q = physics.euler_to_quat(r, pt, y)
    c, s = math.cos(y), math.sin(y)
    # velocity in the body frame (FRD), yaw only: small-tilt approximation
    vf, vr = vel[0] * c + vel[1] * s, -vel[0] * s + vel[1] * c
    pose_cov = NO_COVARIANCE
    if v.sensing is not None:  # upper-right triangle, row-major: x, y, z variances at 0, 6, 11
        cov = [0.0] * 21
        eh, ev = v.sensing.p.eph_m / math.sqrt(2.0), v.sensing.p.epv_m
        cov[0], cov[6], cov[11] = eh * eh, eh * eh, ev * ev
        pose_cov = tuple(cov)
    wire.ODOMETRY.send(m, int(v.now * 1e6), p[0], p[1], p[2], *q, vf, vr, vel[2], 0.0, 0.0, 0.0,
                       *pose_cov, *NO_COVARIANCE, mavlink.MAV_FRAME_LOCAL_NED,
                       mavlink.MAV_FRAME_BODY_FRD, 0, mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN,
                       ODOMETRY_QUALITY_PCT)


def global_position(v: VehicleState, m: Any) -> None:
    ps = v.shared(v.est_pos)
    lat, lon, alt = _lla(v, v.est_pos)
    vel = v.est_vel
    hdg_cdeg = int(math.degrees(v.body.yaw_rad) % 360 * 100)
    wire.GLOBAL_POSITION_INT.send(m, _boot_ms(v), lat, lon, alt, int(-ps[2] * 1000),
                                  int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100),
                                  hdg_cdeg)


def gps_raw(v: VehicleState, m: Any) -> None:
    """The receiver's fix: the truth, or with ``--sensing`` the truth plus the profile's error,
    its fix type, eph/epv (DOP × 100, as PX4 sends them) and h_acc/v_acc/vel_acc (mm, mm/s);
    an ``eph`` fault degrades the accuracy reported (``faults.accuracy``)."""
    b = v.local(v.body.pos)
    vel = v.body.vel
    speed_cm_s = int(math.hypot(vel[0], vel[1]) * 100)
    sn = v.sensing
    if sn is None:
        fix, eph, epv = faults.accuracy(v.faults, mavlink.GPS_FIX_TYPE_3D_FIX,
                                        TRUTH_ACCURACY_M, TRUTH_ACCURACY_M)
        lat, lon, alt = _lla(v, b)
        m.gps_raw_int_send(int(v.now * 1e6), fix, lat, lon, alt, GPS_EPH_CM, GPS_EPV_CM,
                           speed_cm_s, 0, GPS_SATELLITES, 0, int(eph * 1000), int(epv * 1000))
        return
    e, p = sn.last, sn.p
    fix, eph, epv = faults.accuracy(v.faults, p.fix_type, p.eph_m, p.epv_m)
    lat, lon, alt = _lla(v, (b[0] + e[0], b[1] + e[1], b[2] + e[2]))
    m.gps_raw_int_send(int(v.now * 1e6), fix, lat, lon, alt, int(p.hdop * 100),
                       int(p.hdop * 150), speed_cm_s, 0, GPS_SATELLITES, 0,
                       int(eph * 1000), int(epv * 1000), int(p.vel_sigma_m_s * 1000))


def estimator_status(v: VehicleState, m: Any) -> None:
    """EKF2's status: flags, test ratios and the position accuracy (m, 1 σ; an ``eph`` fault
    degrades it)."""
    sn = v.sensing
    if sn is None:
        h = vr = 0.0
        eph = epv = TRUTH_ACCURACY_M
    else:
        (h, vr), eph, epv = sn.test_ratios(), sn.p.eph_m, sn.p.epv_m
    _, eph, epv = faults.accuracy(v.faults, 0, eph, epv)
    m.estimator_status_send(int(v.now * 1e6), ESTIMATOR_FLAGS, 0.1, h, vr, 0.1, 0.0, 0.0, eph,
                            epv)


def sys_status(v: VehicleState, m: Any) -> None:
    health = SENSORS if v.healthy else SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    # wire order: present, enabled, health, load, voltage, current, drop rate, errors (5),
    # battery remaining, the extended sensor bits (3)
    wire.SYS_STATUS.send(m, SENSORS, SENSORS, health, 100, _battery_mv(v), UNKNOWN, 0, 0, 0, 0,
                         0, 0, int(v.battery_pct), 0, 0, 0)


def extended_sys_state(v: VehicleState, m: Any) -> None:
    wire.EXTENDED_SYS_STATE.send(m, mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state(v))


def battery(v: VehicleState, m: Any) -> None:
    armed = v.mode is not State.DISARMED
    current_ca = BATTERY_CURRENT_ARMED_CA if armed else BATTERY_CURRENT_IDLE_CA
    m.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                          UNKNOWN_TEMPERATURE, [_battery_mv(v)] + [UNUSED_CELL] * 9, current_ca,
                          UNKNOWN, UNKNOWN, int(v.battery_pct))


def home_position(v: VehicleState, m: Any) -> None:
    h = v.local(v.spawn)
    lat, lon, alt = _lla(v, h)
    m.home_position_send(lat, lon, alt, h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                         0.0, 0.0, 0.0, int(v.now * 1e6))


def gps_global_origin(v: VehicleState, m: Any) -> None:
    """The local frame's origin (PX4: the EKF origin), rounded to the message's units."""
    lat, lon, alt = v.origin_lla
    m.gps_global_origin_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                             int(v.now * 1e6))


def autopilot_version(v: VehicleState, m: Any) -> None:
    major, minor, patch = PX4_VERSION
    ver = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    m.autopilot_version_send(CAPABILITIES, ver, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                             v.sysid)


Encoder = Callable[[VehicleState, Any], None]

# stream message id -> encoder; REQUEST_MESSAGE / SET_MESSAGE_INTERVAL accept exactly these
ENCODERS: dict[int, Encoder] = {
    HEARTBEAT: heartbeat, LOCAL_POSITION_NED: local_position, ODOMETRY: odometry,
    ATTITUDE: attitude, GLOBAL_POSITION_INT: global_position, SYS_STATUS: sys_status,
    EXTENDED_SYS_STATE: extended_sys_state, HOME_POSITION: home_position,
    BATTERY_STATUS: battery, GPS_RAW_INT: gps_raw, AUTOPILOT_VERSION: autopilot_version,
    GPS_GLOBAL_ORIGIN: gps_global_origin, ESTIMATOR_STATUS: estimator_status,
}
