"""One set of math written once, run on Python floats (one drone) or numpy arrays (a swarm).

The controller is written component-wise (``x, y, z`` as separate values, never ``(N, 3)``
arrays), so every expression works on floats and on arrays alike. The few calls that differ
between the two go through an ``Ops`` namespace: ``SCALAR`` uses :mod:`math` (fast on floats:
one agent's step costs a few µs), ``ARRAY`` uses numpy ufuncs (fast on long arrays).
``ops_for(x)`` picks the namespace from a value. ``ARRAY`` is made when first asked for: the
companion's run path works on floats and never imports numpy (13 MB of its memory).
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING, Any, TypeAlias

Num: TypeAlias = Any
"""A float or a float64 numpy array; every function here accepts and returns either."""

TWO_PI = 2.0 * math.pi


class Ops:
    """The functions whose float and array versions differ. See :data:`SCALAR`, :data:`ARRAY`."""

    def __init__(self, **fns: Any) -> None:
        self.__dict__.update(fns)

    cos: Any
    sin: Any
    sqrt: Any
    atan2: Any
    hypot: Any
    tanh: Any
    fabs: Any
    sign: Any  # +1 for x >= 0, -1 for x < 0 (never 0)
    where: Any  # where(cond, a, b)
    isnan: Any
    maximum: Any
    clip: Any  # clip(x, lo, hi)
    wrap: Any  # into [0, 2π)


SCALAR = Ops(
    cos=math.cos,
    sin=math.sin,
    sqrt=math.sqrt,
    atan2=math.atan2,
    hypot=math.hypot,
    tanh=math.tanh,
    fabs=math.fabs,
    sign=lambda x: -1.0 if x < 0.0 else 1.0,
    where=lambda c, a, b: a if c else b,
    isnan=math.isnan,
    maximum=max,
    clip=lambda x, lo, hi: lo if x < lo else (hi if x > hi else x),
    wrap=lambda a: a % TWO_PI,
)

if TYPE_CHECKING:
    ARRAY: Ops  # (module attribute made by __getattr__)

_ARRAY: list[Ops] = []


def array_ops() -> Ops:
    """``ARRAY``: numpy's ufuncs (imported here, once)."""
    if not _ARRAY:
        import numpy as np

        _ARRAY.append(Ops(
            cos=np.cos,
            sin=np.sin,
            sqrt=np.sqrt,
            atan2=np.arctan2,
            hypot=np.hypot,
            tanh=np.tanh,
            fabs=np.abs,
            sign=lambda x: np.copysign(1.0, x),
            where=np.where,
            isnan=np.isnan,
            maximum=np.maximum,
            clip=lambda x, lo, hi: np.minimum(np.maximum(x, lo), hi),
            # floor is several times faster than the float modulo on arrays
            wrap=lambda a: a - TWO_PI * np.floor(a * (1.0 / TWO_PI)),
        ))
    return _ARRAY[0]


def __getattr__(name: str) -> Ops:
    if name == "ARRAY":
        return array_ops()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def ops_for(x: Num) -> Ops:
    """``ARRAY`` for numpy arrays, ``SCALAR`` for anything else (numpy not imported: no
    array)."""
    np = sys.modules.get("numpy")
    return array_ops() if np is not None and isinstance(x, np.ndarray) else SCALAR


def wrap_2pi(angle_rad: Num, xp: Ops | None = None) -> Num:
    """Wrap an angle into ``[0, 2π)`` (floor modulo; works on floats and arrays)."""
    return (xp or ops_for(angle_rad)).wrap(angle_rad)
