"""PX4's multicopter attitude and rate controllers, vectorised over vehicles.

Read from PX4-Autopilot ``src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp`` and
``src/lib/rate_control/rate_control.cpp`` (not copied).

Attitude (:func:`attitude_control`): the *reduced* setpoint turns the current thrust axis onto
the desired one by the shortest rotation; the yaw part of the full setpoint is mixed back in
scaled by MC_YAW_WEIGHT; the error quaternion ``qe = q⁻¹ q_d`` gives ``2·imag(qe)`` (canonical),
times MC_ROLL_P / MC_PITCH_P / MC_YAW_P (the yaw gain divided by the weight, as PX4 does), plus
the yaw-rate feed-forward about world z; rates limited to MC_*RATE_MAX.

Rate (:class:`RateControl`): ``torque = K·(P·e + I − D·α)`` (PX4's K multiplies P, I and D:
MC_*RATE_K), the integral frozen while landed, its gain reduced for large errors
(``1 − (e/400°/s)²``) and limited to MC_*_INT_LIM. Torque is normalised (the mixer's input).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rigid_body import cross, norm, quat_mul

Array = np.ndarray
I_FACTOR_RATE_RAD_S = np.radians(400.0)


def shortest_rotation(a: Array, b: Array) -> Array:
    """Quaternion rotating unit vectors ``a`` onto ``b`` (PX4's Quatf(a, b)), (N, 4)."""
    c = cross(a, b)
    d = (a * b).sum(axis=1)
    q = np.concatenate(((1.0 + d)[:, None], c), axis=1)
    n = norm(q)[:, None]
    anti = n[:, 0] < 1e-6  # opposite: any axis orthogonal to a
    if anti.any():
        q[anti] = (0.0, 1.0, 0.0, 0.0)
        n[anti] = 1.0
    out: Array = q / n
    return out


def world_z_in_body(q: Array) -> Array:
    """R(q)ᵀ (0, 0, 1): the third row of R(q), (N, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=1)


@dataclass
class AttGains:
    p: Array  # (N, 3) MC_ROLL_P, MC_PITCH_P, MC_YAW_P / yaw weight
    yaw_weight: Array  # (N,)
    rate_max: Array  # (N, 3) rad/s


def attitude_control(q: Array, qd: Array, yawspeed_sp: Array, g: AttGains) -> Array:
    """Body rate setpoints (N, 3) that take attitude ``q`` to ``qd``.

    PX4 forms the reduced setpoint in the world frame, ``Quatf(e_z, e_z_d) · q``; the same
    rotation written in the body frame is ``q · Quatf((0, 0, 1), z_d)`` with ``z_d`` the desired
    thrust axis seen from the body (``dcm_z(q⁻¹ q_d)``), which costs fewer operations.
    """
    qe_full = quat_mul(q * _CONJ, qd)
    w, x, y, z = qe_full[:, 0], qe_full[:, 1], qe_full[:, 2], qe_full[:, 3]
    z0, z1, z2 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    r0 = 1.0 + z2  # q_red = (1 + z2, -z1, z0, 0) / norm: (0, 0, 1) onto z_d
    n = np.sqrt(r0 * r0 + z1 * z1 + z0 * z0)
    flip = n < 1e-6
    n = np.where(flip, 1.0, n)
    r0, r1, r2 = r0 / n, np.where(flip, 1.0, -z1 / n), z0 / n
    # q_mix = q_red⁻¹ · qe_full (q_red has no z part)
    m0 = r0 * w + r1 * x + r2 * y
    m3 = r0 * z - r1 * y + r2 * x
    sgn = np.where(m0 < 0.0, -1.0, 1.0)
    yw = g.yaw_weight
    c = np.cos(yw * np.arccos(np.minimum(np.maximum(m0 * sgn, -1.0), 1.0)))
    s = np.sin(yw * np.arcsin(np.minimum(np.maximum(m3 * sgn, -1.0), 1.0)))
    # qe = q_red · (c, 0, 0, s)
    e0 = r0 * c
    rate_sp = np.stack((r1 * c + r2 * s, r2 * c - r1 * s, r0 * s), axis=1)
    rate_sp *= np.where(e0 < 0.0, -2.0, 2.0)[:, None] * g.p
    if yawspeed_sp.any():
        rate_sp += world_z_in_body(q) * yawspeed_sp[:, None]
    out: Array = np.minimum(np.maximum(rate_sp, -g.rate_max), g.rate_max)
    return out


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


@dataclass
class RateGains:
    p: Array  # (N, 3), already multiplied by K
    i: Array
    d: Array
    int_lim: Array


class RateControl:
    """The rate PID's state (integral) for N vehicles."""

    def __init__(self, n: int) -> None:
        self.integral = np.zeros((n, 3))

    def update(self, rates: Array, rate_sp: Array, ang_acc: Array, g: RateGains, dt: float,
               hold: Array) -> Array:
        """Torque (N, 3); ``hold`` (N, 1) is 1.0 where the integral runs, 0.0 where it is frozen
        (landed)."""
        err = rate_sp - rates
        torque = g.p * err + self.integral - g.d * ang_acc
        i_factor = np.maximum(0.0, 1.0 - (err / I_FACTOR_RATE_RAD_S) ** 2)
        new = np.minimum(np.maximum(self.integral + i_factor * g.i * err * dt, -g.int_lim),
                         g.int_lim)
        self.integral += (new - self.integral) * hold  # frozen where hold is 0
        out: Array = torque
        return out
