"""Wind: a steady wind plus Dryden turbulence, vectorised over vehicles and seeded.

The turbulence is the low-altitude Dryden model of MIL-F-8785C (and MIL-HDBK-1797): with the
altitude h and the wind at 20 ft W20 in feet, ``σ_w = 0.1 W20``,
``σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4``, scale lengths ``L_w = h``,
``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``. Each component is the Dryden spectrum's
first-order (Gauss–Markov) form: an Ornstein–Uhlenbeck process with that σ and time constant
``L / V`` (V the mean wind speed, at least 1 m/s), exact discretisation. Components are along the
mean wind (u), across it (v) and vertical (w); h is clipped to 3..300 m. The steady wind blows
*from* ``from_deg`` (0 = from the North, 90 = from the East), like a weather report.
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray
FT_PER_M = 3.28084
MIN_ALT_M, MAX_ALT_M = 3.0, 300.0


def dryden_sigma_length(alt_m: Array, w20_m_s: float) -> tuple[Array, Array, Array, Array]:
    """(σ_uv, σ_w) in m/s and (L_uv, L_w) in m at altitudes ``alt_m`` (MIL-F-8785C)."""
    h = np.clip(alt_m, MIN_ALT_M, MAX_ALT_M) * FT_PER_M
    f = 0.177 + 0.000823 * h
    sw = 0.1 * w20_m_s * np.ones_like(h)
    return sw / f**0.4, sw, h / f**1.2 / FT_PER_M, h / FT_PER_M


class Wind:
    """Steady wind + turbulence for N vehicles. ``gust_m_s`` overrides σ_w (None: 0.1·speed)."""

    def __init__(self, n: int, speed_m_s: float, from_deg: float, seed: int,
                 gust_m_s: float | None = None) -> None:
        to = math.radians(from_deg) + math.pi
        self.mean = np.array([speed_m_s * math.cos(to), speed_m_s * math.sin(to), 0.0])
        self.u_dir = np.array([math.cos(to), math.sin(to)])
        self.speed = speed_m_s
        self.w20 = speed_m_s if gust_m_s is None else gust_m_s / 0.1
        self.state = np.zeros((n, 3))  # u, v, w gust components
        self.rng = np.random.default_rng(seed)

    @property
    def calm(self) -> bool:
        return self.speed <= 0.0 and self.w20 <= 0.0

    def step(self, alt_m: Array, dt: float) -> Array:
        """Advance the gusts by ``dt``; the wind velocity (N, 3) NED at every vehicle."""
        n = len(alt_m)
        if self.calm:
            return np.zeros((n, 3))
        s_uv, s_w, l_uv, l_w = dryden_sigma_length(alt_m, self.w20)
        v = max(self.speed, 1.0)
        sig = np.stack((s_uv, s_uv, s_w), axis=1)
        a = np.exp(-dt * v / np.stack((l_uv, l_uv, l_w), axis=1))
        self.state = self.state * a + sig * np.sqrt(1.0 - a * a) * self.rng.standard_normal((n, 3))
        u, w_ = self.state[:, 0], self.state[:, 1]
        c, s = self.u_dir
        out = np.empty((n, 3))
        out[:, 0] = self.mean[0] + u * c - w_ * s
        out[:, 1] = self.mean[1] + u * s + w_ * c
        out[:, 2] = self.state[:, 2]
        return out
