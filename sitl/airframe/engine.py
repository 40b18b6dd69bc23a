"""The fleet-wide multirotor engine: PX4's cascade, the mixer and the rigid bodies of N vehicles.

Per fleet tick the fleet calls :meth:`Engine.control` once (the position controller, at the
fleet's physics rate, on each vehicle's *estimate* and setpoints) and :meth:`Engine.physics`
(attitude control, rate control, allocation and the rigid body, substepped at
``substeps × physics_hz`` ≥ 250 Hz, with the battery's thrust). The air — wind, gusts, the
wakes of the vehicles above — is updated with the position controller. Every
array is (N, …); vehicle i is sysid i + 1.

The hover thrust the controller uses is PX4's: with MPC_USE_HTE = 1 (the default) it is an
estimate that starts at MPC_THR_HOVER and converges (time constant :data:`HTE_TAU_S`, in the air)
to the airframe's true hover thrust times ``1 + e``, ``e`` a seeded per-vehicle error
(``hover_thrust_error``, σ); with MPC_USE_HTE = 0 it is MPC_THR_HOVER itself. The true hover
thrust rises as the battery sags: thrust is scaled by ``(V / V_full)²``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import cascade, mixer
from .attitude_rate import AttGains, RateControl, RateGains, attitude_control
from .cascade import PosGains, PosSetpoint
from .presets import Airframe
from .rigid_body import Bodies, Model
from .wake import wake_velocity
from .wind import Wind

Array = np.ndarray
HTE_TAU_S = 2.0
MIN_PHYSICS_HZ = 250.0
#: per-vehicle engine modes
DISARMED, IDLE, FLYING = 0, 1, 2


@dataclass(frozen=True)
class Disturbances:
    """What pushes the airframe besides its own rotors (the SITL config's ``[airframe]``)."""

    wind_m_s: float = 0.0
    wind_from_deg: float = 0.0
    gust_m_s: float | None = None  # σ_w; None: 0.1 × wind (MIL-F-8785C)
    downwash: bool = True
    hover_thrust_error: float = 0.03  # σ of the hover-thrust estimate's relative error
    battery_sag: bool = True


def substeps_for(physics_hz: float) -> int:
    return max(1, math.ceil(MIN_PHYSICS_HZ / physics_hz - 1e-9))


class Engine:
    """N multirotors and their PX4 controllers."""

    def __init__(self, af: Airframe, pos: Array, yaw: Array, dist: Disturbances,
                 seed: int) -> None:
        n = len(pos)
        self.n, self.af, self.dist = n, af, dist
        self.model = Model(af)
        self.bodies = Bodies.at_rest(pos, yaw)
        self.coeffs = mixer.allocation(af)
        rng = np.random.default_rng(seed)
        self.hte_error = rng.normal(0.0, dist.hover_thrust_error, n)
        self.wind = Wind(n, dist.wind_m_s, dist.wind_from_deg, seed + 1, dist.gust_m_s)
        self.vel_int = np.zeros((n, 3))
        self.rate = RateControl(n)
        self.mode = np.zeros(n, dtype=int)
        self._fly = np.zeros((n, 1))  # 1.0 where FLYING (set by control)
        self._omega_max = np.zeros((n, 1))  # ω_max where armed, else 0
        self.q_sp = self.bodies.q.copy()
        self.thrust_sp = np.zeros(n)
        self.yawspeed_sp = np.zeros(n)
        self.thrust_scale = np.ones(n)
        self.wind_now = np.zeros((n, 3))
        self._p: dict[str, Array] = {}
        self.hover = np.full(n, af.hover_thrust)
        self.use_hte = np.ones(n, dtype=bool)

    # ---------------------------------------------------------------- parameters
    def set_params(self, i: int, get: Callable[[str], float]) -> None:
        """Take vehicle ``i``'s MPC_* / MC_* parameters (at start and after any change)."""
        vals = {name: get(name) for name in PARAM_NAMES}
        if not self._p:
            self._p = {k: np.zeros(self.n) for k in PARAM_NAMES}
            self.hover[:] = np.nan
        old = self._p["MPC_THR_HOVER"][i]
        for k, x in vals.items():
            self._p[k][i] = x
        self.use_hte[i] = vals["MPC_USE_HTE"] >= 1
        if math.isnan(self.hover[i]) or vals["MPC_THR_HOVER"] != old:
            new = vals["MPC_THR_HOVER"]
            if not math.isnan(self.hover[i]):  # PositionControl::updateHoverThrust
                self.vel_int[i, 2] += (new - self.hover[i]) * 9.81 / new
            self.hover[i] = new
        self._gains()

    def _gains(self) -> None:
        p = self._p
        col = np.stack
        self.pos_gains = PosGains(
            pos_p=col((p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]), axis=1),
            vel_p=col((p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]), 1),
            vel_i=col((p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]), 1),
            vel_d=col((p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]), 1),
            tilt_max_rad=np.radians(p["MPC_TILTMAX_AIR"]), thr_min=p["MPC_THR_MIN"],
            thr_max=p["MPC_THR_MAX"], thr_xy_marg=p["MPC_THR_XY_MARG"])
        yw = np.clip(p["MC_YAW_WEIGHT"], 1e-4, 1.0)
        self.att_gains = AttGains(
            p=col((p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"] / yw), axis=1), yaw_weight=yw,
            rate_max=np.radians(col((p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"],
                                     p["MC_YAWRATE_MAX"]), axis=1)))
        k = col((p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"]), axis=1)
        self.rate_gains = RateGains(
            p=k * col((p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]), axis=1),
            i=k * col((p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]), axis=1),
            d=k * col((p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]), axis=1),
            int_lim=col((p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]), axis=1))

    # ---------------------------------------------------------------- each fleet tick
    def control(self, sp: PosSetpoint, yaw_sp: Array, yawspeed_sp: Array, est_pos: Array,
                est_vel: Array, mode: Array, dt: float) -> None:
        """The position controller of every FLYING vehicle → attitude and thrust setpoints."""
        self.mode = mode
        flying = mode == FLYING
        self._fly = flying[:, None].astype(float)
        self._omega_max = self.af.omega_max_rad_s * (mode != DISARMED)[:, None]
        self._air(dt)
        self.vel_int[~flying] = 0.0
        self._hover_estimate(flying, dt)
        b = self.bodies
        thr = cascade.position_control(est_pos, est_vel, b.acc, sp, self.vel_int, self.hover,
                                       self.pos_gains, dt)
        yaw_now = np.arctan2(2 * (b.q[:, 0] * b.q[:, 3] + b.q[:, 1] * b.q[:, 2]),
                             1 - 2 * (b.q[:, 2] ** 2 + b.q[:, 3] ** 2))
        yaw = np.where(np.isnan(yaw_sp), yaw_now, yaw_sp)
        q_sp, thrust = cascade.thrust_to_attitude(thr, yaw)
        self.q_sp = np.where(flying[:, None], q_sp, b.q)
        self.thrust_sp = np.where(flying, thrust, 0.0)
        self.yawspeed_sp = np.where(flying, np.nan_to_num(yawspeed_sp), 0.0)

    def _air(self, dt: float) -> None:
        """The air at every vehicle until the next control step: wind, gusts, wakes."""
        b = self.bodies
        wind = self.wind.step(b.pos, dt)
        if self.dist.downwash:
            thrust = self.model.thrusts(b, self.thrust_scale).sum(axis=1)
            wind = wind + wake_velocity(b.pos, thrust, ~b.on_ground, self.af.disc_area_m2)
        self.wind_now = wind

    def _hover_estimate(self, flying: Array, dt: float) -> None:
        true = self.af.hover_thrust / self.thrust_scale * (1.0 + self.hte_error)
        k = 1.0 - math.exp(-dt / HTE_TAU_S)
        adapt = flying & self.use_hte & ~self.bodies.on_ground
        self.hover = np.where(adapt, self.hover + (true - self.hover) * k, self.hover)

    def physics(self, dt: float, substeps: int, battery_frac: Array) -> None:
        """Advance every vehicle by ``dt`` in ``substeps`` equal steps (in the air of the last
        :meth:`control`)."""
        b = self.bodies
        if self.dist.battery_sag:
            self.thrust_scale = (0.8333 + 0.1667 * np.clip(battery_frac, 0.0, 1.0)) ** 2
        wind = self.wind_now
        h = dt / substeps
        for _ in range(substeps):
            self.model.step(b, self.motor_commands(h), wind, self.thrust_scale, None, h)

    def motor_commands(self, dt: float) -> Array:
        """Attitude control, rate control and allocation on the bodies' current state → rotor
        speed commands (N, 4), rad/s; the rate integral advances by ``dt``."""
        b = self.bodies
        fly = self._fly
        rate_sp = attitude_control(b.q, self.q_sp, self.yawspeed_sp, self.att_gains)
        torque = self.rate.update(b.rates, rate_sp, b.ang_acc, self.rate_gains, dt,
                                  fly * ~b.on_ground[:, None])
        torque = np.minimum(np.maximum(torque * fly, -1.0), 1.0)
        u = mixer.mix(torque, self.thrust_sp, self.coeffs)
        out: Array = self._omega_max * np.sqrt(u)
        return out

PARAM_NAMES = (
    "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC",
    "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC", "MPC_THR_HOVER", "MPC_USE_HTE",
    "MPC_THR_MIN", "MPC_THR_MAX", "MPC_THR_XY_MARG", "MPC_TILTMAX_AIR", "MC_ROLL_P",
    "MC_PITCH_P", "MC_YAW_P", "MC_YAW_WEIGHT", "MC_ROLLRATE_P", "MC_ROLLRATE_I",
    "MC_ROLLRATE_D", "MC_ROLLRATE_K", "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D",
    "MC_PITCHRATE_K", "MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K",
    "MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX",
    "MC_YAWRATE_MAX",
)
