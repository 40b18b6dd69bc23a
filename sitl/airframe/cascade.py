"""PX4's multicopter position controller, vectorised over vehicles.

Read from PX4-Autopilot ``src/modules/mc_pos_control/PositionControl/PositionControl.cpp`` and
``ControlMath.cpp`` (not copied): per axis, a setpoint that is NaN is not used.

1. position P: ``vel_sp += MPC_XY_P / MPC_Z_P · (pos_sp − pos)`` (ControlMath::addIfNotNan), the
   horizontal velocity limited with priority to the position term (constrainXY), the vertical
   one to [−MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN];
2. velocity PID: ``acc = acc_sp + P·(vel_sp − vel) + I − D·accel`` (MPC_*_VEL_{P,I,D}_ACC);
3. acceleration → thrust vector (_accelerationControl): the body z axis along
   ``(−a_x, −a_y, g)`` with its tilt limited to MPC_TILTMAX_AIR, collective thrust
   ``a_z·h/g − h`` (h the hover thrust) divided by the tilt's cosine, at least MPC_THR_MIN;
   then the vertical thrust saturated at MPC_THR_MAX keeping a horizontal margin
   MPC_THR_XY_MARG, the horizontal one with what is left;
4. integral: vertical anti-windup at the thrust limits, horizontal tracking anti-windup
   (gain 2/P) while the horizontal acceleration is short of the setpoint's, the vertical
   integral limited to ±g.

An acceleration-only setpoint (position and velocity NaN) therefore has no position or velocity
feedback at all: it goes through step 3 alone, so a hover-thrust error becomes vertical drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .presets import GRAVITY_M_S2
from .rigid_body import cross, norm

Array = np.ndarray


@dataclass
class PosGains:
    """Per vehicle (N,) gains and limits, from the MPC_* parameters."""

    pos_p: Array  # (N, 3)
    vel_p: Array  # (N, 3)
    vel_i: Array  # (N, 3)
    vel_d: Array  # (N, 3)
    tilt_max_rad: Array  # (N,)
    thr_min: Array
    thr_max: Array
    thr_xy_marg: Array


def _add_if_not_nan(sp: Array, add: Array) -> Array:
    """ControlMath::addIfNotNan, elementwise."""
    return np.where(np.isnan(sp), add, np.where(np.isnan(add), sp, sp + add))


def constrain_xy(v0: Array, v1: Array, vmax: Array) -> Array:
    """ControlMath::constrainXY over (N, 2): v0 + v1 limited to ``vmax``, v0 first."""
    s = v0 + v1
    n_s = norm(s)
    n0 = norm(v0)
    n1 = norm(v1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u0 = v0 / n0[:, None]
        u1 = v1 / n1[:, None]
        m = (u1 * v0).sum(axis=1)
        c = n0 * n0 - vmax * vmax
        k = -m + np.sqrt(np.maximum(m * m - c, 0.0))
        out = np.where((n0 >= vmax)[:, None], u0 * vmax[:, None], v0 + u1 * k[:, None])
        out = np.where((n0 < 1e-3)[:, None], u1 * vmax[:, None], out)
    res: Array = np.where((n_s <= vmax)[:, None] | np.isnan(n_s)[:, None], s, out)
    return res


def limit_tilt(body_z: Array, tilt_max: Array) -> Array:
    """ControlMath::limitTilt against world up (0, 0, 1), (N, 3) unit vectors."""
    dot = np.clip(body_z[:, 2], -1.0, 1.0)
    angle = np.minimum(np.arccos(dot), tilt_max)
    rej = body_z.copy()
    rej[:, 2] = 0.0
    n = norm(rej)
    rej[n < 1e-6] = (1.0, 0.0, 0.0)
    n = np.where(n < 1e-6, 1.0, n)
    out: Array = rej / n[:, None] * np.sin(angle)[:, None]
    out[:, 2] = np.cos(angle)
    return out


def acceleration_control(acc: Array, hover: Array, g: PosGains) -> Array:
    """Acceleration setpoint (NED, no gravity) → thrust vector (normalised, NED, z < 0)."""
    body_z = np.stack((-acc[:, 0], -acc[:, 1], np.full(len(acc), GRAVITY_M_S2)), axis=1)
    body_z /= norm(body_z)[:, None]
    body_z = limit_tilt(body_z, g.tilt_max_rad)
    ct = (acc[:, 2] * (hover / GRAVITY_M_S2) - hover) / body_z[:, 2]
    ct = np.minimum(ct, -g.thr_min)
    out: Array = body_z * ct[:, None]
    return out


@dataclass
class PosSetpoint:
    """(N, 3) setpoints, NaN where unused, and the velocity limits (N,)."""

    pos: Array
    vel: Array
    acc: Array
    vel_max_xy: Array
    vel_max_up: Array
    vel_max_down: Array


def position_control(pos: Array, vel: Array, accel: Array, sp: PosSetpoint, vel_int: Array,
                     hover: Array, g: PosGains, dt: float) -> Array:
    """One PositionControl::update of every vehicle → thrust vector (N, 3); ``vel_int`` (N, 3)
    is updated in place."""
    vel_from_pos = (sp.pos - pos) * g.pos_p
    vel_sp = _add_if_not_nan(sp.vel, vel_from_pos)
    vfp0 = np.nan_to_num(vel_from_pos)
    vel_sp[:, :2] = constrain_xy(vfp0[:, :2], vel_sp[:, :2] - vfp0[:, :2], sp.vel_max_xy)
    vel_sp[:, 2] = np.clip(vel_sp[:, 2], -sp.vel_max_up, sp.vel_max_down)
    err = vel_sp - vel
    acc_sp = _add_if_not_nan(sp.acc, err * g.vel_p + vel_int - accel * g.vel_d)
    thr = acceleration_control(np.nan_to_num(acc_sp), hover, g)
    stuck = ((thr[:, 2] >= -g.thr_min) & (err[:, 2] >= 0)) | \
            ((thr[:, 2] <= -g.thr_max) & (err[:, 2] <= 0))
    err[stuck, 2] = 0.0
    xy_norm = norm(thr[:, :2])
    tmax2 = g.thr_max**2
    z_max2 = tmax2 - np.minimum(xy_norm, g.thr_xy_marg) ** 2
    thr[:, 2] = np.maximum(thr[:, 2], -np.sqrt(z_max2))
    xy_max = np.sqrt(np.maximum(tmax2 - thr[:, 2] ** 2, 0.0))
    scale = np.where(xy_norm > xy_max, xy_max / np.maximum(xy_norm, 1e-9), 1.0)
    thr[:, :2] *= scale[:, None]
    acc_lim_xy = thr[:, :2] * (GRAVITY_M_S2 / hover)[:, None]
    acc_xy = np.nan_to_num(acc_sp[:, :2])
    # PX4 runs the tracking anti-windup only when saturated (the produced acceleration short of
    # the setpoint's): unsaturated, a vertical acceleration alone makes them differ, and an
    # integrator fed that difference in a steady wind held a drone 0.3 m upwind of its point
    saturated = (acc_xy**2).sum(axis=1) > (acc_lim_xy**2).sum(axis=1)
    err[:, :2] -= np.where(saturated[:, None], (2.0 / g.vel_p[:, :1]) * (acc_xy - acc_lim_xy),
                           0.0)
    vel_int += np.nan_to_num(err) * g.vel_i * dt
    vel_int[:, 2] = np.clip(vel_int[:, 2], -GRAVITY_M_S2, GRAVITY_M_S2)
    return thr


def thrust_to_attitude(thr: Array, yaw_sp: Array) -> tuple[Array, Array]:
    """ControlMath::thrustToAttitude: thrust vector + yaw → attitude setpoint quaternion (N, 4)
    (w, x, y, z) and collective thrust (N,) in [0, 1]."""
    body_z = -thr
    n = norm(body_z)[:, None]
    body_z = np.where(n < 1e-6, np.array([0.0, 0.0, 1.0]), body_z / np.maximum(n, 1e-9))
    y_c = np.stack((-np.sin(yaw_sp), np.cos(yaw_sp), np.zeros_like(yaw_sp)), axis=1)
    body_x = cross(y_c, body_z)
    body_x /= norm(body_x)[:, None]
    body_y = cross(body_z, body_x)
    rot = np.stack((body_x, body_y, body_z), axis=2)  # columns
    return dcm_to_quat(rot), n[:, 0]


def dcm_to_quat(r: Array) -> Array:
    """(N, 3, 3) rotation matrices → (N, 4) quaternions (w, x, y, z), Shepperd's method."""
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cand = np.stack((tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]), axis=1)
    k = cand.argmax(axis=1)
    q = np.empty((len(r), 4))
    for i in range(4):
        m = k == i
        if not m.any():
            continue
        s = r[m]
        if i == 0:
            t = np.sqrt(1.0 + tr[m]) * 2
            q[m] = np.stack((0.25 * t, (s[:, 2, 1] - s[:, 1, 2]) / t,
                             (s[:, 0, 2] - s[:, 2, 0]) / t, (s[:, 1, 0] - s[:, 0, 1]) / t), axis=1)
        else:
            a, b, c = i - 1, i % 3, (i + 1) % 3
            t = np.sqrt(1.0 + s[:, a, a] - s[:, b, b] - s[:, c, c]) * 2
            qq = np.empty((int(m.sum()), 4))
            qq[:, 0] = (s[:, c, b] - s[:, b, c]) / t
            qq[:, 1 + a] = 0.25 * t
            qq[:, 1 + b] = (s[:, b, a] + s[:, a, b]) / t
            qq[:, 1 + c] = (s[:, c, a] + s[:, a, c]) / t
            q[m] = qq
    return q
