"""Ring consensus on phase, the reference on the curve and the PD law: one ``step``.

For agent i at ``x`` (curve frame) with velocity ``v``, own phase ``φᵢ = phase(x)`` and its
leading / lagging neighbours' phases ``φₖ`` / ``φⱼ``:

    ahead  = wrap(φₖ − φᵢ),  behind = wrap(φᵢ − φⱼ)                    (wrap into [0, 2π))
    φ̇ᵢ     = φ̇_d + (k_φ/3)·(ahead − behind)         paper eq. 14 with the *stable* sign
    x_d    = C(φᵢ)
    exact:  v_d = C′(φᵢ)·φ̇ᵢ,   a_d = C″(φᵢ)·φ̇ᵢ²
    paper:  v_d = (q [0,0,φ̇ᵢ] q⁻¹) × x,  a_d = 0      (paper eq. 18 as printed)
    u      = a_d + k_x (x_d − x) + k_v (v_d − v)

An agent with no neighbour (N = 1) passes NaN for both neighbour phases: its gaps are both 2π
and the correction is zero. The law is written as a velocity loop,
``v_cmd = v_d + (k_x/k_v)(x_d − x)``, ``u = a_d + k_v (v_cmd − v)``, which is the same ``u``
and lets the speed limit act on ``v_cmd``. Both ``|v_cmd|`` and ``|u|`` saturate *smoothly*:
the identity below ``SAT_KNEE`` of the limit, a tanh knee above it (C¹, never past the
limit); ``saturation`` reports which one was active (bit 1 acceleration, bit 2 speed).

Everything is component-wise, so ``step`` runs on floats (one drone, :data:`SCALAR`) or on
numpy arrays of N agents (:data:`ARRAY`) — the same code for the companion and the simulator.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from companion.law.curves import Curve, lap
from companion.law.frame import CurveFrame
from companion.law.ops import SCALAR, Num, Ops, ops_for

Feedforward = Literal["exact", "paper"]
SAT_KNEE = 0.8
SAT_ACCEL = 1
SAT_SPEED = 2
SAT_APPROACH = 4  # the guard's approach caps took some of the law's command (one agent)


@dataclass(frozen=True)
class Gains:
    """Controller gains. ``k_x`` in 1/s², ``k_v`` in 1/s, ``k_phi`` in 1/s, rate in rad/s."""

    k_x: float = 4.0
    k_v: float = 5.0
    k_phi: float = 2.0
    phase_rate_rad_s: float = 0.2
    feedforward: Feedforward = "exact"
    consensus_sign: Literal[1, -1] = 1
    """+1: the corrected, stable law. −1: paper eq. 14 as printed (agents bunch; for the record)."""

    def __post_init__(self) -> None:
        validate_gains(self.k_x, self.k_v, self.k_phi)
        if self.feedforward not in ("exact", "paper"):
            raise ValueError(f"feedforward must be 'exact' or 'paper', got {self.feedforward!r}")
        if self.consensus_sign not in (1, -1):
            raise ValueError(f"consensus_sign must be +1 or -1, got {self.consensus_sign!r}")


@dataclass(frozen=True)
class Limits:
    """What the vehicle can do: acceleration (m/s², norm) and speed (m/s, norm)."""

    accel_max_m_s2: float = 4.0
    speed_max_m_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("accel_max_m_s2", "speed_max_m_s"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number, got {value}")


@functools.lru_cache(maxsize=64)
def max_speed_per_rad(curve: Curve, samples: int = 3600) -> float:
    """``max |C′(φ)|`` over a lap (m/rad), memoised: every controller of a drone asks. (The
    norm as numpy's, to the bit: the printed sign's unstable ring amplifies an ulp.)"""
    jets = (curve.jets(phi, SCALAR) for phi in lap(samples))
    return max(math.sqrt(jx[1] * jx[1] + jy[1] * jy[1] + jz[1] * jz[1]) for jx, jy, jz, _ in jets)


def validate_gains(k_x: float, k_v: float, k_phi: float) -> None:
    """Raise ``ValueError`` unless ``k_x > 0``, ``k_v² > 4 k_x`` (overdamped) and ``k_phi ≥ 0``."""
    if not (math.isfinite(k_x) and k_x > 0.0):
        raise ValueError(f"k_x must be > 0 (paper's stability condition), got {k_x}")
    if not (math.isfinite(k_v) and k_v > 0.0 and k_v * k_v > 4.0 * k_x):
        raise ValueError(
            f"k_v = {k_v} breaks the overdamped condition k_v² > 4·k_x "
            f"({k_v * k_v:g} ≤ {4.0 * k_x:g}); raise k_v above {2.0 * math.sqrt(k_x):.4g}"
        )
    if not (math.isfinite(k_phi) and k_phi >= 0.0):
        raise ValueError(f"k_phi must be ≥ 0, got {k_phi}")


def consensus_rate(
    phase_rad: Num, lead_phase_rad: Num, lag_phase_rad: Num, gains: Gains, xp: Ops
) -> Num:
    """φ̇ᵢ of the corrected ring law; NaN neighbour phases mean "alone" (no correction)."""
    ahead = xp.wrap(lead_phase_rad - phase_rad)
    behind = xp.wrap(phase_rad - lag_phase_rad)
    delta = ahead - behind
    delta = xp.where(xp.isnan(delta), 0.0, delta)
    return gains.phase_rate_rad_s + gains.consensus_sign * (gains.k_phi / 3.0) * delta


def soft_limit(x: Num, y: Num, z: Num, limit: float, xp: Ops) -> tuple[Num, Num, Num, Num]:
    """Scale the vector ``(x, y, z)`` so its norm stays under ``limit``; smooth (C¹).

    The identity up to the knee ``SAT_KNEE·limit``; above it the excess is squashed by a tanh
    that never reaches ``limit``. Returns the scaled vector and whether the knee was passed.
    """
    n = xp.sqrt(x * x + y * y + z * z)
    knee = SAT_KNEE * limit
    span = limit - knee
    excess = xp.maximum(n - knee, 0.0)
    # below the knee: excess 0, scale knee/knee = 1; above it: (knee + squashed excess) / n
    scale = (knee + span * xp.tanh(excess * (1.0 / span))) / xp.maximum(n, knee)
    return x * scale, y * scale, z * scale, excess > 0.0


@dataclass(frozen=True)
class StepOut:
    """One control tick's outputs, in local NED (floats for one agent, arrays for N)."""

    phase_rad: Num
    phase_rate_rad_s: Num
    pos_ref_ned_m: tuple[Num, Num, Num]
    vel_ref_ned_m_s: tuple[Num, Num, Num]
    acc_ref_ned_m_s2: tuple[Num, Num, Num]
    vel_cmd_ned_m_s: tuple[Num, Num, Num]
    acc_cmd_ned_m_s2: tuple[Num, Num, Num]
    saturation: Num  # bit 1: acceleration limited, bit 2: speed limited


@dataclass(frozen=True)
class Controller:
    """The embedding controller for one curve placement, gains and limits.

    ``max_phase_rate_rad_s`` bounds |φ̇ᵢ| so that the reference itself never asks for more
    than the speed limit (``speed_max / max|C′|``, never below 1.5·|φ̇_d|). Without it, drones
    that start bunched in phase (a row of drones on the ground) get a consensus correction of
    several rad/s, whose feedforward ``C″·φ̇²`` swamps the acceleration budget and throws
    them off the curve. Near even spacing the bound is inactive and the law is the paper's.
    """

    curve: Curve
    frame: CurveFrame
    gains: Gains
    limits: Limits
    max_phase_rate_rad_s: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        bound = max(self.limits.speed_max_m_s / max_speed_per_rad(self.curve),
                    1.5 * abs(self.gains.phase_rate_rad_s))
        object.__setattr__(self, "max_phase_rate_rad_s", bound)

    def phase(self, n: Num, e: Num, d: Num, xp: Ops | None = None) -> Num:
        """Phase (rad, (−π, π]) of the virtual agent of a local NED position."""
        xp = xp or ops_for(n)
        return self.curve.phase(*self.frame.to_curve(n, e, d), xp=xp)

    def step(
        self,
        pos_ned_m: tuple[Num, Num, Num],
        vel_ned_m_s: tuple[Num, Num, Num],
        lead_phase_rad: Num,
        lag_phase_rad: Num,
        xp: Ops | None = None,
        push_ned_m_s: tuple[Num, Num, Num] | None = None,
        phase_rad: Num | None = None,
        approach_ned: Sequence[tuple[tuple[float, float, float], float]] = (),
    ) -> StepOut:
        """One tick for one agent (floats) or N agents (arrays of shape ``(N,)``).

        ``push_ned_m_s`` is added to the commanded velocity after the speed limit (the
        separation guard's way of steering clear of a drone that came too close).
        ``phase_rad``, if given, is the phase to track instead of the position's own (a held
        formation keeps each drone at its point of the curve, wherever it is pushed).
        ``approach_ned`` (one agent): ``(unit vector towards a drone near it, the fastest the
        law may close on it)`` (the separation guard's, :func:`velocity_loop`).
        """
        xp = xp or ops_for(pos_ned_m[0])
        g, fr = self.gains, self.frame
        x, y, z = fr.to_curve(*pos_ned_m)
        vx, vy, vz = fr.rotate_to_curve(*vel_ned_m_s)
        if phase_rad is None:
            phi, cos_phi, sin_phi = self.curve.phase_trig(x, y, z, xp)
        else:
            phi, cos_phi, sin_phi = phase_rad, xp.cos(phase_rad), xp.sin(phase_rad)
        w = self.max_phase_rate_rad_s
        rate = xp.clip(consensus_rate(phi, lead_phase_rad, lag_phase_rad, g, xp), -w, w)

        jx, jy, jz, trig = self.curve.jets_cs(cos_phi, sin_phi, xp)
        if g.feedforward == "exact":
            rate2 = rate * rate
            vdx, vdy, vdz = jx[1] * rate, jy[1] * rate, jz[1] * rate
            adx, ady, adz = jx[2] * rate2, jy[2] * rate2, jz[2] * rate2
        else:  # ω = q [0,0,φ̇] q⁻¹ = φ̇ (0, −B, A);  v_d = ω × x
            _, a, b = self.curve.twist(trig.c[0], trig.s[0], xp)
            vdx, vdy, vdz = -rate * (b * z + a * y), rate * a * x, rate * b * x
            adx = ady = adz = 0.0 * x

        push = None if push_ned_m_s is None else fr.rotate_to_curve(*push_ned_m_s)
        approach = [(fr.rotate_to_curve(*u), cap) for u, cap in approach_ned]
        (cx, cy, cz), (ux, uy, uz), sat = velocity_loop(
            (jx[0], jy[0], jz[0]), (vdx, vdy, vdz), (adx, ady, adz), (x, y, z), (vx, vy, vz),
            g, self.limits, xp, push, approach,
        )
        return StepOut(
            phase_rad=phi,
            phase_rate_rad_s=rate,
            pos_ref_ned_m=fr.to_ned(jx[0], jy[0], jz[0]),
            vel_ref_ned_m_s=fr.rotate_to_ned(vdx, vdy, vdz),
            acc_ref_ned_m_s2=fr.rotate_to_ned(adx, ady, adz),
            vel_cmd_ned_m_s=fr.rotate_to_ned(cx, cy, cz),
            acc_cmd_ned_m_s2=fr.rotate_to_ned(ux, uy, uz),
            saturation=sat,
        )



def velocity_loop(
    ref_pos: tuple[Num, Num, Num],
    ref_vel: tuple[Num, Num, Num],
    ref_acc: tuple[Num, Num, Num],
    pos: tuple[Num, Num, Num],
    vel: tuple[Num, Num, Num],
    gains: Gains,
    limits: Limits,
    xp: Ops,
    push: tuple[Num, Num, Num] | None = None,
    approach: Sequence[tuple[tuple[Num, Num, Num], float]] = (),
) -> tuple[tuple[Num, Num, Num], tuple[Num, Num, Num], Num]:
    """``u = a_d + k_x(x_d − x) + k_v(v_d − v)`` as a speed-limited velocity loop.

    ``push`` (the separation guard's) is added to the commanded velocity *after* the speed
    limit, so the limit cannot squash it. ``approach`` (one agent, floats): for drones near
    this one, ``(unit vector towards it, the fastest the loop may close on it, m/s)``; the
    loop's own command loses what it has beyond that along each before the push is added
    (the guard's caps: 0 inside the guard, so the push alone decides there; without them the
    law's pull towards a reference beyond the other drone outweighs the push, which only
    grows as they close in; a cap that took some flags :data:`SAT_APPROACH`). Returns
    ``(v_cmd, u, saturation)`` in the frame of the inputs.
    """
    kp = gains.k_x / gains.k_v
    cx, cy, cz, speed_sat = soft_limit(
        ref_vel[0] + kp * (ref_pos[0] - pos[0]), ref_vel[1] + kp * (ref_pos[1] - pos[1]),
        ref_vel[2] + kp * (ref_pos[2] - pos[2]), limits.speed_max_m_s, xp,
    )
    capped = 0
    for (tx, ty, tz), cap_m_s in approach:
        over = cx * tx + cy * ty + cz * tz - cap_m_s
        if over > 0.0:
            cx, cy, cz = cx - over * tx, cy - over * ty, cz - over * tz
            capped = SAT_APPROACH
    if push is not None:
        cx, cy, cz = cx + push[0], cy + push[1], cz + push[2]
    ux, uy, uz, acc_sat = soft_limit(
        ref_acc[0] + gains.k_v * (cx - vel[0]), ref_acc[1] + gains.k_v * (cy - vel[1]),
        ref_acc[2] + gains.k_v * (cz - vel[2]), limits.accel_max_m_s2, xp,
    )
    return (cx, cy, cz), (ux, uy, uz), SAT_ACCEL * acc_sat + SAT_SPEED * speed_sat + capped


def goto_step(
    pos_ned_m: tuple[Num, Num, Num],
    vel_ned_m_s: tuple[Num, Num, Num],
    target_ned_m: tuple[float, float, float],
    gains: Gains,
    limits: Limits,
    xp: Ops | None = None,
    push_ned_m_s: tuple[Num, Num, Num] | None = None,
) -> tuple[tuple[Num, Num, Num], tuple[Num, Num, Num], Num]:
    """The same loop towards a fixed point at bounded speed (used to leave the curve).

    Returns ``(vel_cmd, acc_cmd, saturation)`` in NED.
    """
    xp = xp or ops_for(pos_ned_m[0])
    zero = (0.0, 0.0, 0.0)
    return velocity_loop(target_ned_m, zero, zero, pos_ned_m, vel_ned_m_s, gains, limits, xp,
                         push_ned_m_s)


def separation_push(
    pos_ned_m: tuple[float, float, float],
    others_ned_m: list[tuple[float, float, float]],
    guard_m: float,
    speed_m_s: float,
    tie_up: bool,
) -> tuple[tuple[float, float, float], float]:
    """A velocity (NED, m/s) away from every other drone closer than ``guard_m``.

    Each intruder at distance ``d`` adds ``speed_m_s·(1 − d/guard_m)`` along the line from it
    to us, so the push is zero at the guard distance and grows as they close in. Two drones at
    the same spot part vertically (``tie_up`` says which way this one goes). Also returns the
    distance to the nearest other drone (``inf`` if none is known).
    """
    px = py = pz = 0.0
    nearest = math.inf
    for o in others_ned_m:
        dx, dy, dz = pos_ned_m[0] - o[0], pos_ned_m[1] - o[1], pos_ned_m[2] - o[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not d < math.inf:  # NaN position: unknown
            continue
        nearest = min(nearest, d)
        if d >= guard_m:
            continue
        k = speed_m_s * (1.0 - d / guard_m)
        if d < 1e-3:
            pz += -k if tie_up else k
        else:
            px, py, pz = px + k * dx / d, py + k * dy / d, pz + k * dz / d
    return (px, py, pz), nearest
