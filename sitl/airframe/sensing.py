"""The position estimate's error: a GNSS/EKF model of slow bias plus noise, seeded, per vehicle.

The autopilot flies on, and reports, ``truth + error`` (``sitl.navigator``); the truth log and
the closest approach stay on the truth. Per axis the error is the sum of two first-order
Gauss–Markov (Ornstein–Uhlenbeck) processes — a slow bias (σ, τ of minutes: multipath,
ionosphere, a base station's offset) and a fast noise (τ 0.2 s: what is left after the EKF's
fusion with the IMU) — and the velocity error is white with ``vel_sigma``. The profiles are the
usual orders of magnitude: motion capture at millimetres (the paper's Vicon at 100 Hz), RTK
fixed at about 2 cm (u-blox ZED-F9P: 1 cm + 1 ppm CEP), a single-frequency GNSS receiver
without corrections at 0.5–1.5 m. ``eph``/``epv`` are the 1-σ accuracy reported in GPS_RAW_INT
(h_acc/v_acc) and ESTIMATOR_STATUS; ``fix_type`` is GPS_RAW_INT's.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

FAST_TAU_S = 0.2


@dataclass(frozen=True)
class Profile:
    name: str
    bias_h_m: float  # σ of the slow bias, horizontal (per axis)
    bias_v_m: float
    bias_tau_s: float
    noise_h_m: float  # σ of the fast part
    noise_v_m: float
    vel_sigma_m_s: float
    fix_type: int  # GPS_FIX_TYPE: 3 = 3D, 6 = RTK fixed
    hdop: float  # GPS_RAW_INT eph / 100

    @property
    def eph_m(self) -> float:
        return math.hypot(self.bias_h_m, self.noise_h_m) * math.sqrt(2.0)

    @property
    def epv_m(self) -> float:
        return math.hypot(self.bias_v_m, self.noise_v_m)


PROFILES: dict[str, Profile] = {
    "mocap": Profile(name="mocap", bias_h_m=0.0005, bias_v_m=0.0005, bias_tau_s=60.0,
                     noise_h_m=0.001, noise_v_m=0.001, vel_sigma_m_s=0.005, fix_type=6, hdop=0.5),
    "rtk": Profile(name="rtk", bias_h_m=0.012, bias_v_m=0.02, bias_tau_s=120.0, noise_h_m=0.004,
                   noise_v_m=0.008, vel_sigma_m_s=0.02, fix_type=6, hdop=0.7),
    "gps": Profile(name="gps", bias_h_m=0.7, bias_v_m=1.2, bias_tau_s=300.0, noise_h_m=0.1,
                   noise_v_m=0.2, vel_sigma_m_s=0.08, fix_type=3, hdop=0.9),
}


class Sensing:
    """The error process of one vehicle's position estimate (NED, m)."""

    def __init__(self, profile: Profile, seed: int) -> None:
        self.p = profile
        self.rng = random.Random(seed)
        g = self.rng.gauss
        p = profile
        self.bias = [g(0, p.bias_h_m), g(0, p.bias_h_m), g(0, p.bias_v_m)]  # stationary start
        self.fast = [0.0, 0.0, 0.0]
        self.last: tuple[float, float, float] = (self.bias[0], self.bias[1], self.bias[2])
        self._dt = -1.0

    def _coeffs(self, dt: float) -> None:
        self._dt = dt
        self._ab = math.exp(-dt / self.p.bias_tau_s)
        self._af = math.exp(-dt / FAST_TAU_S)
        self._qb = math.sqrt(1.0 - self._ab**2)
        self._qf = math.sqrt(1.0 - self._af**2)

    def step(self, dt: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Advance by ``dt``; (position error, velocity error)."""
        if dt != self._dt:
            self._coeffs(dt)
        p, g = self.p, self.rng.gauss
        sb = (p.bias_h_m, p.bias_h_m, p.bias_v_m)
        sf = (p.noise_h_m, p.noise_h_m, p.noise_v_m)
        b, f = self.bias, self.fast
        for i in range(3):
            b[i] = b[i] * self._ab + sb[i] * self._qb * g(0, 1)
            f[i] = f[i] * self._af + sf[i] * self._qf * g(0, 1)
        s = p.vel_sigma_m_s
        self.last = (b[0] + f[0], b[1] + f[1], b[2] + f[2])
        return self.last, (g(0, s), g(0, s), g(0, s))

    def test_ratios(self) -> tuple[float, float]:
        """ESTIMATOR_STATUS pos_horiz_ratio / pos_vert_ratio: the fast error against a 5 σ gate
        (an innovation test ratio: below 1 passes)."""
        f, p = self.fast, self.p
        return (min(1.0, math.hypot(f[0], f[1]) / (5.0 * p.noise_h_m)),
                min(1.0, abs(f[2]) / (5.0 * p.noise_v_m)))
