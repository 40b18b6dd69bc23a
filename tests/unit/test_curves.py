import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.law.curves import CURVE_NAMES, gerono_full_twist, make_curve
from companion.law.frame import CurveFrame
from companion.law.ops import SCALAR
from companion.law.safety import lowest_altitude_m, min_self_separation_m

phases = st.floats(-math.pi + 1e-9, math.pi, allow_nan=False)
names = st.sampled_from(CURVE_NAMES)
radii = st.floats(0.2, 20.0)


@given(names, radii, phases)
def test_closed_form_equals_quaternion_twist(name, r, phi):
    c = make_curve(name, r)
    np.testing.assert_allclose(c.points(np.array([phi]))[0], c.point_by_twist(np.array([phi]))[0],
                               atol=1e-12 * r)


@given(phases)
def test_twisted_dumbbell_is_paper_eq_9(phi):
    r = 1.5
    c, s = math.cos(phi), math.sin(phi)
    paper = [r * c, r * s * c**2, r * s * math.sqrt(1 - c**4)]  # eqs. 6-9
    np.testing.assert_allclose(make_curve("dumbbell", r).point_by_twist(np.array(phi)), paper,
                               atol=1e-12)


@given(names, radii, phases)
def test_phase_of_curve_point_is_its_phase(name, r, phi):
    c = make_curve(name, r)
    x, y, z = c.points(np.array([phi]))[0]
    got = c.phase(float(x), float(y), float(z), SCALAR)
    assert abs(math.remainder(got - phi, 2 * math.pi)) < 1e-9


@pytest.mark.parametrize("name", CURVE_NAMES)
def test_phase_is_continuous_along_the_curve_and_through_the_crossing(name):
    c = make_curve(name, 1.5)
    phi = np.linspace(-math.pi, math.pi, 20001)
    p = c.points(phi)
    got = np.unwrap(c.phase(p[:, 0], p[:, 1], p[:, 2]))
    assert np.max(np.abs(np.diff(got))) < 1e-3
    # the xy projection crosses itself at φ = ±π/2; the phase there is still ±π/2
    for crossing in (math.pi / 2, -math.pi / 2):
        x, y, z = c.points(np.array([crossing]))[0]
        assert abs(c.phase(x, y, z, SCALAR) - crossing) < 1e-12


@pytest.mark.parametrize("name", CURVE_NAMES)
def test_phase_off_the_curve_is_sane(name):
    c = make_curve(name, 1.5)
    rng = np.random.default_rng(1)
    phi = rng.uniform(-3, 3, 500)
    p = c.points(phi) + rng.normal(0, 0.05, (500, 3))
    got = c.phase(p[:, 0], p[:, 1], p[:, 2])
    assert np.all(np.isfinite(got))
    assert np.all((got > -math.pi - 1e-12) & (got <= math.pi + 1e-12))
    err = np.abs(np.angle(np.exp(1j * (got - phi))))
    assert np.median(err) < 0.05


@pytest.mark.parametrize("name", CURVE_NAMES)
def test_analytic_derivatives_match_finite_differences(name):
    c = make_curve(name, 1.5)
    # away from sin φ = 0, where C″ of the x-twisted curves jumps (s·|s| is only C¹)
    phi = np.concatenate([np.linspace(0.05, math.pi - 0.05, 200),
                          np.linspace(-math.pi + 0.05, -0.05, 200)])
    h = 1e-5
    p, d1, d2 = c.derivatives(phi)
    fd1 = (c.points(phi + h) - c.points(phi - h)) / (2 * h)
    fd2 = (c.points(phi + h) - 2 * p + c.points(phi - h)) / h**2
    np.testing.assert_allclose(d1, fd1, atol=1e-7)
    np.testing.assert_allclose(d2, fd2, atol=2e-4)


def test_table_extents_and_self_separation_match_math_md():
    r = 1.5
    for name, z_max, sep in (("dumbbell", r, 2.0), ("gerono", r, 2.0), ("bernoulli", r / 2, 1.4)):
        c = make_curve(name, r)
        pts = c.points(np.linspace(0, 2 * math.pi, 4001))
        assert pts[:, 2].max() == pytest.approx(z_max, rel=1e-3)
        assert min_self_separation_m(c) == pytest.approx(sep, abs=0.05)
        # at the centre crossing the branches are 2r (dumbbell, Gerono) or r (Bernoulli) apart
        top, bottom = c.points(np.array([math.pi / 2, -math.pi / 2]))
        assert np.linalg.norm(top - bottom) == pytest.approx(2 * z_max)


def test_full_twist_gerono_is_not_injective():
    c = gerono_full_twist(1.5)
    a, b = c.points(np.array([math.pi / 2, 3 * math.pi / 2]))
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert min_self_separation_m(c) < 1e-6


def test_unknown_curve_and_bad_radius():
    with pytest.raises(ValueError, match="unknown curve 'spiral'"):
        make_curve("spiral", 1.0)
    with pytest.raises(ValueError, match="radius"):
        make_curve("circle", 0.0)


def test_frame_maps_known_points():
    frame = CurveFrame(centre_ned_m=(10.0, -2.0, -5.0))
    # curve x = East, y = North, z = Up
    assert frame.to_ned(1.0, 0.0, 0.0) == pytest.approx((10.0, -1.0, -5.0))
    assert frame.to_ned(0.0, 1.0, 0.0) == pytest.approx((11.0, -2.0, -5.0))
    assert frame.to_ned(0.0, 0.0, 1.0) == pytest.approx((10.0, -2.0, -6.0))
    yawed = CurveFrame(centre_ned_m=(0.0, 0.0, -5.0), yaw_deg=90.0)
    # yaw 90° turns the curve's x axis from East to South
    assert yawed.to_ned(1.0, 0.0, 0.0) == pytest.approx((-1.0, 0.0, -5.0), abs=1e-12)


@given(st.floats(-180, 180), st.floats(-90, 90), st.floats(-90, 90),
       st.tuples(*[st.floats(-50, 50)] * 3))
def test_frame_round_trip_and_rigidity(yaw, pitch, roll, p):
    frame = CurveFrame((1.0, 2.0, -3.0), yaw, pitch, roll)
    assert frame.to_curve(*frame.to_ned(*p)) == pytest.approx(p, abs=1e-9)
    m = frame.matrix
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_lowest_altitude():
    c = make_curve("dumbbell", 1.5)
    assert lowest_altitude_m(c, CurveFrame((0.0, 0.0, -5.0))) == pytest.approx(3.5, abs=1e-3)


@pytest.mark.parametrize("name", CURVE_NAMES)
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.04), (0.0, 0.0, -0.04), (0.0, 0.03, 0.03)])
def test_phase_stays_monotonic_off_the_curve_through_the_ends(name, offset):
    # a drone a few cm off its track passing φ = 0 and φ = π (where ρ → 0): the phase must
    # keep moving forward (the closed form alone jumps and runs backwards here)
    c = make_curve(name, 1.5)
    for centre in (0.0, math.pi):
        phi = np.linspace(centre - 0.3, centre + 0.3, 3001)
        p = c.points(phi) + np.asarray(offset)
        got = np.unwrap(c.phase(p[:, 0], p[:, 1], p[:, 2]))
        step = np.diff(got)
        assert np.all(step > 0), (name, centre, step.min())
        assert np.max(np.abs(got - phi)) < 0.03


@pytest.mark.parametrize("name", CURVE_NAMES)
def test_phase_trig_gives_cos_and_sin_of_the_phase(name):
    c = make_curve(name, 1.5)
    rng = np.random.default_rng(2)
    p = c.points(rng.uniform(-3, 3, 200)) + rng.normal(0, 0.1, (200, 3))
    phi, cos_phi, sin_phi = c.phase_trig(p[:, 0], p[:, 1], p[:, 2])
    np.testing.assert_allclose(cos_phi, np.cos(phi), atol=1e-12)
    np.testing.assert_allclose(sin_phi, np.sin(phi), atol=1e-12)
    assert c.phase_trig(0.0, 0.0, 0.0, SCALAR) == (0.0, 1.0, 0.0)
