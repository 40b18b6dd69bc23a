"""Pure dynamics: ground, limits, controller, determinism by seed."""

from __future__ import annotations

import math
import random

from hypothesis import given
from hypothesis import strategies as st

from swarm_sitl import physics, proximity
from swarm_sitl.physics import Body, Limits

LIM = Limits()
finite = st.floats(-50, 50, allow_nan=False)


@given(finite, finite, finite)
def test_acc_and_speed_limits_hold(an: float, ae: float, ad: float) -> None:
    b = Body(pos=[0.0, 0.0, -10.0], on_ground=False)
    for _ in range(400):
        physics.step(b, (an, ae, ad), 0.005, LIM, armed=True)
        assert math.hypot(b.acc[0], b.acc[1]) <= LIM.acc_hor_max_m_s2 + 1e-9
        assert -LIM.acc_up_max_m_s2 - 1e-9 <= b.acc[2] <= LIM.acc_down_max_m_s2 + 1e-9
        assert math.hypot(b.vel[0], b.vel[1]) <= LIM.vel_hor_max_m_s + 1e-9
        assert -LIM.vel_up_max_m_s - 1e-9 <= b.vel[2] <= LIM.vel_down_max_m_s + 1e-9
        assert b.pos[2] <= 0.0  # never below ground


def test_ground_stops_a_descent_and_a_disarmed_vehicle_falls() -> None:
    b = Body(pos=[0.0, 0.0, -1.0], on_ground=False)
    for _ in range(1000):
        physics.step(b, (0.0, 0.0, 0.0), 0.005, LIM, armed=False)
    assert b.pos[2] == 0.0 and b.on_ground and b.landed and b.vel == [0.0, 0.0, 0.0]


def test_hover_with_zero_acceleration_keeps_altitude() -> None:
    b = Body(pos=[1.0, 2.0, -3.0], on_ground=False)
    for _ in range(200):
        physics.step(b, (0.0, 0.0, 0.0), 0.005, LIM, armed=True)
    assert b.pos == [1.0, 2.0, -3.0]


def test_double_integrator_exact() -> None:
    b = Body(pos=[0.0, 0.0, -5.0], on_ground=False)
    for _ in range(200):  # 1 s at 1 m/s^2 north
        physics.step(b, (1.0, 0.0, 0.0), 0.005, LIM, armed=True)
    assert math.isclose(b.vel[0], 1.0, abs_tol=1e-9)
    assert math.isclose(b.pos[0], 0.5, abs_tol=0.01)


def test_position_controller_converges() -> None:
    b = Body(pos=[0.0, 0.0, -2.0], on_ground=False)
    for _ in range(2000):
        a = physics.control(tuple(b.pos), tuple(b.vel), (3.0, -2.0, -4.0), None, None, LIM)
        physics.step(b, a, 0.005, LIM, armed=True)
    assert math.dist(b.pos, (3.0, -2.0, -4.0)) < 0.05


def test_lag_slows_the_response() -> None:
    fast, slow = Body(pos=[0, 0, -5.0], on_ground=False), Body(pos=[0, 0, -5.0], on_ground=False)
    for _ in range(20):
        physics.step(fast, (2.0, 0.0, 0.0), 0.005, LIM, armed=True)
        physics.step(slow, (2.0, 0.0, 0.0), 0.005, LIM, armed=True, lag_s=0.2)
    assert slow.vel[0] < fast.vel[0]


def run_gusty(seed: int) -> list[float]:
    rng = random.Random(seed)
    g = physics.Gust(sigma_m_s2=1.0)
    b = Body(pos=[0.0, 0.0, -5.0], on_ground=False)
    for _ in range(500):
        physics.step(b, (0.0, 0.0, 0.0), 0.005, LIM, True, 0.0, g.step(rng, 0.005))
    return b.pos


def test_wind_is_deterministic_by_seed() -> None:
    assert run_gusty(7) == run_gusty(7)
    assert run_gusty(7) != run_gusty(8)


def test_downwash_only_below_and_within_radius() -> None:
    me = (0.0, 0.0, -2.0)
    assert physics.downwash(me, [(0.1, 0.0, -3.0)], 0.6, 3.0) > 0.0
    assert physics.downwash(me, [(1.0, 0.0, -3.0)], 0.6, 3.0) == 0.0  # too far sideways
    assert physics.downwash(me, [(0.0, 0.0, -1.0)], 0.6, 3.0) == 0.0  # the other is below


def test_attitude_tilts_towards_acceleration() -> None:
    roll, pitch, _ = physics.attitude_from_acc((2.0, 0.0, 0.0), 0.0)
    assert pitch < 0 and abs(roll) < 1e-9  # nose down to accelerate forward (north)
    roll, pitch, _ = physics.attitude_from_acc((0.0, 2.0, 0.0), 0.0)
    assert roll > 0
    w, x, y, z = physics.euler_to_quat(0.1, -0.2, 1.0)
    assert math.isclose(w * w + x * x + y * y + z * z, 1.0)


def test_proximity_records_the_closest_pairs_and_pushes_only_the_one_below() -> None:
    sep = proximity.Separation()
    pos = [(0.0, 0.0, -2.0), (0.1, 0.0, -3.0), (5.0, 0.0, 0.0)]  # 2 above 1; 3 on the ground
    push = proximity.pairs(sep, pos, [True, True, False], 1.5, 2.0, 0.6)
    assert push[0] > 0.0 and push[1] == 0.0 and push[2] == 0.0
    assert sep.pair == (1, 2) and sep.pair_airborne == (1, 2) and sep.t_s == 1.5
    assert math.isclose(sep.min_m, math.hypot(0.1, 1.0))
    assert proximity.pairs(sep, pos, [True, True, False], 2.0, 0.0, 0.6) == [0.0, 0.0, 0.0]
    assert sep.t_s == 1.5  # not closer than before: the record stands


def test_the_safety_figure_counts_a_landed_vehicle_under_a_flying_one() -> None:
    """A drone coming down onto a landed one is a collision: the flying-vs-any figure sees it,
    the both-airborne one cannot."""
    sep = proximity.Separation()
    pos = [(0.0, 0.0, 0.0), (0.07, 0.0, -0.1), (9.0, 0.0, -3.0), (9.0, 3.0, -3.0)]
    proximity.pairs(sep, pos, [False, True, True, True], 4.0, 0.0, 0.6)
    assert sep.pair_flying == (1, 2) and sep.t_flying_s == 4.0
    assert math.isclose(sep.min_flying_m, math.hypot(0.07, 0.1))
    assert sep.pair_airborne == (3, 4) and math.isclose(sep.min_airborne_m, 3.0)
    proximity.pairs(sep, [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (9, 0, -3), (9, 3, -3)],
                    [False, False, True, True], 5.0, 0.0, 0.6)
    assert sep.t_flying_s == 4.0  # two on the ground are not a flying pair
    assert sep.as_dict()["min_separation_flying_m"] == round(math.hypot(0.07, 0.1), 4)
