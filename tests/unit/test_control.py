import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from companion.law.control import (
    SAT_ACCEL,
    SAT_APPROACH,
    SAT_KNEE,
    SAT_SPEED,
    Controller,
    Gains,
    Limits,
    consensus_rate,
    separation_push,
    soft_limit,
    validate_gains,
)
from companion.law.curves import CURVE_NAMES, make_curve
from companion.law.frame import CurveFrame
from companion.law.ops import ARRAY, SCALAR

angles = st.floats(-10, 10, allow_nan=False)


def make(name="dumbbell", **kw):
    return Controller(make_curve(name, 1.5), CurveFrame((1.0, 2.0, -5.0), 30.0), Gains(**kw),
                      Limits())


def test_stable_sign_pushes_towards_the_larger_gap():
    g = Gains()
    # ahead 1.0, behind 0.5 → speed up
    assert consensus_rate(0.0, 1.0, -0.5, g, SCALAR) == pytest.approx(0.2 + (2 / 3) * 0.5)
    printed = Gains(consensus_sign=-1)
    assert consensus_rate(0.0, 1.0, -0.5, printed, SCALAR) < 0.2


@given(angles, angles)
def test_alone_and_pair(phi, other):
    g = Gains()
    assert consensus_rate(phi, math.nan, math.nan, g, SCALAR) == pytest.approx(0.2)
    # N = 2: both neighbours are the other agent; the correction pushes the gap towards π
    rate = consensus_rate(phi, other, other, g, SCALAR)
    ahead = (other - phi) % (2 * math.pi)
    assume(1e-6 < ahead < 2 * math.pi - 1e-6)  # coincident phases are a measure-zero tie
    assert rate - 0.2 == pytest.approx((2 / 3) * (2 * ahead - 2 * math.pi), abs=1e-9)


def test_gain_validation_messages():
    with pytest.raises(ValueError, match="k_x must be > 0"):
        validate_gains(0.0, 5.0, 2.0)
    with pytest.raises(ValueError, match=r"k_v² > 4·k_x"):
        validate_gains(4.0, 4.0, 2.0)  # critically damped is not allowed either
    with pytest.raises(ValueError, match="k_phi"):
        validate_gains(4.0, 5.0, -1.0)
    validate_gains(4.0, 4.01, 0.0)


@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, 100), st.floats(0.1, 10))
def test_soft_limit_is_identity_below_knee_and_never_exceeds(x, y, z, limit):
    sx, sy, sz, active = soft_limit(x, y, z, limit, SCALAR)
    n = math.sqrt(x * x + y * y + z * z)
    m = math.sqrt(sx * sx + sy * sy + sz * sz)
    assert m <= limit + 1e-12
    if n <= SAT_KNEE * limit:
        assert (sx, sy, sz) == pytest.approx((x, y, z)) and not active
    else:
        assert active and m <= n
        if n > 0:  # direction kept
            assert sx * x + sy * y + sz * z >= 0


@pytest.mark.parametrize("name", CURVE_NAMES)
@pytest.mark.parametrize("ff", ["exact", "paper"])
def test_scalar_and_array_paths_agree(name, ff):
    ctl = make(name, feedforward=ff)
    rng = np.random.default_rng(3)
    n = 64
    pos = tuple(rng.normal(size=n) + off for off in (1.0, 2.0, -5.0))
    vel = tuple(rng.normal(size=n) for _ in range(3))
    lead, lag = rng.uniform(-4, 4, n), rng.uniform(-4, 4, n)
    lead[0] = lag[0] = math.nan
    batch = ctl.step(pos, vel, lead, lag, ARRAY)
    for i in range(n):
        one = ctl.step(tuple(float(p[i]) for p in pos), tuple(float(v[i]) for v in vel),
                       float(lead[i]), float(lag[i]), SCALAR)
        assert one.phase_rad == pytest.approx(batch.phase_rad[i], abs=1e-12)
        assert one.acc_cmd_ned_m_s2 == pytest.approx([a[i] for a in batch.acc_cmd_ned_m_s2])
        assert one.vel_cmd_ned_m_s == pytest.approx([a[i] for a in batch.vel_cmd_ned_m_s])
        assert one.saturation == batch.saturation[i]


def test_on_reference_the_command_is_the_feedforward():
    ctl = make("dumbbell")
    phi = 0.7
    p, d1, d2 = ctl.curve.derivatives(np.array([phi]))
    rate = 0.2  # evenly spaced neighbours: no correction
    lead, lag = phi + 1.0, phi - 1.0
    vel_curve = d1[0] * rate
    pos = ctl.frame.to_ned(*p[0])
    vel = ctl.frame.rotate_to_ned(*vel_curve)
    out = ctl.step(pos, vel, lead, lag, SCALAR)
    assert out.phase_rad == pytest.approx(phi)
    assert out.pos_ref_ned_m == pytest.approx(pos)
    assert out.vel_ref_ned_m_s == pytest.approx(vel)
    assert out.acc_cmd_ned_m_s2 == pytest.approx(ctl.frame.rotate_to_ned(*(d2[0] * rate**2)))
    assert out.saturation == 0


def test_paper_velocity_is_omega_cross_x():
    ctl = Controller(make_curve("circle", 1.5), CurveFrame((0.0, 0.0, -5.0)),
                     Gains(feedforward="paper"), Limits())
    # on the circle, (ρ[0,0,φ̇]ρ⁻¹) × x is the tangent velocity r·φ̇
    out = ctl.step(ctl.frame.to_ned(1.5, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0, -2.0, SCALAR)
    assert ctl.frame.rotate_to_curve(*out.vel_ref_ned_m_s) == pytest.approx((0.0, 0.3, 0.0))
    assert out.acc_ref_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))


def test_saturation_flags_far_from_the_curve():
    ctl = make("dumbbell")
    out = ctl.step((30.0, 30.0, -5.0), (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR)
    assert out.saturation & SAT_SPEED
    assert out.saturation & SAT_ACCEL
    assert math.hypot(*out.acc_cmd_ned_m_s2) <= ctl.limits.accel_max_m_s2 * (1 + 1e-12)
    assert math.hypot(*out.vel_cmd_ned_m_s) <= ctl.limits.speed_max_m_s * (1 + 1e-12)


def test_the_law_closes_on_a_drone_no_faster_than_the_guards_cap():
    """A reference beyond a drone near this one: the law's command keeps its sideways part,
    closes at the cap at most (0 inside the guard: only the push, away, remains along that
    line), and a drone it is not closing on takes nothing off."""
    ctl = make()
    me = (3.0, 2.0, -5.0)
    ref = ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR).pos_ref_ned_m
    d = math.dist(me, ref)
    u = tuple((r - m) / d for r, m in zip(ref, me, strict=True))  # the intruder: on the way
    free = ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR).vel_cmd_ned_m_s
    held = ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR, approach_ned=[(u, 0.0)])
    along = sum(v * k for v, k in zip(held.vel_cmd_ned_m_s, u, strict=True))
    assert sum(v * k for v, k in zip(free, u, strict=True)) > 0.3  # it would have closed
    assert along == pytest.approx(0.0, abs=1e-9)
    slow = ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR, approach_ned=[(u, 0.2)])
    assert sum(v * k for v, k in zip(slow.vel_cmd_ned_m_s, u, strict=True)) == pytest.approx(0.2)
    assert held.saturation & SAT_APPROACH and slow.saturation & SAT_APPROACH
    assert not ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR,
                        approach_ned=[(u, 5.0)]).saturation & SAT_APPROACH  # not binding
    push = tuple(-0.5 * k for k in u)
    pushed = ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR, push,
                      approach_ned=[(u, 0.0)])
    assert sum(v * k for v, k in zip(pushed.vel_cmd_ned_m_s, u, strict=True)) == pytest.approx(-0.5)
    side = (u[1], -u[0], 0.0)  # a drone off to the side takes nothing off the way there
    n = math.hypot(*side)
    sign = -1.0 if free[0] * side[0] + free[1] * side[1] > 0.0 else 1.0  # the side it leaves
    side = (sign * side[0] / n, sign * side[1] / n, 0.0)
    assert ctl.step(me, (0.0, 0.0, 0.0), math.nan, math.nan, SCALAR,
                    approach_ned=[(side, 0.0)]).vel_cmd_ned_m_s == pytest.approx(free)


def test_separation_push():
    me = (0.0, 0.0, -5.0)
    push, nearest = separation_push(me, [(0.5, 0.0, -5.0), (5.0, 5.0, -5.0)], 1.0, 2.0, True)
    assert nearest == pytest.approx(0.5)
    assert push == pytest.approx((-1.0, 0.0, 0.0))  # 2·(1 − 0.5/1) away from the intruder
    assert separation_push(me, [(2.0, 0.0, -5.0)], 1.0, 2.0, True)[0] == (0.0, 0.0, 0.0)
    up, _ = separation_push(me, [me], 1.0, 2.0, tie_up=True)
    down, _ = separation_push(me, [me], 1.0, 2.0, tie_up=False)
    assert up[2] < 0 < down[2]
    nan = (math.nan, math.nan, math.nan)
    assert separation_push(me, [nan], 1.0, 2.0, True) == ((0.0, 0.0, 0.0), math.inf)
