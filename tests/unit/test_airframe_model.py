"""The multirotor model's parts: quaternions, mixer, PX4's cascade, the engine's closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_sitl.airframe import cascade, mixer
from swarm_sitl.airframe import rigid_body as rb
from swarm_sitl.airframe.attitude_rate import AttGains, attitude_control
from swarm_sitl.airframe.cascade import PosSetpoint
from swarm_sitl.airframe.engine import FLYING, Disturbances, Engine, substeps_for
from swarm_sitl.airframe.presets import PRESETS
from swarm_sitl.params import CASCADE_DEFAULTS

AF = PRESETS["sih_quadx"]
NAN3 = np.full((1, 3), np.nan)


def params(**over: float) -> dict[str, float]:
    p = {k: v[0] for k, v in CASCADE_DEFAULTS.items()}
    p["MPC_USE_HTE"] = 1.0
    p.update(over)
    return p


def engine(n: int = 1, dist: Disturbances | None = None, **over: float) -> Engine:
    e = Engine(AF, np.zeros((n, 3)), np.zeros(n), dist or Disturbances(hover_thrust_error=0.0),
               seed=1)
    p = params(**over)
    for i in range(n):
        e.set_params(i, p.__getitem__)
    return e


def fly(e: Engine, seconds: float, pos=None, vel=None, acc=None, hz: float = 250.0) -> list:
    """Fly a setpoint (NaN = unused) with the position controller at 50 Hz, as the fleet does."""
    n, dt = e.n, 1.0 / hz
    sp = PosSetpoint(np.array(pos if pos is not None else NAN3, dtype=float).reshape(n, 3),
                     np.array(vel if vel is not None else NAN3, dtype=float).reshape(n, 3),
                     np.array(acc if acc is not None else NAN3, dtype=float).reshape(n, 3),
                     np.full(n, 12.0), np.full(n, 3.0), np.full(n, 1.5))
    b, out = e.bodies, []
    for k in range(int(seconds * hz)):
        if k % 5 == 0:
            e.control(sp, np.full(n, np.nan), np.zeros(n), b.pos.copy(), b.vel.copy(),
                      np.full(n, FLYING), 5 * dt)
        e.physics(dt, substeps_for(hz), np.ones(n))
        out.append((b.pos.copy(), rb.euler_of(b.q)))
    return out


def test_quaternion_helpers_agree_with_each_other() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    v = rng.normal(size=(50, 3))
    assert np.allclose(rb.rotate_inv(q, rb.rotate(q, v)), v)
    assert np.allclose(rb.dcm(q)[:, :, 2], rb.dcm_z(q))
    back = cascade.dcm_to_quat(rb.dcm(q))
    assert np.allclose(np.where(back[:, :1] < 0, -back, back), q)
    assert np.allclose(rb.cross(v, q[:, 1:]), np.cross(v, q[:, 1:]))


def test_mixer_splits_hover_evenly_rolls_right_with_the_left_rotors_and_saturates() -> None:
    coeffs = mixer.allocation(AF)
    u = mixer.mix(np.zeros((1, 3)), np.array([0.5]), coeffs)
    assert np.allclose(u, 0.5)
    u = mixer.mix(np.array([[0.2, 0.0, 0.0]]), np.array([0.5]), coeffs)[0]
    left = [i for i, (_, y) in enumerate(AF.rotor_xy_m) if y < 0]
    assert all(u[i] > 0.5 for i in left) and all(u[i] < 0.5 for i in range(4) if i not in left)
    u = mixer.mix(np.array([[5.0, -5.0, 3.0]]), np.array([0.95]), coeffs)
    assert (u >= 0).all() and (u <= 1).all()


def test_the_tilt_limit_bounds_the_thrust_vector() -> None:
    g = engine(1, MPC_TILTMAX_AIR=30.0).pos_gains
    thr = cascade.acceleration_control(np.array([[50.0, 0.0, 0.0]]), np.array([0.5]), g)
    tilt = math.degrees(math.acos(-thr[0, 2] / np.linalg.norm(thr[0])))
    assert tilt == pytest.approx(30.0, abs=1e-6)


def test_an_acceleration_only_setpoint_has_no_position_or_velocity_feedback() -> None:
    e = engine(1)
    sp = PosSetpoint(NAN3.copy(), NAN3.copy(), np.zeros((1, 3)), np.full(1, 12.0),
                     np.full(1, 3.0), np.full(1, 1.5))
    far = cascade.position_control(np.array([[9.0, -9.0, -1.0]]), np.array([[3.0, 1.0, 2.0]]),
                                   np.zeros((1, 3)), sp, e.vel_int, e.hover, e.pos_gains, 0.02)
    near = cascade.position_control(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), sp,
                                    e.vel_int, e.hover, e.pos_gains, 0.02)
    assert np.allclose(far, near) and np.allclose(near, [[0.0, 0.0, -0.5]])
    assert not e.vel_int.any()


def test_the_horizontal_anti_windup_runs_only_when_saturated() -> None:
    """As PX4's PositionControl: unsaturated, the produced horizontal acceleration differs from
    the setpoint's by the vertical acceleration alone, which the tracking anti-windup must not
    integrate (it did: in a steady wind, with a hover-thrust estimate off, a drone held 0.3 m
    upwind of its point)."""
    e = engine(1)
    e.vel_int[:] = [[5.0, 0.0, -0.5]]  # holding against 5 m/s² of drag, a vertical integral
    sp = PosSetpoint(np.zeros((1, 3)), np.zeros((1, 3)), NAN3.copy(), np.full(1, 12.0),
                     np.full(1, 3.0), np.full(1, 1.5))
    before = e.vel_int.copy()
    cascade.position_control(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), sp,
                             e.vel_int, e.hover, e.pos_gains, 0.02)
    assert np.allclose(e.vel_int, before)
    e.vel_int[:] = [[40.0, 0.0, 0.0]]  # past the tilt limit: saturated, the anti-windup runs
    cascade.position_control(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), sp,
                             e.vel_int, e.hover, e.pos_gains, 0.02)
    assert e.vel_int[0, 0] < 40.0


def test_a_landed_body_stays_where_it_is_in_the_wind_and_lifts_off_under_thrust() -> None:
    """The ground holds a landed body in place: in a 5 m/s wind it slid 1 cm/s downwind (half
    a step of drag each step), 0.3 m towards the next drone down the wind in 40 s."""
    model = rb.Model(AF)
    b = rb.Bodies.at_rest(np.array([[1.0, 2.0, 0.0]]), np.zeros(1))
    wind = np.array([[-5.0, 0.0, 0.0]])
    for _ in range(250 * 40):
        model.step(b, np.zeros((1, 4)), wind, np.ones(1), None, 1.0 / 250.0)
    assert b.on_ground[0] and np.allclose(b.pos[0], [1.0, 2.0, 0.0])
    hover = math.sqrt(AF.mass_kg * 9.80665 / (4 * AF.k_thrust))
    for _ in range(250):
        model.step(b, np.full((1, 4), 1.2 * hover), wind, np.ones(1), None, 1.0 / 250.0)
    assert not b.on_ground[0] and b.pos[0, 2] < -0.1 and b.pos[0, 0] < 1.0  # up, and blown


def test_attitude_control_turns_towards_the_setpoint_and_respects_rate_limits() -> None:
    g = AttGains(p=np.array([[6.5, 6.5, 7.0]]), yaw_weight=np.array([0.4]),
                 rate_max=np.radians([[220.0, 220.0, 200.0]]))
    q = rb.yaw_quat(np.zeros(1))
    qd = np.array([[math.cos(0.1), math.sin(0.1), 0.0, 0.0]])  # roll right 0.2 rad
    r = attitude_control(q, qd, np.zeros(1), g)[0]
    assert r[0] > 0 and abs(r[1]) < 1e-9 and abs(r[2]) < 1e-9
    qd = np.array([[0.0, 1.0, 0.0, 0.0]])  # upside down: saturated
    assert (np.abs(attitude_control(q, qd, np.zeros(1), g)) <= g.rate_max + 1e-12).all()


def test_a_position_step_is_flown_level_and_settles() -> None:
    e = engine(1)
    fly(e, 5.0, pos=[[0.0, 0.0, -2.0]])
    assert e.bodies.pos[0] == pytest.approx([0.0, 0.0, -2.0], abs=0.05)
    out = fly(e, 8.0, pos=[[2.0, 0.0, -2.0]])
    pitch = [eul[0, 1] for _, eul in out]
    assert min(pitch) < math.radians(-5)  # accelerating north pitches the nose down
    assert e.bodies.pos[0] == pytest.approx([2.0, 0.0, -2.0], abs=0.15)


def test_mpc_tiltmax_air_changes_the_flight() -> None:
    tilts = []
    for limit in (45.0, 15.0):
        e = engine(1, MPC_TILTMAX_AIR=limit)
        fly(e, 3.0, pos=[[0.0, 0.0, -2.0]])
        out = fly(e, 2.0, pos=[[0.0, 0.0, -2.0]], acc=[[20.0, 0.0, 0.0]])
        tilts.append(max(abs(eul[0, 1]) for _, eul in out))
    assert math.degrees(tilts[1]) == pytest.approx(15.0, abs=2.0) and tilts[0] > tilts[1] + 0.2


def test_a_hover_thrust_error_drifts_an_acceleration_only_hover() -> None:
    drift = []
    for hover in (0.45, 0.55):  # the airframe hovers at 0.49; HTE off: PX4 trusts the param
        e = engine(1, MPC_USE_HTE=0.0, MPC_THR_HOVER=hover)
        fly(e, 4.0, pos=[[0.0, 0.0, -3.0]])
        z0 = e.bodies.pos[0, 2]
        fly(e, 1.5, acc=[[0.0, 0.0, 0.0]])
        drift.append(e.bodies.pos[0, 2] - z0)
    assert drift[0] > 0.05 and drift[1] < -0.05  # too little thrust sinks (NED), too much climbs


def test_battery_sag_and_wind_push_the_airframe_and_are_seeded() -> None:
    calm = engine(1)
    fly(calm, 3.0, pos=[[0.0, 0.0, -2.0]])
    windy = [engine(1, Disturbances(wind_m_s=5.0, wind_from_deg=0.0, hover_thrust_error=0.0))
             for _ in range(2)]
    for e in windy:
        fly(e, 3.0, pos=[[0.0, 0.0, -2.0]])
    assert windy[0].bodies.pos[0, 0] < calm.bodies.pos[0, 0] - 0.1  # blown south
    assert np.array_equal(windy[0].bodies.pos, windy[1].bodies.pos)
    e = engine(1, Disturbances(hover_thrust_error=0.0))
    e.physics(0.01, 1, np.array([0.0]))
    assert e.thrust_scale[0] == pytest.approx((14.0 / 16.8) ** 2, rel=1e-3)
