"""Position accuracy in flight: the positioning rule kept in the air.

The formation's spacing was chosen for an accuracy (:mod:`companion.law.safety`: the closest
two of ``swarm.drones`` on the curve keep ``safety.min_separation_m`` with each off by up to
:data:`~companion.law.safety.ACCURACY_SIGMAS` × its reported accuracy; ``companion preflight``
checks it before take-off). In the air:

- a drone whose own reported accuracy (the larger of eph and epv) is worse than that for
  :data:`DEGRADED_AFTER_S` **holds** (PX4 Hold: everyone who hears it holds too, it is out of
  formation, an obstacle) and **then leaves** by the transit layers to land
  (air_hold.py's :class:`~companion.drone.air_hold.AirHold`, ``HoldWhy.ACCURACY``): its
  position may be wrong by more than the spacing has room for. Its accuracy coming back does
  not bring it back; the operator's ``start`` does (and holds it again if still degraded);
- every other drone keeps its separation guard that much further from a drone whose
  announced accuracy is past the rule (:func:`clearances`): the guard's distance from it is
  ``safety.separation_guard_m`` plus its uncertainty. Within the rule the spacing already
  holds the uncertainty of two drones, and the guard keeps its distance as configured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.law.safety import uncertainty_m
from companion.link.autopilot.protocol import AutopilotStatus, Vec3
from companion.link.swarm.store import Received
from companion.link.swarm.wire import UNKNOWN_F

#: A reported accuracy past the rule this long (s) is a degraded one (one odd report is not;
#: PX4 sends GPS_RAW_INT at 1–10 Hz).
DEGRADED_AFTER_S = 1.0


def _accuracy_m(eph_m: float, epv_m: float) -> float:
    """The larger of the known accuracies (NaN: none known)."""
    known = [a for a in (eph_m, epv_m) if math.isfinite(a) and a >= 0.0]
    return max(known) if known else math.nan


@dataclass
class AccuracyWatch:
    """Whether this drone's own accuracy is past ``need_m`` (the rule's; ``inf``: any will
    do) for :data:`DEGRADED_AFTER_S`."""

    need_m: float
    past_since_s: float | None = None
    degraded: bool = False

    def check(self, status: AutopilotStatus, now_s: float) -> tuple[bool, str | None]:
        """Degraded now, and a note when that changes. An accuracy not reported is none to
        judge: it neither degrades nor restores."""
        acc = _accuracy_m(status.eph_m, status.epv_m)
        if math.isnan(acc):
            return self.degraded, None
        if acc <= self.need_m:
            self.past_since_s = None
            if self.degraded:
                self.degraded = False
                return False, (f"position accuracy {acc:.3f} m is within the "
                               f"{self.need_m:.3f} m the spacing needs again")
            return False, None
        if self.past_since_s is None:
            self.past_since_s = now_s
        if not self.degraded and now_s - self.past_since_s >= DEGRADED_AFTER_S:
            self.degraded = True
            return True, (f"position accuracy degraded: eph {status.eph_m:.2f} m, epv "
                          f"{status.epv_m:.2f} m, past the {self.need_m:.3f} m the spacing "
                          "needs: holding, then leaving to land")
        return self.degraded, None


def wire_accuracy(status: AutopilotStatus) -> tuple[float, float]:
    """``(eph, epv)`` for the state message: m, or :data:`UNKNOWN_F` when not reported."""
    return tuple(a if math.isfinite(a) and a >= 0.0 else UNKNOWN_F  # type: ignore[return-value]
                 for a in (status.eph_m, status.epv_m))


def clearances(others: dict[int, Received], need_m: float) -> dict[Vec3, float]:
    """The extra guard distance (m) of each other drone whose announced accuracy is past
    ``need_m``: its uncertainty (:func:`~companion.law.safety.uncertainty_m`), by its
    announced position (the very tuple the guard's crowd holds)."""
    out: dict[Vec3, float] = {}
    for rx in others.values():
        s = rx.state
        if not (s.eph_m > need_m or s.epv_m > need_m):  # (NaN, unknown: not past it either)
            continue
        acc = _accuracy_m(s.eph_m, s.epv_m)
        if acc > need_m:
            out[s.pos_ned_m] = uncertainty_m(acc, acc)
    return out
