import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from companion.law import quat

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
q4 = arrays(np.float64, 4, elements=finite)
v3 = arrays(np.float64, 3, elements=finite)


@given(q4, q4, q4)
def test_hamilton_product_is_associative(a, b, c):
    np.testing.assert_allclose(
        quat.mul(quat.mul(a, b), c), quat.mul(a, quat.mul(b, c)), rtol=1e-9, atol=1e-6
    )


@given(q4, q4)
def test_conjugate_of_product_reverses_order(a, b):
    np.testing.assert_allclose(
        quat.conj(quat.mul(a, b)), quat.mul(quat.conj(b), quat.conj(a)), atol=1e-9
    )


@given(q4)
def test_q_times_conj_is_squared_norm(q):
    np.testing.assert_allclose(quat.mul(q, quat.conj(q)), [quat.norm2(q), 0, 0, 0], atol=1e-9)


@given(q4, v3)
def test_twist_scales_by_squared_norm_and_untwist_inverts(q, p):
    t = quat.twist(q, p)
    n2 = quat.norm2(q)
    np.testing.assert_allclose(np.linalg.norm(t), n2 * np.linalg.norm(p), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(quat.untwist(q, t), n2 * n2 * p, rtol=1e-9, atol=1e-4)


def test_known_rotation_and_basis_products():
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_allclose(quat.mul(i, j), k)
    np.testing.assert_allclose(quat.mul(j, i), -k)
    q = quat.from_axis_angle([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(quat.twist(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(0)
    q, p = rng.normal(size=(5, 7, 4)), rng.normal(size=(5, 7, 3))
    out = quat.twist(q, p)
    assert out.shape == (5, 7, 3)
    np.testing.assert_allclose(out[2, 3], quat.twist(q[2, 3], p[2, 3]))


def test_bad_shapes_are_refused():
    import pytest

    with pytest.raises(ValueError, match="shape"):
        quat.mul([1, 2, 3], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="non-zero"):
        quat.from_axis_angle([0, 0, 0], 1.0)
