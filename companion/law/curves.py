"""The curve family: a circle of radius ``r`` twisted about its x axis (see math.md).

Every curve is ``C(φ) = q(φ) * [0, r cos φ, r sin φ, 0] * conj(q(φ))`` with
``q(φ) = [a(φ), b(φ), 0, 0]``: a twist by θ(φ) about x, scaled by ``S = a² + b²``. With
``A = a² − b² = S cos θ`` and ``B = 2ab = S sin θ`` the closed form is

    C(φ) = r · (S cos φ,  A sin φ,  B sin φ)        (curve frame, metres)

Each curve has two implementations that tests hold equal: ``twist_quat`` (the table of a, b,
used through real quaternion twisting) and ``jets`` (closed forms with exact first and second
derivatives in φ, used by the controller). Derivatives are carried as *jets*
``(f, df/dφ, d²f/dφ²)`` so the product and chain rules are written once.

All curves here have sin θ ≥ 0, so on the curve ``sign(sin φ)`` is the side of the yz plane
the point lies on; :meth:`Curve.phase` uses that to invert the embedding.

numpy is imported only where arrays are made (the tables, ``points``, ``derivatives``): one
drone's tick and its load-time checks work on floats (companion.law.safety), and the run path
never imports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple, TypeAlias

from companion.law.ops import SCALAR, Num, Ops, array_ops, ops_for

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

Jet: TypeAlias = tuple[Num, Num, Num]
"""A value with its first and second derivative in φ."""


def jmul(a: Jet, b: Jet) -> Jet:
    """Product rule."""
    return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2])


def jsquare(a: Jet) -> Jet:
    """Product rule for ``a · a``."""
    d = a[0] * a[1]
    return (a[0] * a[0], d + d, 2.0 * (a[1] * a[1] + a[0] * a[2]))


def jscale(a: Jet, k: float) -> Jet:
    return (a[0] * k, a[1] * k, a[2] * k)


def jcompose(f: Num, df: Num, d2f: Num, u: Jet) -> Jet:
    """Chain rule for ``f(u(φ))`` given ``f, f', f''`` evaluated at ``u``."""
    return (f, df * u[1], d2f * u[1] * u[1] + df * u[2])


def jsqrt(u: Jet, xp: Ops) -> Jet:
    """``√u``: ``(√u)′ = u′ / 2√u`` and ``(√u)″ = (u″ − 2·(√u)′²) / 2√u``."""
    root = xp.sqrt(u[0])
    half_inv = 0.5 / root
    d1 = u[1] * half_inv
    return (root, d1, (u[2] - 2.0 * (d1 * d1)) * half_inv)


def jrecip(u: Jet) -> Jet:
    inv = 1.0 / u[0]
    return jcompose(inv, -inv * inv, 2.0 * inv * inv * inv, u)


def jplus(u: Jet, k: float) -> Jet:
    return (u[0] + k, u[1], u[2])


def lap(samples: int, span_rad: float = 2.0 * math.pi) -> list[float]:
    """``samples`` phases evenly over ``span_rad`` from 0, the end excluded (as numpy's
    ``linspace(0, span_rad, samples, endpoint=False)``)."""
    step = span_rad / samples
    return [k * step for k in range(samples)]


class Trig(NamedTuple):
    """cos φ, sin φ and s·|s| as jets, computed once per evaluation."""

    c: Jet
    s: Jet
    s_abs_s: Jet  # sin φ · |sin φ|: C¹, its second derivative jumps at sin φ = 0

    @staticmethod
    def of(phi: Num, xp: Ops) -> Trig:
        return Trig.from_cs(xp.cos(phi), xp.sin(phi), xp)

    @staticmethod
    def from_cs(c: Num, s: Num, xp: Ops) -> Trig:
        """From cos φ and sin φ already known (the phase computes them without trigonometry)."""
        neg_s = -s
        abs_s = xp.fabs(s)
        # d²(s·|s|)/dφ² = 2·sign(s)·(c² − s²)
        return Trig((c, neg_s, -c), (s, c, neg_s),
                    (s * abs_s, 2.0 * abs_s * c, 2.0 * xp.sign(s) * (c * c - s * s)))


# Per-curve closed forms: the jets of (X, Y, Z)/r, and the twist values (S, A, B) from cos φ and
# sin φ alone (the phase uses those without any trigonometry).
ShapeFn: TypeAlias = Callable[[Trig, Ops], tuple[Jet, Jet, Jet]]
TwistFn: TypeAlias = Callable[[Num, Num, Ops], tuple[Num, Num, Num]]
if TYPE_CHECKING:
    FArray: TypeAlias = NDArray[np.float64]
    TableFn: TypeAlias = Callable[[FArray], tuple[FArray, FArray]]


def _circle(t: Trig, xp: Ops) -> tuple[Jet, Jet, Jet]:
    zero = 0.0 * t.c[0]
    return t.c, t.s, (zero, zero, zero)


def _circle_twist(c: Num, s: Num, xp: Ops) -> tuple[Num, Num, Num]:
    return 1.0, 1.0, 0.0  # constants broadcast against arrays


def _dumbbell(t: Trig, xp: Ops) -> tuple[Jet, Jet, Jet]:
    c2 = jsquare(t.c)
    root = jsqrt(jplus(c2, 1.0), xp)  # √(1 + cos²φ);  B = √(1 − cos⁴φ) = |sin φ|·√(1 + cos²φ)
    return t.c, jmul(t.s, c2), jmul(t.s_abs_s, root)


def _dumbbell_twist(c: Num, s: Num, xp: Ops) -> tuple[Num, Num, Num]:
    c2 = c * c
    return 1.0, c2, xp.fabs(s) * xp.sqrt(1.0 + c2)


def _gerono(t: Trig, xp: Ops) -> tuple[Jet, Jet, Jet]:
    return t.c, jmul(t.s, t.c), t.s_abs_s


def _gerono_twist(c: Num, s: Num, xp: Ops) -> tuple[Num, Num, Num]:
    return 1.0, c, xp.fabs(s)


def _bernoulli(t: Trig, xp: Ops) -> tuple[Jet, Jet, Jet]:
    scale = jrecip(jplus(jsquare(t.s), 1.0))  # S = 1 / (1 + sin²φ)
    x = jmul(scale, t.c)
    return x, jmul(x, t.s), jmul(scale, t.s_abs_s)


def _bernoulli_twist(c: Num, s: Num, xp: Ops) -> tuple[Num, Num, Num]:
    scale = 1.0 / (1.0 + s * s)
    return scale, c * scale, xp.fabs(s) * scale


def _gerono_full_twist(t: Trig, xp: Ops) -> tuple[Jet, Jet, Jet]:
    """θ = φ: NOT injective (φ = π/2 and 3π/2 meet). Kept to prove the safety check refuses it."""
    return t.c, jmul(t.s, t.c), jmul(t.s, t.s)


def _full_twist_twist(c: Num, s: Num, xp: Ops) -> tuple[Num, Num, Num]:
    return 1.0, c, s


def _sq(x: NDArray[np.float64]) -> NDArray[np.float64]:
    import numpy as np

    return np.sqrt(np.maximum(x, 0.0))


def _table_circle(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import numpy as np

    return np.ones_like(phi), np.zeros_like(phi)


def _table_dumbbell(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import numpy as np

    c2 = np.cos(phi) ** 2
    return -_sq((1.0 + c2) / 2.0), -_sq((1.0 - c2) / 2.0)


def _table_bernoulli(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import numpy as np

    c, s = np.cos(phi), np.sin(phi)
    d = 2.0 * np.sqrt(1.0 + s * s)
    return -math.sqrt(2.0) * _sq(1.0 + c) / d, -math.sqrt(2.0) * _sq(1.0 - c) / d


def _table_gerono(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import numpy as np

    c = np.cos(phi)
    return _sq((1.0 + c) / 2.0), _sq((1.0 - c) / 2.0)


def _table_full_twist(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import numpy as np

    return np.cos(phi / 2.0), np.sin(phi / 2.0)


@dataclass(frozen=True)
class Curve:
    """One closed curve of the family, of radius ``radius_m``, in its own frame.

    ``phase`` inverts the embedding: for a point ``p`` (curve frame) it returns the polar angle
    of its virtual agent, ``atan2(σ·ρ, p_x)`` with ``ρ = √(p_y² + p_z²)`` (the twist keeps
    ``p_x`` and ``ρ``) and σ the side of the plane that splits the two half-curves
    (``sin φ > 0`` lies at yz angle θ(φ) ∈ [θ_min, θ_max]; the plane is at their midpoint
    ``separator_rad`` + π/2). math.md's ``σ = sign(p_z)`` is the case ``separator_rad = π/2``
    (Gerono, Bernoulli); the circle needs 0, the dumbbell π/4, and with them
    ``phase(C(φ)) = φ`` holds for every curve, also for points off the curve near ``z = 0``.
    """

    name: str
    radius_m: float
    shape: ShapeFn = field(repr=False)
    twist: TwistFn = field(repr=False)
    table: TableFn = field(repr=False)
    separator_rad: float = 0.0
    _sep_cos: float = field(init=False, repr=False, default=1.0)
    _sep_sin: float = field(init=False, repr=False, default=0.0)

    def __post_init__(self) -> None:
        if not (self.radius_m > 0.0 and math.isfinite(self.radius_m)):
            raise ValueError(f"radius must be a positive number of metres, got {self.radius_m}")
        object.__setattr__(self, "_sep_cos", math.cos(self.separator_rad))
        object.__setattr__(self, "_sep_sin", math.sin(self.separator_rad))

    # --- the quaternion definition (the paper's route) ------------------------------------
    def twist_quat(self, phi_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """``q(φ) = [a(φ), b(φ), 0, 0]``, shape ``(..., 4)``."""
        import numpy as np

        phi = np.asarray(phi_rad, dtype=np.float64)
        a, b = self.table(phi)
        z = np.zeros_like(phi)
        return np.stack([a, b, z, z], axis=-1)

    def point_by_twist(self, phi_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """``C(φ)`` by twisting the circle point with ``q(φ)``; shape ``(..., 3)``."""
        import numpy as np

        from companion.law import quat

        phi = np.asarray(phi_rad, dtype=np.float64)
        circle = np.stack([self.radius_m * np.cos(phi), self.radius_m * np.sin(phi), 0 * phi], -1)
        return quat.twist(self.twist_quat(phi), circle)

    # --- closed forms with derivatives (the controller's route) ---------------------------
    def jets(self, phi_rad: Num, xp: Ops | None = None) -> tuple[Jet, Jet, Jet, Trig]:
        """Jets of ``x, y, z`` of ``C`` (metres, m/rad, m/rad²), and the trig of φ."""
        xp = xp or ops_for(phi_rad)
        return self._jets(Trig.of(phi_rad, xp), xp)

    def jets_cs(self, cos_phi: Num, sin_phi: Num, xp: Ops) -> tuple[Jet, Jet, Jet, Trig]:
        """:meth:`jets` from cos φ and sin φ (as :meth:`phase_trig` returns them)."""
        return self._jets(Trig.from_cs(cos_phi, sin_phi, xp), xp)

    def _jets(self, trig: Trig, xp: Ops) -> tuple[Jet, Jet, Jet, Trig]:
        jx, jy, jz = self.shape(trig, xp)
        r = self.radius_m
        return jscale(jx, r), jscale(jy, r), jscale(jz, r), trig

    def point(self, phi_rad: float) -> tuple[float, float, float]:
        """``C(φ)`` from the closed form for one phase (floats)."""
        jx, jy, jz, _ = self._jets(Trig.of(phi_rad, SCALAR), SCALAR)
        return jx[0], jy[0], jz[0]

    def points(self, phi_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """``C(φ)`` from the closed form for an array of phases; shape ``(..., 3)``."""
        import numpy as np

        jx, jy, jz, _ = self.jets(np.asarray(phi_rad, dtype=np.float64), array_ops())
        return np.stack(np.broadcast_arrays(jx[0], jy[0], jz[0]), axis=-1)

    def derivatives(
        self, phi_rad: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(C, C′, C″)`` for an array of phases, each of shape ``(..., 3)``."""
        import numpy as np

        jx, jy, jz, _ = self.jets(np.asarray(phi_rad, dtype=np.float64), array_ops())
        return tuple(  # type: ignore[return-value]
            np.stack(np.broadcast_arrays(jx[k], jy[k], jz[k]), axis=-1) for k in range(3)
        )

    # --- the embedding's inverse ----------------------------------------------------------
    def phase(self, x: Num, y: Num, z: Num, xp: Ops | None = None) -> Num:
        """Phase in ``(−π, π]`` of the virtual agent of the curve-frame point ``(x, y, z)``.

        The closed form ``φ₀ = atan2(σ·ρ, x)`` is exact on the curve, but off it ``ρ`` mixes in
        the error across the curve: near the ends (ρ → 0) a few centimetres of height error
        make φ₀ jump and run backwards. One step of the paper's fixed point removes that: untwist
        by θ(φ₀) and take the polar angle, ``φ = atan2(y·A + z·B, x·S)`` (exact on the curve,
        a contraction off it); cos φ₀ and sin φ₀ come from the same x, ρ without trigonometry.
        """
        return self.phase_trig(x, y, z, xp)[0]

    def phase_trig(self, x: Num, y: Num, z: Num, xp: Ops | None = None) -> tuple[Num, Num, Num]:
        """``(φ, cos φ, sin φ)`` of :meth:`phase`; the cosine and sine come without trig."""
        xp = xp or ops_for(x)
        rho2 = y * y + z * z
        rho = xp.sqrt(rho2)
        side = xp.sign(y * self._sep_cos + z * self._sep_sin)
        h = xp.maximum(xp.sqrt(x * x + rho2), 1e-12)
        s_, a, b = self.twist(x / h, side * rho / h, xp)
        num, den = y * a + z * b, x * s_
        n = xp.sqrt(num * num + den * den)
        ok = n > 1e-12  # the curve frame's origin itself has no phase: call it 0
        safe = xp.where(ok, n, 1.0)
        return xp.atan2(num, den), xp.where(ok, den / safe, 1.0), num / safe


_SHAPES: dict[str, tuple[ShapeFn, TwistFn, TableFn, float]] = {
    "circle": (_circle, _circle_twist, _table_circle, 0.0),
    "dumbbell": (_dumbbell, _dumbbell_twist, _table_dumbbell, math.pi / 4.0),
    "bernoulli": (_bernoulli, _bernoulli_twist, _table_bernoulli, math.pi / 2.0),
    "gerono": (_gerono, _gerono_twist, _table_gerono, math.pi / 2.0),
}
CURVE_NAMES: tuple[str, ...] = tuple(_SHAPES)


def make_curve(name: str, radius_m: float) -> Curve:
    """The named curve (one of :data:`CURVE_NAMES`) with radius ``radius_m``."""
    try:
        shape, twist, table, sep = _SHAPES[name]
    except KeyError:
        choices = ", ".join(CURVE_NAMES)
        raise ValueError(f"unknown curve {name!r}; choose one of {choices}") from None
    return Curve(name=name, radius_m=radius_m, shape=shape, twist=twist, table=table,
                 separator_rad=sep)


def gerono_full_twist(radius_m: float) -> Curve:
    """The Gerono twist with θ = φ: a self-intersecting curve the safety check must refuse."""
    return Curve(name="gerono-full-twist", radius_m=radius_m, shape=_gerono_full_twist,
                 twist=_full_twist_twist,
                 table=_table_full_twist, separator_rad=math.pi / 2)
