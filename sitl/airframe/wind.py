"""Wind: a steady wind plus Dryden turbulence, vectorised over vehicles and seeded.

The turbulence is the low-altitude Dryden model of MIL-F-8785C (and MIL-HDBK-1797): with the
altitude h and the wind at 20 ft W20 in feet, ``σ_w = 0.1 W20``,
``σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4``, scale lengths ``L_w = h``,
``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``. Each component is the Dryden spectrum's
first-order (Gauss–Markov) form: an Ornstein–Uhlenbeck process with that σ and time constant
``L / V`` (V the mean wind speed, at least 1 m/s), exact discretisation. Components are along the
mean wind (u), across it (v) and vertical (w); h is clipped to 3..300 m. The steady wind blows
*from* ``from_deg`` (0 = from the North, 90 = from the East), like a weather report.

The gusts are one field of air, not one per vehicle: the Dryden spectra are spatial (the time
constant ``L / V`` is the field carried past at the mean wind), so two vehicles a distance d
apart feel gusts correlated by ``exp(−d / L)`` per component (the exponential correlation
behind the first-order form), ``L`` the fleet's mean scale length. Drawn independently,
neighbours 2.5 m apart in a 23 m eddy would be pushed apart and together by √2 σ; in one field
they are pushed nearly as one (0.45 σ apart).
"""

from __future__ import annotations

import math

import numpy as np

Array = np.ndarray
FT_PER_M = 3.28084
MIN_ALT_M, MAX_ALT_M = 3.0, 300.0
#: how often the vehicles' gust correlation is refactored (they move centimetres meanwhile)
FACTORS_EVERY_S = 0.1


def dryden_sigma_length(alt_m: Array, w20_m_s: float) -> tuple[Array, Array, Array, Array]:
    """(σ_uv, σ_w) in m/s and (L_uv, L_w) in m at altitudes ``alt_m`` (MIL-F-8785C)."""
    h = np.clip(alt_m, MIN_ALT_M, MAX_ALT_M) * FT_PER_M
    f = 0.177 + 0.000823 * h
    sw = 0.1 * w20_m_s * np.ones_like(h)
    return sw / f**0.4, sw, h / f**1.2 / FT_PER_M, h / FT_PER_M


def _sqrt_psd(corr: Array) -> Array:
    """A factor F with F Fᵀ = ``corr``: Cholesky, or (vehicles nearly on top of one another,
    the matrix singular to rounding) the eigen-decomposition with its negatives cut to 0."""
    try:
        return np.asarray(np.linalg.cholesky(corr + 1e-9 * np.eye(len(corr))))
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(corr)
        return np.asarray(v * np.sqrt(np.clip(w, 0.0, None)))


def correlation_factors(pos: Array, scales_m: tuple[float, ...]) -> list[Array]:
    """Per scale k a factor F with F Fᵀ the vehicles' correlation
    ``exp(−|pos_i − pos_j| / scales_m[k])`` (a positive-definite kernel in 3D)."""
    d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2))
    factors: dict[float, Array] = {}
    for scale in scales_m:
        if scale not in factors:
            factors[scale] = _sqrt_psd(np.exp(-d / max(scale, 1e-6)))
    return [factors[scale] for scale in scales_m]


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
        self._factors: list[Array] = []
        self._factors_age_s = math.inf

    @property
    def calm(self) -> bool:
        return self.speed <= 0.0 and self.w20 <= 0.0

    def step(self, pos_ned: Array, dt: float) -> Array:
        """Advance the gusts by ``dt``; the wind velocity (N, 3) NED at every vehicle, the
        vehicles at ``pos_ned`` (N, 3), one frame for all."""
        n = len(pos_ned)
        if self.calm:
            return np.zeros((n, 3))
        s_uv, s_w, l_uv, l_w = dryden_sigma_length(-pos_ned[:, 2], self.w20)
        v = max(self.speed, 1.0)
        sig = np.stack((s_uv, s_uv, s_w), axis=1)
        a = np.exp(-dt * v / np.stack((l_uv, l_uv, l_w), axis=1))
        self._factors_age_s += dt
        if self._factors_age_s >= FACTORS_EVERY_S:
            l_mean = float(l_uv.mean())
            self._factors = correlation_factors(pos_ned, (l_mean, l_mean, float(l_w.mean())))
            self._factors_age_s = 0.0
        xi = self.rng.standard_normal((n, 3))
        for k, f in enumerate(self._factors):
            xi[:, k] = f @ xi[:, k]
        self.state = self.state * a + sig * np.sqrt(1.0 - a * a) * xi
        u, w_ = self.state[:, 0], self.state[:, 1]
        c, s = self.u_dir
        out = np.empty((n, 3))
        out[:, 0] = self.mean[0] + u * c - w_ * s
        out[:, 1] = self.mean[1] + u * s + w_ * c
        out[:, 2] = self.state[:, 2]
        return out
