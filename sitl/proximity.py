"""The fleet's pairwise distances, vectorised: minimum separation and downwash.

:func:`pairs` takes every vehicle's true position (shared NED frame) and whether it is airborne
at one instant; it keeps the :class:`Separation` record — the closest pair of all; of those
with at least one airborne (a flying vehicle and any other, landed or not: the safety figure,
since a drone landing onto a landed one is a collision); and of those both airborne — and
returns each vehicle's downwash: an airborne vehicle less than :data:`DOWNWASH_DEPTH_M` below
another airborne one and within ``radius_m`` of its axis is pushed down by ``strength_m_s2``,
scaled linearly to 0 at the radius and at the depth, summed over the vehicles above it. The
fleet evaluates it :data:`SEPARATION_HZ` times a second.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

SEPARATION_HZ = 50.0  # how often min separation and downwash are evaluated
DOWNWASH_DEPTH_M = 3.0  # downwash reaches this far below a vehicle


@dataclass
class Separation:
    """Minimum 3D distance seen between two vehicles: all; a flying one and any other (the
    safety figure); both airborne."""

    min_m: float = math.inf
    pair: tuple[int, int] = (0, 0)
    t_s: float = 0.0
    min_flying_m: float = math.inf
    pair_flying: tuple[int, int] = (0, 0)
    t_flying_s: float = 0.0
    min_airborne_m: float = math.inf
    pair_airborne: tuple[int, int] = (0, 0)
    t_airborne_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        def f(x: float) -> float | None:
            return None if math.isinf(x) else round(x, 4)

        return {
            "min_separation_m": f(self.min_m), "pair": list(self.pair), "t_s": round(self.t_s, 3),
            "min_separation_flying_m": f(self.min_flying_m), "pair_flying": list(self.pair_flying),
            "t_flying_s": round(self.t_flying_s, 3),
            "min_separation_airborne_m": f(self.min_airborne_m),
            "pair_airborne": list(self.pair_airborne),
            "t_airborne_s": round(self.t_airborne_s, 3),
        }


def pairs(s: Separation, positions: Sequence[Sequence[float]], airborne: Sequence[bool],
          t: float, strength_m_s2: float, radius_m: float) -> list[float]:
    """Record the closest pairs at time ``t`` in ``s`` (vehicle ``i`` is sysid ``i + 1``; at
    least two vehicles) and return each vehicle's downwash push (m/s², down)."""
    n = len(positions)
    p = np.array(positions)
    diff = p[:, None, :] - p[None, :, :]
    d = np.sqrt((diff**2).sum(axis=2))
    iu = np.triu_indices(n, 1)
    dd = d[iu]
    k = int(np.argmin(dd))
    if dd[k] < s.min_m:
        s.min_m, s.pair, s.t_s = float(dd[k]), (int(iu[0][k]) + 1, int(iu[1][k]) + 1), t
    air = np.array(airborne)
    one = air[iu[0]] | air[iu[1]]
    if one.any():
        da = np.where(one, dd, np.inf)
        k = int(np.argmin(da))
        if da[k] < s.min_flying_m:
            s.min_flying_m, s.t_flying_s = float(da[k]), t
            s.pair_flying = (int(iu[0][k]) + 1, int(iu[1][k]) + 1)
    both = air[iu[0]] & air[iu[1]]
    if both.any():
        da = np.where(both, dd, np.inf)
        k = int(np.argmin(da))
        if da[k] < s.min_airborne_m:
            s.min_airborne_m = float(da[k])
            s.pair_airborne = (int(iu[0][k]) + 1, int(iu[1][k]) + 1)
            s.t_airborne_s = t
    if strength_m_s2 > 0 and radius_m > 0 and air.sum() >= 1:
        depth = DOWNWASH_DEPTH_M
        h = np.sqrt((diff[:, :, :2] ** 2).sum(axis=2))
        dz = p[:, None, 2] - p[None, :, 2]  # dz[i, j] = D_i - D_j > 0: j is above i
        mask = (dz > 0) & (dz < depth) & (h < radius_m) & air[None, :]
        w = np.where(mask, (1 - h / radius_m) * (1 - dz / depth), 0.0)
        push = strength_m_s2 * w.sum(axis=1)
        return [float(x) if a else 0.0 for x, a in zip(push, air, strict=True)]
    return [0.0] * n
