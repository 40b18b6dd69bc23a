"""The curve frame and the autopilot's local NED frame: one rigid transform between them.

Convention (stated once, tested with known points): the curve frame is East-North-Up at the
curve centre when the orientation is zero — ``x_c`` points East, ``y_c`` North, ``z_c`` Up —
so the dumbbell's vertical separation is real height. The configured orientation then turns
the curve: ``yaw_deg`` about the vertical (positive turns East towards South, i.e. clockwise
seen from above, like a NED heading), then ``pitch_deg`` about the turned x axis and
``roll_deg`` about the turned y axis.

    p_ned = centre_ned + R · p_curve,        p_curve = Rᵀ · (p_ned − centre_ned)

Rotation matrices act on column vectors; velocities and accelerations use ``R`` alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from companion.law.ops import Num

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

# Columns are the curve axes expressed in NED: x_c = East, y_c = North, z_c = Up (= −Down).
_ENU_TO_NED = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
_Matrix = tuple[tuple[float, ...], ...]  # 3 × 3, row by row (floats: no numpy on the run path)


def _rot(axis: int, angle_rad: float) -> _Matrix:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = [[1.0 if r == k else 0.0 for k in range(3)] for r in range(3)]
    m[i][i], m[i][j], m[j][i], m[j][j] = c, -s, s, c
    return tuple(tuple(row) for row in m)


def _matmul(a: _Matrix, b: _Matrix) -> _Matrix:
    return tuple(tuple(sum(a[r][k] * b[k][c] for k in range(3)) for c in range(3))
                 for r in range(3))


# A rotation matrix kept as its non-zero terms, row by row: the default orientation is a pure
# axis permutation, and the batch simulator should not pay for multiplying by zeros and ones.
_Sparse = tuple[tuple[tuple[int, float], ...], ...]
_EPS = 1e-12


def _sparse(m: _Matrix) -> _Sparse:
    rows = []
    for row in m:
        terms = []
        for j, coef in enumerate(row):
            if abs(coef) > _EPS:
                snapped = round(coef) if abs(abs(coef) - 1.0) < _EPS else float(coef)
                terms.append((j, float(snapped)))
        rows.append(tuple(terms))
    return tuple(rows)


def _term(coef: float, v: Num) -> Num:
    return v if coef == 1.0 else (-v if coef == -1.0 else coef * v)


def _plus(v: Num, offset: float) -> Num:
    return v if offset == 0.0 else v + offset


def _apply(rows: _Sparse, v: tuple[Num, Num, Num]) -> tuple[Num, Num, Num]:
    out = []
    for terms in rows:
        acc = _term(terms[0][1], v[terms[0][0]])
        for j, coef in terms[1:]:
            acc = acc + _term(coef, v[j])
        out.append(acc)
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class CurveFrame:
    """Where the curve is: its centre in local NED (m) and its orientation (degrees)."""

    centre_ned_m: tuple[float, float, float] = (0.0, 0.0, -5.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    _m: _Matrix = field(init=False, repr=False, compare=False)
    _to_ned: _Sparse = field(init=False, repr=False, compare=False)
    _to_curve: _Sparse = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Heading about NED down; then pitch/roll about the curve's own x and y axes.
        yaw = _rot(2, math.radians(self.yaw_deg))
        tilt = _matmul(_rot(0, math.radians(self.pitch_deg)), _rot(1, math.radians(self.roll_deg)))
        m = _matmul(_matmul(yaw, _ENU_TO_NED), tilt)
        object.__setattr__(self, "_m", m)
        object.__setattr__(self, "_to_ned", _sparse(m))
        object.__setattr__(self, "_to_curve", _sparse(tuple(zip(*m, strict=True))))

    @property
    def matrix(self) -> NDArray[np.float64]:
        """``R`` as a ``(3, 3)`` numpy array."""
        import numpy as np

        return np.array(self._m)

    def to_curve(self, n: Num, e: Num, d: Num) -> tuple[Num, Num, Num]:
        """Local NED position (m) → curve-frame position (m)."""
        c = self.centre_ned_m
        return self.rotate_to_curve(_plus(n, -c[0]), _plus(e, -c[1]), _plus(d, -c[2]))

    def to_ned(self, x: Num, y: Num, z: Num) -> tuple[Num, Num, Num]:
        """Curve-frame position (m) → local NED position (m)."""
        c = self.centre_ned_m
        n, e, d = self.rotate_to_ned(x, y, z)
        return _plus(n, c[0]), _plus(e, c[1]), _plus(d, c[2])

    def rotate_to_curve(self, n: Num, e: Num, d: Num) -> tuple[Num, Num, Num]:
        """A free vector (velocity, acceleration) from NED into the curve frame: ``Rᵀ v``."""
        return _apply(self._to_curve, (n, e, d))

    def rotate_to_ned(self, x: Num, y: Num, z: Num) -> tuple[Num, Num, Num]:
        """A free vector from the curve frame into NED: ``R v``."""
        return _apply(self._to_ned, (x, y, z))

    def points_to_ned(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(..., 3)`` curve-frame points → ``(..., 3)`` NED points."""
        import numpy as np

        return np.asarray(pts @ self.matrix.T + np.asarray(self.centre_ned_m), dtype=np.float64)
