"""Rotor downwash: the wake of a vehicle above pushes a vehicle below, vectorised over pairs.

Model. Momentum theory gives a hovering rotor system's induced velocity
``v_h = sqrt(T / (2 ρ A))`` (A the total disc area) and a fully contracted slipstream of
``2 v_h`` (Leishman, *Principles of Helicopter Aerodynamics*, 2nd ed., §2.3). Below that the wake
is treated as a turbulent round jet (Pope, *Turbulent Flows*, 2000, §5.1; the same picture as
Jain, Fortmuller, Byun, Mäkiharju & Mueller, "Modeling of aerodynamic disturbances for
proximity flight of multirotors", ICUAS 2019, who measured multirotor downwash as a round jet):
centreline velocity ``U_0(z) = min(2 v_h, B · 2 v_h · d_s / (z − z_0))`` with ``B = 5.8``, a
Gaussian radial profile ``U = U_0 exp(−ln 2 · (r / r_½)²)`` with half-width
``r_½ = S (z − z_0)``, ``S = 0.094``; ``d_s = d / √2`` is the contracted slipstream's diameter,
``d`` that of a disc of area A, and the virtual origin ``z_0`` puts the half-width at ``d / 2``
in the rotor plane. Out to :data:`WAKE_DEPTH_M` below the vehicle.

The wake's velocity is *air* moving down at the vehicle below: it is added to that vehicle's
wind, so its drag (and nothing else) turns it into a push.
"""

from __future__ import annotations

import math

import numpy as np

from .presets import AIR_DENSITY_KG_M3

Array = np.ndarray
JET_B = 5.8
JET_S = 0.094
WAKE_DEPTH_M = 6.0


def wake_velocity(pos: Array, thrust_n: Array, airborne: Array, disc_area_m2: float) -> Array:
    """(N, 3) NED air velocity at each vehicle from the wakes of the airborne ones above it."""
    n = len(pos)
    out = np.zeros((n, 3))
    if n < 2 or not airborne.any():
        return out
    d = math.sqrt(4.0 * disc_area_m2 / math.pi)
    d_s = d / math.sqrt(2.0)
    z0 = -0.5 * d / JET_S
    v_h = np.sqrt(np.maximum(thrust_n, 0.0) / (2.0 * AIR_DENSITY_KG_M3 * disc_area_m2))
    dz = pos[:, None, 2] - pos[None, :, 2]  # dz[j, i] > 0: i is above j
    r = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
    x = dz - z0
    u_j = 2.0 * v_h[None, :]
    u0 = np.minimum(u_j, JET_B * u_j * d_s / np.maximum(x, 1e-6))
    half = JET_S * x
    u = u0 * np.exp(-math.log(2.0) * (r / np.maximum(half, 1e-6)) ** 2)
    above = (dz > 0.0) & (dz < WAKE_DEPTH_M) & airborne[None, :]
    out[:, 2] = np.where(above, u, 0.0).sum(axis=1)
    return out
