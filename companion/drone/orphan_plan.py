"""What a drone's own PX4 does when its companion dies — read from the vehicle, announced in
its state, and how the others plan its orphan by it.

Each companion reads its PX4's ``COM_OBL_RC_ACT`` (the offboard-loss action), ``COM_OF_LOSS_T``
(how long PX4 flies the last setpoint first) and ``MPC_LAND_SPEED`` at preflight and sends them
in every state (``AgentState.obl_action``, ``obl_loss_s``, ``land_speed_m_s``; 255 / −1
unknown). A drone lost in the air is then planned by what *its* vehicle will do, never by a
config that may disagree:

- **Land** (4): its column down to the ground is in the way until it must be down —
  ``COM_OF_LOSS_T`` + its height / ``MPC_LAND_SPEED`` + :data:`DOWN_MARGIN_S` — then the
  formation flies on as N − 1 around the empty slot;
- **Hold** (5), and Position (0), Altitude (1) and Manual (2), which without a pilot on the
  sticks hover or drift where they are: an obstacle where it hovers, for as long as it may —
  never flown through; the formation holds around it, and after ``safety.orphan_timeout_s``
  (time to come back) the swarm lands around it;
- **Return** (3): PX4 climbs to ``RTL_RETURN_ALT`` and flies home on a path nobody here can
  see: as Hold (an obstacle, the swarm lands), its column too, since it comes down at home;
- **Terminate** (6) and **Disarm** (7): it falls where it is: its column down until it must be
  down (free fall from its height, after ``COM_OF_LOSS_T``), then the formation flies on;
- **unknown** (not read, or an older companion): as Hold — a drone that does not know what
  another will do treats it as the worst case.

``safety.orphan_action``, when set, is a bound the vehicle must satisfy: preflight fails when
``COM_OBL_RC_ACT`` contradicts it (checklist/px4_lines.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

from companion.link.swarm.wire import UNKNOWN_F, UNKNOWN_U8, AgentState

#: Added to the time a landing orphan must take to be down (PX4's land detector, a slow
#: descent near the ground).
DOWN_MARGIN_S = 5.0
GRAVITY_M_S2 = 9.81
#: Without a reported MPC_LAND_SPEED: PX4's default, m/s.
DEFAULT_LAND_SPEED_M_S = 0.7
#: Without a reported COM_OF_LOSS_T: PX4's default, s.
DEFAULT_LOSS_S = 1.0
PARAMS = ("COM_OBL_RC_ACT", "COM_OF_LOSS_T", "MPC_LAND_SPEED")


class OrphanPlan(Enum):
    """What an orphan's PX4 does with it."""

    HOLD = "hold"  # hovers where it is (or drifts, or flies a path nobody sees): an obstacle
    LAND = "land"  # comes straight down where it is
    FALL = "fall"  # terminate or disarm: falls where it is

    @property
    def descends(self) -> bool:
        return self is not OrphanPlan.HOLD


_BY_ACTION = {0: OrphanPlan.HOLD, 1: OrphanPlan.HOLD, 2: OrphanPlan.HOLD, 3: OrphanPlan.HOLD,
              4: OrphanPlan.LAND, 5: OrphanPlan.HOLD, 6: OrphanPlan.FALL, 7: OrphanPlan.FALL}


def plan_of(obl_action: int) -> OrphanPlan:
    """The plan for PX4's ``COM_OBL_RC_ACT`` value (unknown: :attr:`OrphanPlan.HOLD`)."""
    return _BY_ACTION.get(obl_action, OrphanPlan.HOLD)


@dataclass(frozen=True)
class VehicleFacts:
    """This drone's own PX4 parameters that the others need (unknown: 255 / −1)."""

    obl_action: int = UNKNOWN_U8
    obl_loss_s: float = UNKNOWN_F
    land_speed_m_s: float = UNKNOWN_F

    @classmethod
    def of(cls, params: Mapping[str, float]) -> VehicleFacts:
        act = params.get("COM_OBL_RC_ACT")
        loss, speed = params.get("COM_OF_LOSS_T"), params.get("MPC_LAND_SPEED")
        ok_act = act is not None and math.isfinite(act) and int(act) in _BY_ACTION
        return cls(int(act) if ok_act and act is not None else UNKNOWN_U8,
                   _bounded(loss, 0.0, 600.0), _bounded(speed, 0.05, 20.0))

    @property
    def plan(self) -> OrphanPlan:
        return plan_of(self.obl_action)


def _bounded(x: float | None, lo: float, hi: float) -> float:
    return float(x) if x is not None and math.isfinite(x) and lo <= x <= hi else UNKNOWN_F


def down_after_s(state: AgentState) -> float | None:
    """How long after its companion went quiet the orphan that sent ``state`` must be on the
    ground (``None``: its vehicle may hover on)."""
    plan = plan_of(state.obl_action)
    if not plan.descends:
        return None
    loss = state.obl_loss_s if state.obl_loss_s >= 0.0 else DEFAULT_LOSS_S
    height = max(0.0, -state.pos_ned_m[2]) if math.isfinite(state.pos_ned_m[2]) else 100.0
    if plan is OrphanPlan.FALL:
        return loss + math.sqrt(2.0 * height / GRAVITY_M_S2) + DOWN_MARGIN_S
    speed = state.land_speed_m_s if state.land_speed_m_s > 0.0 else DEFAULT_LAND_SPEED_M_S
    return loss + height / speed + DOWN_MARGIN_S
