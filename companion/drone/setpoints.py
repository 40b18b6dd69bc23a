"""Setpoint shaping: what goes to PX4 for each ``control.setpoint`` kind.

``acceleration`` and ``velocity`` carry the commanded acceleration and velocity of the
companion's own loop. ``pva`` hands PX4's position controller the reference's position and
velocity with, in formation, the law's commanded acceleration as feed-forward, so the law's
PD adds to PX4's own (a gust that blows the drone off its point meets both: a stiffness of
k_x + MPC_XY_P · MPC_XY_VEL_P_ACC, 5.7 /s² with the defaults, against PX4's 1.7 alone); on a
go-to leg (``leg``: the join's, the way down) none, so PX4's loop alone brings the drone to a
stop at the leg's end. When the reference is more than :data:`CARROT_M` away, ``pva`` hands
PX4 a carrot that far along the way with the commanded velocity, so PX4 does not rush to a
distant point. While the separation guard pushes or caps the law's approach to another drone
(``pushed``), ``pva`` hands PX4 the drone's own position with the commanded velocity (the push
and the caps in it): the reference would pull it back into the push, or on towards the drone
the law was kept from, PX4's position loop against the guard.

:func:`leg_kind`: the kind a go-to leg (the join's legs, the way down) is flown on.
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


def leg_kind(kind: SetpointKind) -> SetpointKind:
    """``acceleration`` legs (the join's legs, the way down) are flown on ``velocity``
    setpoints: PX4 adds no feedback to an acceleration setpoint, so a steady push (wind, a
    hover-thrust estimate off) leaves the companion's PD short of the leg's end by push / k_x
    — 0.5 m in a 2 m/s wind on the SIH quad, past the leg's 0.4 m tolerance, and the leg
    waited out its timeout — while PX4's velocity loop integrates it away (docs/airframe.md,
    "Setpoint kinds"). On the join's layers, that shortfall took the layers' height apart:
    two drones 1.5 m apart by design crossed 0.54 m apart in height, 0.75 m in all (SITL
    truth, the airframe's fidelity flight)."""
    return "velocity" if kind == "acceleration" else kind


def shape(kind: SetpointKind, pos: Vec3, ref_pos: Any, ref_vel: Any, vel_cmd: Any,
          acc_cmd: Any, pushed: bool = False, leg: bool = False) -> Setpoint:
    """The setpoint of ``kind`` for a drone at ``pos`` (all local NED); ``pushed``: the
    separation guard's push or approach caps are in ``vel_cmd``; ``leg``: a go-to leg, whose
    end ``ref_pos`` is handed to PX4 without ``acc_cmd`` as feed-forward."""
    f = floats
    if kind != "pva":
        return Setpoint(kind, f(ref_pos), f(vel_cmd), f(acc_cmd))
    if pushed:
        return Setpoint("pva", f(pos), f(vel_cmd), ZERO)
    rp = f(ref_pos)
    gap = math.dist(pos, rp)
    if gap <= CARROT_M:
        return Setpoint("pva", rp, f(ref_vel), ZERO if leg else f(acc_cmd))
    k = CARROT_M / gap
    carrot = (pos[0] + k * (rp[0] - pos[0]), pos[1] + k * (rp[1] - pos[1]),
              pos[2] + k * (rp[2] - pos[2]))
    return Setpoint("pva", carrot, f(vel_cmd), ZERO)
