"""Fault injection: parsing, scheduling and the per-vehicle active fault set (pure).

Syntax (CLI ``--fault``, repeatable; TOML ``[[fault]]`` tables use the same keys)::

    vehicle=2 at=20 for=3 link=cut

* ``vehicle`` — the system id (1-based), or ``all``.
* ``at`` — seconds after the fleet became ready (default 0 = at once).
* ``for`` — duration in seconds; omitted = until the end of the run.
* exactly one effect:
  ``drop=F`` (drop a fraction F in [0, 1] of packets in both directions),
  ``latency=MS`` (delay every packet in both directions by MS milliseconds),
  ``link=cut`` (drop everything both ways), ``link=freeze`` (hold everything both ways and
  deliver it in a burst when the fault ends), ``telemetry=stop`` (no telemetry streams; the
  HEARTBEAT, command acks and parameter replies continue),
  ``jump=N,E,D`` (the position estimate jumps by N,E,D metres; the vehicle's own controller
  flies on the estimate, so a holding vehicle physically moves by -N,-E,-D),
  ``eph=M`` (the receiver's accuracy degrades: GPS_RAW_INT and ESTIMATOR_STATUS say eph M
  metres and epv :data:`EPV_PER_EPH` × M, with a plain 3D fix, and the estimate wanders as
  much: :func:`accuracy_error`, so a drone flying on it is really off where it thinks it is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

EFFECTS = ("drop", "latency", "link", "telemetry", "jump", "eph")
#: Under an ``eph`` fault the vertical accuracy reported is this many times the horizontal
#: (a GNSS receiver's vertical is the worse: its satellites are all above it).
EPV_PER_EPH = 1.5
GPS_FIX_3D = 3
#: Time constant of the estimate's error under an ``eph`` fault (a receiver's multipath and
#: satellite geometry change over seconds), and of its fading once the fault ends.
ACCURACY_ERROR_TAU_S = 5.0


class FaultSyntaxError(ValueError):
    """A fault specification that cannot be parsed (the user's fault)."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault. ``vehicle`` 0 means all vehicles; ``duration_s`` None = forever."""

    vehicle: int
    at_s: float
    effect: str
    value: Any
    duration_s: float | None = None

    def active(self, t_s: float) -> bool:
        """Whether the fault applies at time ``t_s`` (seconds since ready)."""
        if t_s < self.at_s:
            return False
        return self.duration_s is None or t_s < self.at_s + self.duration_s

    def applies_to(self, sysid: int) -> bool:
        return self.vehicle in (0, sysid)


def _num(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultSyntaxError(f"{key}={text!r}: not a number") from None
    if not math.isfinite(v):
        raise FaultSyntaxError(f"{key}={text!r}: not finite")
    return v


def from_mapping(d: dict[str, Any]) -> Fault:
    """Build a :class:`Fault` from a key → value mapping (a TOML table or parsed CLI words)."""
    known = {"vehicle", "at", "for", *EFFECTS}
    unknown = set(d) - known
    if unknown:
        raise FaultSyntaxError(f"unknown fault key(s): {', '.join(sorted(unknown))}")
    if "vehicle" not in d:
        raise FaultSyntaxError("fault needs vehicle=SYSID (1-based) or vehicle=all")
    vtext = str(d["vehicle"])
    if vtext == "all":
        vehicle = 0
    else:
        v = _num("vehicle", vtext)
        if v < 1 or v != int(v):
            raise FaultSyntaxError(f"vehicle={vtext!r}: use the 1-based system id or 'all'")
        vehicle = int(v)
    at = _num("at", str(d.get("at", 0)))
    if at < 0:
        raise FaultSyntaxError("at must be >= 0")
    dur = None
    if "for" in d:
        dur = _num("for", str(d["for"]))
        if dur <= 0:
            raise FaultSyntaxError("for must be > 0")
    effects = [k for k in EFFECTS if k in d]
    if len(effects) != 1:
        raise FaultSyntaxError(f"need exactly one effect of {', '.join(EFFECTS)}")
    eff = effects[0]
    raw = d[eff]
    value: Any
    if eff == "drop":
        value = _num(eff, str(raw))
        if not 0.0 <= value <= 1.0:
            raise FaultSyntaxError("drop must be in [0, 1]")
    elif eff == "latency":
        value = _num(eff, str(raw))
        if value < 0:
            raise FaultSyntaxError("latency must be >= 0 ms")
    elif eff == "link":
        value = str(raw)
        if value not in ("cut", "freeze"):
            raise FaultSyntaxError("link must be cut or freeze")
    elif eff == "telemetry":
        value = str(raw)
        if value != "stop":
            raise FaultSyntaxError("telemetry must be stop")
    elif eff == "eph":
        value = _num(eff, str(raw))
        if not 0.0 < value <= 1000.0:
            raise FaultSyntaxError("eph must be in (0, 1000] m")
    else:  # jump
        parts = list(raw) if isinstance(raw, list | tuple) else str(raw).split(",")
        if len(parts) != 3:
            raise FaultSyntaxError("jump needs N,E,D in metres")
        value = tuple(_num("jump", str(p)) for p in parts)
    return Fault(vehicle=vehicle, at_s=at, effect=eff, value=value, duration_s=dur)


def parse(spec: str) -> Fault:
    """Parse ``"vehicle=2 at=20 link=cut for=3"``."""
    d: dict[str, str] = {}
    for word in spec.replace(";", " ").split():
        key, sep, val = word.partition("=")
        if not sep or not val:
            raise FaultSyntaxError(f"{word!r}: expected key=value")
        if key in d:
            raise FaultSyntaxError(f"{key} given twice")
        d[key] = val
    return from_mapping(d)


@dataclass
class ActiveFaults:
    """The combined effect of the faults active on one vehicle at one instant."""

    drop: float = 0.0
    latency_s: float = 0.0
    cut: bool = False
    freeze: bool = False
    telemetry_stopped: bool = False
    jump: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eph_m: float | None = None  # the reported accuracy under an ``eph`` fault

    @property
    def any(self) -> bool:
        return self != ActiveFaults()


def combine(faults: list[Fault], sysid: int, t_s: float) -> ActiveFaults:
    """Combine every fault active for ``sysid`` at ``t_s`` (drops compound, jumps add up)."""
    out = ActiveFaults()
    keep = 1.0
    jn = je = jd = 0.0
    for f in faults:
        if not (f.applies_to(sysid) and f.active(t_s)):
            continue
        if f.effect == "drop":
            keep *= 1.0 - f.value
        elif f.effect == "latency":
            out.latency_s = max(out.latency_s, f.value / 1000.0)
        elif f.effect == "link":
            if f.value == "cut":
                out.cut = True
            else:
                out.freeze = True
        elif f.effect == "telemetry":
            out.telemetry_stopped = True
        elif f.effect == "jump":
            jn, je, jd = jn + f.value[0], je + f.value[1], jd + f.value[2]
        elif f.effect == "eph":
            out.eph_m = max(out.eph_m or 0.0, f.value)
    out.drop = 1.0 - keep
    out.jump = (jn, je, jd)
    return out


def accuracy(active: ActiveFaults, fix_type: int, eph_m: float, epv_m: float
             ) -> tuple[int, float, float]:
    """The fix type, eph and epv (m) a receiver reporting these reports under ``active``."""
    if active.eph_m is None:
        return fix_type, eph_m, epv_m
    return GPS_FIX_3D, active.eph_m, EPV_PER_EPH * active.eph_m


def accuracy_error(err_ned_m: tuple[float, float, float], active: ActiveFaults, dt_s: float,
                   gauss: Any) -> tuple[float, float, float]:
    """The estimate's error after ``dt_s`` more seconds: per axis a Gauss–Markov process
    (:data:`ACCURACY_ERROR_TAU_S`) whose σ is what an ``eph`` fault reports — eph/√2 on each
    horizontal axis (eph is the horizontal error's σ), epv down — and which fades to zero once
    no such fault is active. ``gauss(mu, sigma)``: the vehicle's seeded normal draws."""
    if active.eph_m is None and err_ned_m == (0.0, 0.0, 0.0):
        return err_ned_m
    eph = active.eph_m or 0.0
    sigmas = (eph / math.sqrt(2.0), eph / math.sqrt(2.0), EPV_PER_EPH * eph)
    a = math.exp(-max(dt_s, 0.0) / ACCURACY_ERROR_TAU_S)
    k = math.sqrt(1.0 - a * a)
    n, e, d = (a * x + (gauss(0.0, s * k) if s > 0.0 else 0.0)
               for x, s in zip(err_ned_m, sigmas, strict=True))
    if active.eph_m is None and max(abs(n), abs(e), abs(d)) < 1e-3:
        return (0.0, 0.0, 0.0)  # faded: the estimate is plain again
    return (n, e, d)


def transitions(faults: list[Fault]) -> list[float]:
    """Sorted times at which the active set may change (starts and ends of faults)."""
    ts: set[float] = set()
    for f in faults:
        ts.add(f.at_s)
        if f.duration_s is not None:
            ts.add(f.at_s + f.duration_s)
    return sorted(ts)
