"""The SITL's multirotor against rotorpy (UPenn's multirotor simulator, PyPI ``rotorpy``).

Same airframe, same initial state, same motor commands: rotorpy integrates its own rigid body
and motors (scipy's RK45) and ours ours (semi-implicit Euler at 250 Hz). Frames: rotorpy's world
is z up and its body FLU; ours NED and FRD — the same rotation by π about x maps one onto the
other (x, y, z) → (x, −y, −z), quaternions (w, x, y, z) → (w, x, −y, −z). SIH's linear drag and
angular damper are not in rotorpy, so both run with them off and with rotorpy's quadratic drag
(the px4_sihsim_quadx preset's c_D = 0.01) instead. Tolerances (docs/airframe.md):

* hover on the hover rotor speed, 1 s: both within 1 mm of the start; 1 % faster rotors: both
  climb (> 8 cm) and agree within 1 mm;
* an open-loop roll step (rotor-speed difference of ±20 rad/s for 0.4 s, about 16°): roll angle
  within 0.5 % of rotorpy's (or 0.05°), position within 2 mm;
* closed loop through PX4's cascade (ours drives both: a velocity step to 2 m/s North, the tilt
  manoeuvre, peaking at about 20°): position within 5 mm, roll/pitch within 0.1° after 2 s.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swarm_sitl.airframe.cascade import PosSetpoint
from swarm_sitl.airframe.engine import FLYING, Disturbances, Engine
from swarm_sitl.airframe.presets import PRESETS, Airframe
from swarm_sitl.airframe.rigid_body import euler_of
from swarm_sitl.params import CASCADE_DEFAULTS

rotorpy_mr = pytest.importorskip(
    "rotorpy.vehicles.multirotor",
    reason="rotorpy is not installed (pip install -e '.[airframe]'; make and .ci/run do)")

DT = 1.0 / 250.0
AF = dataclasses.replace(PRESETS["sih_quadx"], drag_linear_n_s_m=0.0, angular_damping_nm_s=0.0,
                         drag_quadratic=(0.01, 0.01, 0.01))
FLIP = np.array([1.0, -1.0, -1.0])


def rotorpy_params(af: Airframe) -> dict:
    ix, iy, iz = af.inertia_kg_m2
    return {
        "mass": af.mass_kg, "Ixx": ix, "Iyy": iy, "Izz": iz, "Ixy": 0.0, "Ixz": 0.0, "Iyz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {f"r{i + 1}": np.array([x, -y, 0.0]) for i, (x, y) in
                      enumerate(af.rotor_xy_m)},
        "rotor_directions": -np.array(af.yaw_sign), "rI": np.zeros(3),
        "c_Dx": af.drag_quadratic[0], "c_Dy": af.drag_quadratic[1], "c_Dz": af.drag_quadratic[2],
        "k_eta": af.k_thrust, "k_m": af.k_torque, "k_d": 0.0, "k_z": 0.0, "k_h": 0.0,
        "k_flap": 0.0, "tau_m": af.motor_tau_s, "rotor_speed_min": 0.0,
        "rotor_speed_max": af.omega_max_rad_s, "motor_noise_std": 0.0,
    }


def ours(pos: list[float], omega: float) -> Engine:
    e = Engine(AF, np.array([pos]), np.zeros(1), Disturbances(hover_thrust_error=0.0,
                                                               battery_sag=False), seed=0)
    p = {k: v[0] for k, v in CASCADE_DEFAULTS.items()}
    p["MPC_USE_HTE"], p["MPC_THR_HOVER"] = 0.0, AF.hover_thrust
    e.set_params(0, p.__getitem__)
    e.bodies.omega[:] = omega
    e.bodies.on_ground[:] = False
    return e


def theirs(pos: list[float], omega: float):
    rp = rotorpy_mr.Multirotor(rotorpy_params(AF), control_abstraction="cmd_motor_speeds",
                               aero=True, enable_ground=False)
    state = {"x": np.array(pos) * FLIP, "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, omega)}
    return rp, state


def to_ned(state: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """rotorpy state → our pos, vel, q (w, x, y, z), rates."""
    x, y, z, w = state["q"]
    return (state["x"] * FLIP, state["v"] * FLIP, np.array([w, x, -y, -z]), state["w"] * FLIP)


HOVER = math.sqrt(AF.mass_kg * 9.81 / (4 * AF.k_thrust))


def open_loop(cmd: np.ndarray, seconds: float) -> tuple[Engine, dict]:
    e = ours([0.0, 0.0, -10.0], HOVER)
    rp, st = theirs([0.0, 0.0, -10.0], HOVER)
    for _ in range(round(seconds / DT)):
        e.model.step(e.bodies, cmd[None, :], np.zeros((1, 3)), np.ones(1), np.zeros((1, 3)), DT)
        st = rp.step(st, {"cmd_motor_speeds": cmd}, DT)
    return e, st


def test_our_preset_is_rotorpys_px4_sih_quadx() -> None:
    from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params as qp

    af = PRESETS["sih_quadx"]
    assert (af.mass_kg, *af.inertia_kg_m2) == (qp["mass"], qp["Ixx"], qp["Iyy"], qp["Izz"])
    assert (af.k_thrust, af.k_torque, af.motor_tau_s) == pytest.approx(
        (qp["k_eta"], qp["k_m"], qp["tau_m"]))
    assert list(-np.array(af.yaw_sign)) == list(qp["rotor_directions"])


def test_hover_stays_put_and_one_per_cent_more_climbs_alike_in_both() -> None:
    e, st = open_loop(np.full(4, HOVER), 1.0)
    pos, *_ = to_ned(st)
    assert np.abs(e.bodies.pos[0] - [0.0, 0.0, -10.0]).max() < 1e-3
    assert np.abs(pos - [0.0, 0.0, -10.0]).max() < 1e-3
    e, st = open_loop(np.full(4, 1.01 * HOVER), 1.0)
    pos, *_ = to_ned(st)
    assert pos[2] < -10.08  # 2 % more thrust: about 0.2 m/s² up
    assert np.abs(e.bodies.pos[0] - pos).max() < 1e-3


def test_an_open_loop_roll_step_rolls_both_alike() -> None:
    cmd = np.full(4, HOVER)
    left = [i for i, (_, y) in enumerate(AF.rotor_xy_m) if y < 0]
    cmd[left] += 20.0
    cmd[[i for i in range(4) if i not in left]] -= 20.0
    e, st = open_loop(cmd, 0.4)
    pos, _, q, _ = to_ned(st)
    roll_ours = euler_of(e.bodies.q)[0, 0]
    roll_theirs = euler_of(q[None, :])[0, 0]
    assert roll_theirs > math.radians(5)  # more thrust on the left rolls right
    assert abs(roll_ours - roll_theirs) < max(0.005 * roll_theirs, math.radians(0.05))
    assert np.abs(e.bodies.pos[0] - pos).max() < 2e-3


def test_a_velocity_step_through_px4s_cascade_flies_both_alike() -> None:
    e = ours([0.0, 0.0, -10.0], HOVER)  # our body, our controller
    c = ours([0.0, 0.0, -10.0], HOVER)  # our controller on rotorpy's body
    rp, st = theirs([0.0, 0.0, -10.0], HOVER)
    nan = np.full((1, 3), np.nan)
    sp = PosSetpoint(nan, np.array([[2.0, 0.0, 0.0]]), nan, np.full(1, 12.0), np.full(1, 3.0),
                     np.full(1, 1.5))
    zero3, one = np.zeros((1, 3)), np.ones(1)
    prev_rates, prev_vel = np.zeros(3), np.zeros(3)
    tilt = 0.0
    for k in range(round(2.0 / DT)):
        pos, vel, q, rates = to_ned(st)
        b = c.bodies
        b.pos[0], b.vel[0], b.q[0], b.rates[0] = pos, vel, q, rates
        b.ang_acc[0], prev_rates = (rates - prev_rates) / DT, rates
        b.acc[0], prev_vel = (vel - prev_vel) / DT, vel  # the D terms' inputs
        if k % 5 == 0:  # the position controller at 50 Hz, as in the fleet
            for eng in (e, c):
                eng.control(sp, np.zeros(1), np.zeros(1), eng.bodies.pos.copy(),
                            eng.bodies.vel.copy(), np.full(1, FLYING), 5 * DT)
        st = rp.step(st, {"cmd_motor_speeds": c.motor_commands(DT)[0]}, DT)
        e.model.step(e.bodies, e.motor_commands(DT), zero3, one, zero3, DT)
        tilt = max(tilt, abs(euler_of(e.bodies.q)[0, 1]))
    pos, _, q, _ = to_ned(st)
    assert tilt > math.radians(10)  # it did tilt to accelerate
    assert np.abs(e.bodies.pos[0] - pos).max() < 5e-3
    assert np.abs(euler_of(e.bodies.q)[0, :2] - euler_of(q[None, :])[0, :2]).max() < \
        math.radians(0.1)
