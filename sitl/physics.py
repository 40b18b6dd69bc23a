"""Pure vehicle dynamics: a double integrator ``p̈ = a`` with multicopter-like limits.

Frames and units: local NED, metres, m/s, m/s². Acceleration commands are *without* gravity
(0 = hover), as PX4 interprets offboard acceleration setpoints. The ground is the plane D = 0
(D > 0 is below ground); a vehicle cannot pass through it. Everything here is plain floats and
the standard library so that one step for one vehicle costs a few microseconds.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

GRAVITY_M_S2 = 9.81
LANDED_SPEED_M_S = 0.15  # below this, on the ground, the vehicle is "landed"

Vec3 = tuple[float, float, float]


def finite(*xs: float) -> bool:
    """True if no value is NaN or infinite."""
    return all(math.isfinite(x) for x in xs)


@dataclass(frozen=True)
class Limits:
    """Multicopter limits, named after the PX4 parameters they stand for."""

    acc_hor_max_m_s2: float = 5.0  # MPC_ACC_HOR_MAX
    acc_up_max_m_s2: float = 4.0  # MPC_ACC_UP_MAX
    acc_down_max_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    vel_hor_max_m_s: float = 12.0  # MPC_XY_VEL_MAX
    vel_up_max_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    vel_down_max_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN


@dataclass(frozen=True)
class Gains:
    """PX4 position / velocity controller gains (MPC_XY_P, MPC_Z_P, MPC_*_VEL_P_ACC)."""

    pos_xy: float = 0.95
    pos_z: float = 1.0
    vel_xy: float = 1.8
    vel_z: float = 4.0


@dataclass
class Body:
    """True state of one vehicle. ``acc`` is the applied acceleration after limits and lag."""

    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw_rad: float = 0.0
    on_ground: bool = True
    #: the rigid body's attitude (w, x, y, z) and body rates (rad/s), written by the multirotor
    #: model (``sitl.airframe``); None for the point model (attitude from ``acc``)
    att: tuple[float, float, float, float] | None = None
    rates: Vec3 = (0.0, 0.0, 0.0)

    @property
    def landed(self) -> bool:
        """Landed detector: on the ground and nearly still."""
        v = self.vel
        return self.on_ground and abs(v[0]) + abs(v[1]) + abs(v[2]) < LANDED_SPEED_M_S


def _clip(v: Vec3, hor_max: float, up_max: float, down_max: float) -> Vec3:
    """Clip the horizontal norm of ``v`` to ``hor_max`` and its down component to
    ``[-up_max, down_max]`` (NED: up is negative)."""
    n, e, d = v
    h = math.hypot(n, e)
    if h > hor_max:
        s = hor_max / h
        n, e = n * s, e * s
    return n, e, min(max(d, -up_max), down_max)


def clip_acc(a: Vec3, lim: Limits) -> Vec3:
    """Clip a commanded acceleration to the horizontal norm and vertical limits."""
    return _clip(a, lim.acc_hor_max_m_s2, lim.acc_up_max_m_s2, lim.acc_down_max_m_s2)


def clip_vel(v: Vec3, lim: Limits) -> Vec3:
    """Clip a velocity to the horizontal norm and the climb / descent limits."""
    return _clip(v, lim.vel_hor_max_m_s, lim.vel_up_max_m_s, lim.vel_down_max_m_s)


def control(
    pos: Vec3,
    vel: Vec3,
    pos_sp: Vec3 | None,
    vel_sp: Vec3 | None,
    acc_sp: Vec3 | None,
    lim: Limits,
    gains: Gains = Gains(),
) -> Vec3:
    """PX4-like cascade: position P → velocity (with feed-forward) P → acceleration.

    Any of the setpoints may be None (not used). With only ``acc_sp`` the command is that
    acceleration; with nothing the result is zero acceleration (keep velocity).
    """
    if pos_sp is None and vel_sp is None:
        return clip_acc(acc_sp, lim) if acc_sp is not None else (0.0, 0.0, 0.0)
    vn, ve, vd = vel_sp if vel_sp is not None else (0.0, 0.0, 0.0)
    if pos_sp is not None:
        vn += gains.pos_xy * (pos_sp[0] - pos[0])
        ve += gains.pos_xy * (pos_sp[1] - pos[1])
        vd += gains.pos_z * (pos_sp[2] - pos[2])
    vn, ve, vd = clip_vel((vn, ve, vd), lim)
    an, ae, ad = acc_sp if acc_sp is not None else (0.0, 0.0, 0.0)
    an += gains.vel_xy * (vn - vel[0])
    ae += gains.vel_xy * (ve - vel[1])
    ad += gains.vel_z * (vd - vel[2])
    return clip_acc((an, ae, ad), lim)


def step(
    body: Body,
    acc_cmd: Vec3,
    dt: float,
    lim: Limits,
    armed: bool,
    lag_s: float = 0.0,
    disturbance: Vec3 = (0.0, 0.0, 0.0),
) -> None:
    """Advance ``body`` by ``dt`` seconds (in place).

    ``acc_cmd`` is clipped to the limits, passed through a first-order lag of time constant
    ``lag_s`` (0 = none), then ``disturbance`` (wind, downwash; m/s²) is added. A disarmed
    vehicle produces no thrust: it falls (a_D = g) until it rests on the ground.
    """
    if armed:
        c = clip_acc(acc_cmd, lim)
        if lag_s > 0.0:
            k = min(1.0, dt / lag_s)
            a = body.acc
            c = (a[0] + (c[0] - a[0]) * k, a[1] + (c[1] - a[1]) * k, a[2] + (c[2] - a[2]) * k)
    else:
        c = (0.0, 0.0, GRAVITY_M_S2)
    an = c[0] + disturbance[0]
    ae = c[1] + disturbance[1]
    ad = c[2] + disturbance[2]
    v = body.vel
    p = body.pos
    if body.on_ground and ad >= 0.0:
        # resting on the ground: no thrust to lift off, friction holds it in place
        body.acc = [0.0, 0.0, 0.0] if not armed else [c[0], c[1], c[2]]
        body.vel = [0.0, 0.0, 0.0]
        p[2] = 0.0
        return
    vn, ve, vd = v[0] + an * dt, v[1] + ae * dt, v[2] + ad * dt
    if armed:
        vn, ve, vd = clip_vel((vn, ve, vd), lim)
    pn, pe, pd = p[0] + vn * dt, p[1] + ve * dt, p[2] + vd * dt
    on_ground = False
    if pd >= 0.0:
        pd = 0.0
        on_ground = True
        vd = 0.0
        vn = ve = 0.0  # touchdown stops the vehicle
    body.pos = [pn, pe, pd]
    body.vel = [vn, ve, vd]
    body.acc = [c[0], c[1], c[2]]
    body.on_ground = on_ground


def step_yaw(yaw_rad: float, yaw_sp: float | None, yaw_rate_sp: float | None, dt: float,
             max_rate_rad_s: float = math.radians(60.0)) -> float:
    """Turn towards ``yaw_sp`` (or at ``yaw_rate_sp``), rate limited; result in (-pi, pi]."""
    if yaw_sp is not None:
        err = math.remainder(yaw_sp - yaw_rad, math.tau)
        rate = max(-max_rate_rad_s, min(max_rate_rad_s, 2.0 * err))
    elif yaw_rate_sp is not None:
        rate = max(-max_rate_rad_s, min(max_rate_rad_s, yaw_rate_sp))
    else:
        return yaw_rad
    return math.remainder(yaw_rad + rate * dt, math.tau)


def attitude_from_acc(acc: Vec3, yaw_rad: float) -> Vec3:
    """(roll, pitch, yaw) in rad of a multicopter producing NED acceleration ``acc``.

    The thrust vector is ``acc - g``; the body z axis points against it. Accelerating forward
    pitches the nose down (negative pitch), accelerating right rolls right (positive roll).
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    ax = acc[0] * c + acc[1] * s  # forward
    ay = -acc[0] * s + acc[1] * c  # right
    up = max(GRAVITY_M_S2 - acc[2], 0.1)
    pitch = math.atan2(-ax, up)
    roll = math.atan2(ay, math.hypot(ax, up))
    return roll, pitch, yaw_rad


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles → unit quaternion (w, x, y, z), scalar first, body → NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: tuple[float, float, float, float]) -> Vec3:
    """Unit quaternion (w, x, y, z), body → NED → ZYX Euler angles (roll, pitch, yaw), rad."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class Gust:
    """Wind gusts as an Ornstein-Uhlenbeck acceleration disturbance (m/s², seeded)."""

    sigma_m_s2: float = 0.0
    tau_s: float = 2.0
    state: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def step(self, rng: random.Random, dt: float) -> Vec3:
        if self.sigma_m_s2 <= 0.0:
            return (0.0, 0.0, 0.0)
        k = dt / self.tau_s
        q = self.sigma_m_s2 * math.sqrt(2.0 * k)
        s = self.state
        for i in range(3):
            s[i] += -s[i] * k + q * rng.gauss(0.0, 1.0)
        return (s[0], s[1], s[2] * 0.3)


def downwash(
    me: Vec3, others: list[Vec3], radius_m: float, strength_m_s2: float, depth_m: float = 3.0
) -> float:
    """Downward acceleration (m/s², NED +D) on a vehicle at ``me`` from airborne ``others``.

    A vehicle directly above within horizontal ``radius_m`` and up to ``depth_m`` higher pushes
    down with ``strength_m_s2``, fading linearly with horizontal and vertical distance.
    """
    if strength_m_s2 <= 0.0 or radius_m <= 0.0:
        return 0.0
    total = 0.0
    for o in others:
        dz = me[2] - o[2]  # > 0: the other one is above me
        if dz <= 0.0 or dz > depth_m:
            continue
        h = math.hypot(me[0] - o[0], me[1] - o[1])
        if h >= radius_m:
            continue
        total += strength_m_s2 * (1.0 - h / radius_m) * (1.0 - dz / depth_m)
    return total
