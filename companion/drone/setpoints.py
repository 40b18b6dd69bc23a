"""Setpoint shaping: what goes to PX4 for each ``control.setpoint`` kind.

``acceleration`` and ``velocity`` carry the commanded acceleration and velocity of the
companion's own loop. ``pva`` hands PX4's position controller the reference itself, or — when
the reference is more than :data:`CARROT_M` away — a carrot that far along the way with the
commanded velocity, so PX4 does not rush to a distant point.
"""

from __future__ import annotations

import math
from typing import Any

from companion.drone.observation import Setpoint
from companion.link.autopilot.protocol import SetpointKind, Vec3

CARROT_M = 1.0
ZERO: Vec3 = (0.0, 0.0, 0.0)


def floats(v: Any) -> Vec3:
    """A 3-vector of any numeric kind (numpy scalars included) as plain floats."""
    return (float(v[0]), float(v[1]), float(v[2]))


def shape(kind: SetpointKind, pos: Vec3, ref_pos: Any, ref_vel: Any, ref_acc: Any,
          vel_cmd: Any, acc_cmd: Any) -> Setpoint:
    """The setpoint of ``kind`` for a drone at ``pos`` (all local NED)."""
    f = floats
    if kind != "pva":
        return Setpoint(kind, f(ref_pos), f(vel_cmd), f(acc_cmd))
    rp = f(ref_pos)
    gap = math.dist(pos, rp)
    if gap <= CARROT_M:
        return Setpoint("pva", rp, f(ref_vel), f(ref_acc))
    k = CARROT_M / gap
    carrot = (pos[0] + k * (rp[0] - pos[0]), pos[1] + k * (rp[1] - pos[1]),
              pos[2] + k * (rp[2] - pos[2]))
    return Setpoint("pva", carrot, f(vel_cmd), ZERO)
