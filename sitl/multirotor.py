"""The fleet's multirotor path (``--model multirotor``): the vehicles' demands → the engine.

Each fleet tick :meth:`Multirotors.tick` runs every vehicle's mode logic and estimate
(:meth:`~sitl.vehicle.Vehicle.demand_tick`), gathers their demands into arrays, runs the
position controller at :data:`CONTROL_HZ` on the estimates, steps the engine
(``sitl.airframe.engine``: attitude, rates, mixer, rigid body, at ≥ 250 Hz) and writes the
truth back into each vehicle's body (position, velocity, acceleration, attitude, rates), which
telemetry, the truth log and the separation bookkeeping read as they read the point model's.
Setpoints and estimates are in each vehicle's reported local frame; the body is in the shared
frame, and the position controller only ever sees differences of local positions.
"""

from __future__ import annotations

import math

import numpy as np

from .airframe.cascade import PosSetpoint
from .airframe.engine import DISARMED, FLYING, IDLE, Disturbances, Engine, substeps_for
from .airframe.presets import PRESETS
from .fleet_config import FleetConfig
from .modes import State
from .navigator import Demand
from .vehicle import Vehicle

#: PX4 runs its position controller on every local-position update (~50–100 Hz); 50 Hz here
CONTROL_HZ = 50.0
NAN3 = (math.nan, math.nan, math.nan)


def disturbances(cfg: FleetConfig) -> Disturbances:
    a = cfg.airframe
    return Disturbances(wind_m_s=cfg.wind_m_s, wind_from_deg=a.wind_from_deg,
                        gust_m_s=a.gust_m_s, downwash=a.downwash,
                        hover_thrust_error=a.hover_thrust_error, battery_sag=a.battery_sag)


class Multirotors:
    """The engine of a fleet's vehicles (vehicle i ↔ engine row i)."""

    def __init__(self, vehicles: list[Vehicle], cfg: FleetConfig) -> None:
        self.vehicles = vehicles
        pos = np.array([v.body.pos for v in vehicles], dtype=float)
        yaw = np.array([v.body.yaw_rad for v in vehicles])
        self.engine = Engine(PRESETS[cfg.airframe.preset], pos, yaw, disturbances(cfg),
                             cfg.seed)
        self.substeps = substeps_for(cfg.physics_hz)
        self.control_every = max(1, round(cfg.physics_hz / CONTROL_HZ))
        self._versions = [-1] * len(vehicles)
        self._tick = 0
        self._battery = np.ones(len(vehicles))
        self._write_back()

    def tick(self, t: float, dt: float) -> None:
        """One fleet tick of every vehicle: logic, control, physics, truth back."""
        vs = self.vehicles
        control = self._tick % self.control_every == 0
        self._tick += 1
        if not control:  # mode logic and estimates every tick, the demands at CONTROL_HZ
            for v in vs:
                v.pre_tick(t)
        else:
            demands = [v.demand_tick(t) for v in vs]
            for i, v in enumerate(vs):
                if v.params_version != self._versions[i]:
                    self._versions[i] = v.params_version
                    self.engine.set_params(i, v.param)
            self._control(demands, dt * self.control_every)
            self._battery = np.array([v.battery_pct for v in vs]) / 100.0
        self.engine.physics(dt, self.substeps, self._battery)
        self._write_back()
        for v in vs:
            v.post_tick(dt)

    def _control(self, demands: list[Demand], dt: float) -> None:
        mode = np.array([DISARMED if v.state is State.DISARMED else IDLE if d.idle else FLYING
                         for v, d in zip(self.vehicles, demands, strict=True)])
        sp = PosSetpoint(
            pos=np.array([d.pos or NAN3 for d in demands], dtype=float),
            vel=np.array([d.vel or NAN3 for d in demands], dtype=float),
            acc=np.array([d.acc or NAN3 for d in demands], dtype=float),
            vel_max_xy=np.array([d.limits.vel_hor_max_m_s for d in demands]),
            vel_max_up=np.array([d.limits.vel_up_max_m_s for d in demands]),
            vel_max_down=np.array([d.limits.vel_down_max_m_s for d in demands]))
        yaw = np.array([math.nan if d.yaw is None else d.yaw for d in demands])
        yaw_rate = np.array([0.0 if d.yaw_rate is None else d.yaw_rate for d in demands])
        est_pos = np.array([v.est_pos for v in self.vehicles])
        est_vel = np.array([v.est_vel for v in self.vehicles])
        self.engine.control(sp, yaw, yaw_rate, est_pos, est_vel, mode, dt)

    def _write_back(self) -> None:
        b = self.engine.bodies
        pos, vel, acc = b.pos.tolist(), b.vel.tolist(), b.acc.tolist()
        q, rates = b.q.tolist(), b.rates.tolist()
        ground = b.on_ground.tolist()
        for i, v in enumerate(self.vehicles):
            body = v.body
            body.pos, body.vel, body.acc = pos[i], vel[i], acc[i]
            w, x, y, z = q[i]
            body.att = (w, x, y, z)
            body.rates = (rates[i][0], rates[i][1], rates[i][2])
            body.yaw_rad = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            body.on_ground = ground[i]
