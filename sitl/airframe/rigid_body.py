"""A fleet of 6-DOF quadrotor rigid bodies, vectorised: arrays of shape (N, 3), (N, 4).

Frames: world local NED, body FRD; attitude a unit quaternion ``q = (w, x, y, z)`` rotating
body vectors into NED. Per vehicle the state is position, velocity, attitude, body rates and
the four rotor speeds ω (rad/s). Forces and moments (body frame unless said):

* rotor i: thrust ``k_thrust ω_i² · thrust_scale`` along −z at (x_i, y_i, 0) — roll moment
  ``−y_i T_i``, pitch moment ``x_i T_i`` — and reaction torque ``yaw_sign_i k_torque ω_i²``
  about z;
* motors: first-order lag of ω towards its command (time constant ``motor_tau_s``, exact
  discretisation), commands clipped to [0, ω_max];
* drag on the air-relative velocity ``v − wind``: linear ``−drag_linear · v_air`` (PX4 SIH's
  SIH_KDV model) plus quadratic ``−|v_b| diag(c) v_b`` on body axes (rotorpy's parasitic drag);
  angular damping ``−angular_damping · rates`` (SIH_KDW); gyroscopic ``−ω × Iω``;
* gravity; ``ext_force_n`` (N, NED) for anything else;
* the ground D = 0: a body that reaches it stops (velocity and rates zero, attitude levelled
  with its yaw kept) and stays, where it is, until its thrust lifts it (as ``sitl.physics``
  does for the point model): a landed body does not slide in the wind (it did, by the half
  step of drag the integration gave it before the ground stopped it: 1 cm/s in 5 m/s, a landed
  drone 0.3 m nearer the next one down the wind in 40 s).

Integration is at a fixed step, 250 Hz or faster, with the forces and moments held over the
step: rotor speeds exactly (first-order response, forces from their mean over the step),
velocity and rates by Euler, position and attitude with the step's mean velocity and rate
(trapezoidal; the quaternion renormalised).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .presets import GRAVITY_M_S2, Airframe

Array = np.ndarray


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product of (N, 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack((aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw),
                    axis=1)


def quat_conj(q: Array) -> Array:
    out: Array = q * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def cross(a: Array, b: Array) -> Array:
    """Row-wise cross product of (N, 3) arrays (np.cross is slow on small arrays)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=1)


def norm(v: Array) -> Array:
    """Row-wise Euclidean norm, (N,)."""
    out: Array = np.sqrt((v * v).sum(axis=1))
    return out


def dcm(q: Array) -> Array:
    """(N, 3, 3) rotation matrices R(q) (body → world) of (N, 4) quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.stack((1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                     2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                     2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)), axis=1).reshape(-1, 3, 3)


def rotate(q: Array, v: Array) -> Array:
    """R(q) v for (N, 4) quaternions and (N, 3) vectors (body → world)."""
    out: Array = np.matmul(dcm(q), v[:, :, None])[:, :, 0]
    return out


def rotate_inv(q: Array, v: Array) -> Array:
    """R(q)ᵀ v (world → body)."""
    out: Array = np.matmul(v[:, None, :], dcm(q))[:, 0, :]
    return out


def dcm_z(q: Array) -> Array:
    """Third column of R(q): the body z axis in the world frame, (N, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack((2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)), axis=1)


def yaw_of(q: Array) -> Array:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out: Array = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return out


def euler_of(q: Array) -> Array:
    """(N, 3) roll, pitch, yaw (ZYX) of (N, 4) quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.stack((roll, pitch, yaw_of(q)), axis=1)


def yaw_quat(yaw: Array) -> Array:
    h = 0.5 * yaw
    zero = np.zeros_like(h)
    return np.stack((np.cos(h), zero, zero, np.sin(h)), axis=1)


@dataclass
class Bodies:
    """The true state of N vehicles (shared local NED frame)."""

    pos: Array  # (N, 3) m
    vel: Array  # (N, 3) m/s
    q: Array  # (N, 4) body → NED
    rates: Array  # (N, 3) rad/s, body FRD
    omega: Array  # (N, 4) rotor speeds, rad/s
    acc: Array  # (N, 3) kinematic acceleration of the last step, m/s²
    ang_acc: Array  # (N, 3) angular acceleration of the last step, rad/s²
    on_ground: Array  # (N,) bool

    @classmethod
    def at_rest(cls, pos: Array, yaw: Array) -> Bodies:
        n = len(pos)
        z3 = np.zeros((n, 3))
        return cls(pos=np.array(pos, dtype=float), vel=z3.copy(), q=yaw_quat(np.asarray(yaw)),
                   rates=z3.copy(), omega=np.zeros((n, 4)), acc=z3.copy(), ang_acc=z3.copy(),
                   on_ground=np.ones(n, dtype=bool))


class Model:
    """The airframe's constants as arrays, and one integration step of every body."""

    def __init__(self, af: Airframe) -> None:
        self.af = af
        xy = np.array(af.rotor_xy_m)
        self.rx, self.ry = xy[:, 0], xy[:, 1]
        self.yaw_sign = np.array(af.yaw_sign)
        self.inertia = np.array(af.inertia_kg_m2)
        self.drag_q = np.array(af.drag_quadratic)
        self.quadratic = bool(self.drag_q.any())
        self.motor_k = 0.0  # 1 - exp(-dt / tau), set per dt
        self.motor_mean = 0.0  # mean of exp(-t / tau) over a step
        self._dt = -1.0

    def thrusts(self, b: Bodies, thrust_scale: Array) -> Array:
        """(N, 4) rotor thrusts, N."""
        out: Array = self.af.k_thrust * b.omega**2 * thrust_scale[:, None]
        return out

    def step(self, b: Bodies, omega_cmd: Array, wind: Array, thrust_scale: Array,
             ext_force_n: Array | None, dt: float) -> None:
        """Advance every body by ``dt`` (in place). Written per component: numpy's cost here is
        per operation, not per vehicle."""
        af = self.af
        if dt != self._dt:
            self._dt, self.motor_k = dt, 1.0 - math.exp(-dt / af.motor_tau_s)
            self.motor_mean = self.motor_k * af.motor_tau_s / dt
        # rotor speeds: exact first-order response to the held command (within [0, ω_max]);
        # the forces use its mean over the step
        gap = b.omega - omega_cmd
        b.omega = omega_cmd + gap * (1.0 - self.motor_k)
        w_mean = omega_cmd + gap * self.motor_mean
        w2 = w_mean**2 * thrust_scale[:, None]
        thrust = af.k_thrust * w2
        v_air = b.vel - wind
        f = v_air * -af.drag_linear_n_s_m
        if ext_force_n is not None:
            f += ext_force_n
        if self.quadratic:
            rot = dcm(b.q)
            v_air_b = np.matmul(v_air[:, None, :], rot)[:, 0, :]
            f_b = -norm(v_air_b)[:, None] * self.drag_q * v_air_b
            f += np.matmul(rot, f_b[:, :, None])[:, :, 0]
        f -= dcm_z(b.q) * thrust.sum(axis=1)[:, None]
        acc = f * (1.0 / af.mass_kg)
        acc[:, 2] += GRAVITY_M_S2
        r = b.rates
        ir = self.inertia * r
        torque = np.empty_like(r)
        torque[:, 0] = -(thrust @ self.ry) - (r[:, 1] * ir[:, 2] - r[:, 2] * ir[:, 1])
        torque[:, 1] = thrust @ self.rx - (r[:, 2] * ir[:, 0] - r[:, 0] * ir[:, 2])
        torque[:, 2] = af.k_torque * (w2 @ self.yaw_sign) - (
            r[:, 0] * ir[:, 1] - r[:, 1] * ir[:, 0])
        torque -= af.angular_damping_nm_s * r
        b.ang_acc = torque / self.inertia
        half = 0.5 * dt
        held_ne = b.pos[b.on_ground, :2].copy()  # (the ground holds a landed body in place)
        b.pos += (b.vel + acc * half) * dt  # trapezoidal: exact for a constant acceleration
        b.vel += acc * dt
        h = (r + b.ang_acc * half) * half  # the step's mean rate, halved
        r += b.ang_acc * dt
        q = b.q
        p, qq, rr = h[:, 0], h[:, 1], h[:, 2]
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        q = np.stack((w - x * p - y * qq - z * rr, x + w * p + y * rr - z * qq,
                      y + w * qq - x * rr + z * p, z + w * rr + x * qq - y * p), axis=1)
        b.q = q / norm(q)[:, None]
        b.acc = acc
        self._ground(b, held_ne)

    @staticmethod
    def _ground(b: Bodies, held_ne: Array) -> None:
        """Bodies at or below D = 0 stop there; those that were down already stay where they
        were (``held_ne``: their North, East before the step)."""
        was = b.on_ground
        down = b.pos[:, 2] >= 0.0
        b.on_ground = down
        if not down.any():
            return
        stay = down[was]
        b.pos[np.flatnonzero(was)[stay], :2] = held_ne[stay]
        down = down.copy()
        b.pos[down, 2] = 0.0
        b.vel[down] = 0.0
        b.acc[down] = 0.0
        b.rates[down] = 0.0
        b.ang_acc[down] = 0.0
        b.q[down] = yaw_quat(yaw_of(b.q[down]))
