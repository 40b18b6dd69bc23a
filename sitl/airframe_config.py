"""The SITL config's ``[airframe]`` table: the multirotor model's airframe and disturbances.

Keys (all optional; TOML), see docs/airframe.md:

``preset``             airframe, ``sih_quadx`` (default) or ``qdrone`` (``sitl.airframe.presets``)
``wind_from_deg``      direction the steady wind (``wind_m_s``) blows from, 0 = North
``gust_m_s``           turbulence σ_w, m/s (default: MIL-F-8785C's 0.1 × wind speed)
``downwash``           the rotor-wake push on a vehicle below another (default true)
``hover_thrust_error`` σ of each vehicle's hover-thrust-estimate error, a fraction (0.03)
``battery_sag``        thrust falls with the battery's voltage (default true)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .airframe.presets import PRESETS

MODELS = ("point", "multirotor")
#: the multirotor's physics rate unless physics_hz is given (one engine step per fleet tick)
MULTIROTOR_PHYSICS_HZ = 250.0
SENSING = ("mocap", "rtk", "gps")


@dataclass(frozen=True)
class AirframeConfig:
    preset: str = "sih_quadx"
    wind_from_deg: float = 0.0
    gust_m_s: float | None = None
    downwash: bool = True
    hover_thrust_error: float = 0.03
    battery_sag: bool = True


_TYPES: dict[str, type] = {"preset": str, "wind_from_deg": float, "gust_m_s": float,
                           "downwash": bool, "hover_thrust_error": float, "battery_sag": bool}


def from_table(table: Any, where: str) -> tuple[AirframeConfig, list[tuple[str, str]]]:
    """``[airframe]`` → config and its problems (``airframe.KEY: message``)."""
    problems: list[tuple[str, str]] = []
    if not isinstance(table, dict):
        return AirframeConfig(), [("airframe", f"must be a table in {where}")]
    kw: dict[str, Any] = {}
    for k, v in table.items():
        want = _TYPES.get(k)
        if want is None:
            problems.append((f"airframe.{k}", f"unknown key in {where}"))
        elif want is float and isinstance(v, int | float) and not isinstance(v, bool):
            kw[k] = float(v)
        elif type(v) is not want:
            problems.append((f"airframe.{k}", f"expected {want.__name__}, got {type(v).__name__}"))
        else:
            kw[k] = v
    return AirframeConfig(**kw), problems


def problems_of(model: str, sensing: str | None, wind_m_s: float,
                af: AirframeConfig) -> list[tuple[str, str]]:
    p: list[tuple[str, str]] = []
    if model not in MODELS:
        p.append(("model", f"must be one of {', '.join(MODELS)}, got {model!r}"))
    if sensing is not None and sensing not in SENSING:
        p.append(("sensing", f"must be one of {', '.join(SENSING)}, got {sensing!r}"))
    if not (math.isfinite(wind_m_s) and 0.0 <= wind_m_s <= 20.0):
        p.append(("wind_m_s", f"must be 0..20 m/s, got {wind_m_s}"))
    elif wind_m_s > 0.0 and model != "multirotor":
        p.append(("wind_m_s", "a steady wind needs model = multirotor (the point model has "
                              "no drag; its gusts are wind_m_s2)"))
    if af.preset not in PRESETS:
        p.append(("airframe.preset", f"must be one of {', '.join(PRESETS)}, got {af.preset!r}"))
    if af.gust_m_s is not None and not (math.isfinite(af.gust_m_s) and 0 <= af.gust_m_s <= 10):
        p.append(("airframe.gust_m_s", f"must be 0..10 m/s, got {af.gust_m_s}"))
    if not (math.isfinite(af.hover_thrust_error) and 0.0 <= af.hover_thrust_error <= 0.3):
        p.append(("airframe.hover_thrust_error", f"must be 0..0.3, got {af.hover_thrust_error}"))
    if not math.isfinite(af.wind_from_deg):
        p.append(("airframe.wind_from_deg", "must be finite"))
    return p
