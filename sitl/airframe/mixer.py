"""Control allocation of a quad X, PX4-style: normalised torque + thrust → motor commands.

PX4 (``src/modules/control_allocator``, ControlAllocationPseudoInverse and
ControlAllocationSequentialDesaturation) inverts the effectiveness matrix and normalises it so
that, for a quad X, a motor's output is ``thrust + (±roll ± pitch)/√2 ± yaw``: roll/pitch
columns scaled to ``sqrt(‖col‖² / (n/2)) = 1``, yaw by its largest entry, thrust by the mean.
With air mode off (PX4's default) it first fits roll, pitch and thrust into [0, 1] by moving
the thrust (when both ends saturate, by the difference), then adds as much of the yaw command
as still fits, then clips. Motor commands map to rotor speed as ``ω = ω_max √u`` (thrust
linear in the command, PX4's THR_MDL_FAC = 1).
"""

from __future__ import annotations

import numpy as np

from .presets import Airframe

Array = np.ndarray
INV_SQRT2 = 0.7071067811865476


def allocation(af: Airframe) -> tuple[Array, Array, Array]:
    """Per rotor (4,) coefficients of the roll, pitch and yaw commands."""
    xy = np.array(af.rotor_xy_m)
    roll = -np.sign(xy[:, 1]) * INV_SQRT2  # roll right: more thrust on the left rotors
    pitch = np.sign(xy[:, 0]) * INV_SQRT2  # nose up: more thrust in front
    yaw = np.array(af.yaw_sign)
    return roll, pitch, yaw


def mix(torque_sp: Array, thrust_sp: Array, coeffs: tuple[Array, Array, Array]) -> Array:
    """(N, 3) normalised torque (roll, pitch, yaw) and (N,) thrust → (N, 4) commands in [0, 1]."""
    cr, cp, cy = coeffs
    u = thrust_sp[:, None] + torque_sp[:, :1] * cr + torque_sp[:, 1:2] * cp
    shift = np.minimum(0.0, 1.0 - u.max(axis=1)) + np.maximum(0.0, -u.min(axis=1))
    u += shift[:, None]
    y = torque_sp[:, 2:3] * cy
    room = 0.5 + np.sign(y) * (0.5 - u)  # what is left before 1 (y > 0) or 0 (y < 0)
    gain = np.maximum(0.0, np.minimum(1.0, (room / (np.abs(y) + 1e-12)).min(axis=1)))
    u += y * gain[:, None]
    out: Array = np.minimum(np.maximum(u, 0.0), 1.0)
    return out


def rotor_speed_cmd(u: Array, af: Airframe) -> Array:
    """Motor commands in [0, 1] → rotor speed commands, rad/s."""
    out: Array = af.omega_max_rad_s * np.sqrt(u)
    return out
