"""Quaternions, scalar-first ``q = [w, x, y, z]``, vectorised over leading axes.

All functions take and return float arrays of shape ``(..., 4)`` (quaternions) or ``(..., 3)``
(vectors); broadcasting follows numpy. ``conj`` is the conjugate ``[w, -x, -y, -z]``, which is
the inverse only for unit quaternions (the paper writes ρ⁻¹ for the conjugate even when
|ρ| ≠ 1, and so do we). ``twist(q, p) = q * [0, p] * conj(q)``: a rotation of ``p`` for a unit
``q``; for ``q = s·u`` with unit ``u`` it rotates and scales by ``s²``. Nothing here divides,
so a zero quaternion is allowed and twists everything to the origin.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F = NDArray[np.float64]


def as_quat(q: ArrayLike) -> F:
    """Return ``q`` as a float array of shape ``(..., 4)``; raise ``ValueError`` otherwise."""
    a = np.asarray(q, dtype=np.float64)
    if a.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape (..., 4), got {a.shape}")
    return a


def mul(a: ArrayLike, b: ArrayLike) -> F:
    """Hamilton product ``a * b`` of scalar-first quaternions, shape ``(..., 4)``."""
    a, b = as_quat(a), as_quat(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.asarray(np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    ), dtype=np.float64)


def conj(q: ArrayLike) -> F:
    """Conjugate ``[w, -x, -y, -z]``."""
    q = as_quat(q)
    return np.asarray(q * np.array([1.0, -1.0, -1.0, -1.0]), dtype=np.float64)


def norm2(q: ArrayLike) -> F:
    """Squared norm ``w² + x² + y² + z²``, shape ``(...)``."""
    q = as_quat(q)
    return np.asarray(np.sum(q * q, axis=-1), dtype=np.float64)


def from_vector(p: ArrayLike) -> F:
    """The pure quaternion ``[0, p]`` of a vector ``p`` of shape ``(..., 3)``."""
    v = np.asarray(p, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise ValueError(f"vector must have shape (..., 3), got {v.shape}")
    return np.concatenate([np.zeros((*v.shape[:-1], 1)), v], axis=-1)


def as_vector(q: ArrayLike) -> F:
    """The vector part ``[x, y, z]`` of a quaternion."""
    return as_quat(q)[..., 1:]


def twist(q: ArrayLike, p: ArrayLike) -> F:
    """``q * [0, p] * conj(q)`` as a vector: rotate ``p`` by ``q`` and scale it by ``|q|²``."""
    return as_vector(mul(mul(q, from_vector(p)), conj(q)))


def untwist(q: ArrayLike, p: ArrayLike) -> F:
    """``conj(q) * [0, p] * q``: the inverse rotation of ``twist``, also scaled by ``|q|²``."""
    return as_vector(mul(mul(conj(q), from_vector(p)), q))


def from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> F:
    """Unit quaternion rotating by ``angle_rad`` about the (normalised) ``axis``."""
    ax = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(ax, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * ax / n], axis=-1)
