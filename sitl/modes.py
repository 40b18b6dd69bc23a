"""A PX4-like mode machine for one vehicle, pure (no I/O, no clock).

The transition table is data: ``TRANSITIONS[(state, input)] -> next state``. Some inputs carry
guards (``GUARDS[input]``): predicates over a :class:`Context` snapshot (landed, healthy,
setpoints streaming). :func:`step` returns a :class:`Outcome`; an input that is not in the
table for the current state, or whose guard fails, is *refused* with a human-readable reason
and the state does not change. :func:`step` never raises for any ``(State, Input, Context)``.

PX4 behaviour mirrored here:

* arm is refused in the air and when pre-arm checks fail; disarm is refused in the air unless
  forced (MAVSDK ``kill``/``arm_force`` use param2 = 21196);
* OFFBOARD is accepted only while setpoints stream (> 2 Hz); the offboard-loss failsafe goes
  to HOLD or LAND (COM_OBL_RC_ACT) — two inputs, so the table stays plain data;
* LAND and RTL end with an automatic disarm at touchdown; HOLD/OFFBOARD on the ground disarm
  automatically after a while (COM_DISARM_LAND / COM_DISARM_PRFLT, decided by the vehicle).
"""

from __future__ import annotations

import enum
import os
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink


class State(enum.Enum):
    """Vehicle state. Every state except DISARMED is armed."""

    DISARMED = "DISARMED"
    HOLD = "HOLD"  # AUTO.LOITER; also the mode of an armed vehicle sitting on the ground
    TAKEOFF = "TAKEOFF"
    OFFBOARD = "OFFBOARD"
    LAND = "LAND"
    RTL = "RTL"


class Input(enum.Enum):
    """Inputs: commands from a ground station / companion, and vehicle events."""

    ARM = "ARM"
    DISARM = "DISARM"
    FORCE_DISARM = "FORCE_DISARM"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    OFFBOARD = "OFFBOARD"
    LAND = "LAND"
    RTL = "RTL"
    # events raised by the vehicle itself
    TAKEOFF_DONE = "TAKEOFF_DONE"
    TOUCHDOWN = "TOUCHDOWN"  # landed detected at the end of LAND / RTL
    AUTO_DISARM = "AUTO_DISARM"  # on the ground too long in HOLD / OFFBOARD
    OFFBOARD_LOSS_HOLD = "OFFBOARD_LOSS_HOLD"
    OFFBOARD_LOSS_LAND = "OFFBOARD_LOSS_LAND"


COMMAND_INPUTS = frozenset(
    {
        Input.ARM,
        Input.DISARM,
        Input.FORCE_DISARM,
        Input.TAKEOFF,
        Input.HOLD,
        Input.OFFBOARD,
        Input.LAND,
        Input.RTL,
    }
)

ARMED_STATES = frozenset(s for s in State if s is not State.DISARMED)
_FLYING = (State.HOLD, State.TAKEOFF, State.OFFBOARD, State.LAND, State.RTL)


@dataclass(frozen=True)
class Context:
    """What the guards look at, sampled by the vehicle when the input arrives."""

    landed: bool = True
    healthy: bool = True
    setpoints_streaming: bool = False


@dataclass(frozen=True)
class Outcome:
    """Result of :func:`step`. ``accepted`` False means state == previous and reason says why."""

    state: State
    accepted: bool
    reason: str = ""
    changed: bool = False


def _table() -> dict[tuple[State, Input], State]:
    t: dict[tuple[State, Input], State] = {}
    t[(State.DISARMED, Input.ARM)] = State.HOLD
    # arming an armed vehicle is accepted as a no-op (PX4 acks it)
    for s in _FLYING:
        t[(s, Input.ARM)] = s
        t[(s, Input.DISARM)] = State.DISARMED  # guarded: landed
        t[(s, Input.FORCE_DISARM)] = State.DISARMED
        t[(s, Input.HOLD)] = State.HOLD
        t[(s, Input.OFFBOARD)] = State.OFFBOARD  # guarded: setpoints streaming
        t[(s, Input.LAND)] = State.LAND
        t[(s, Input.RTL)] = State.RTL  # guarded: airborne
        t[(s, Input.TAKEOFF)] = State.TAKEOFF
    t[(State.DISARMED, Input.DISARM)] = State.DISARMED
    t[(State.DISARMED, Input.FORCE_DISARM)] = State.DISARMED
    t[(State.TAKEOFF, Input.TAKEOFF_DONE)] = State.HOLD
    t[(State.LAND, Input.TOUCHDOWN)] = State.DISARMED
    t[(State.RTL, Input.TOUCHDOWN)] = State.DISARMED
    t[(State.HOLD, Input.AUTO_DISARM)] = State.DISARMED
    t[(State.OFFBOARD, Input.AUTO_DISARM)] = State.DISARMED
    t[(State.OFFBOARD, Input.OFFBOARD_LOSS_HOLD)] = State.HOLD
    t[(State.OFFBOARD, Input.OFFBOARD_LOSS_LAND)] = State.LAND
    return t


TRANSITIONS: dict[tuple[State, Input], State] = _table()

Guard = Callable[[Context], bool]

# input -> list of (predicate that must hold, reason when it does not)
GUARDS: dict[Input, tuple[tuple[Guard, str], ...]] = {
    Input.ARM: (
        (lambda c: c.landed, "arming refused: vehicle is not landed"),
        (lambda c: c.healthy, "arming refused: pre-arm checks failed"),
    ),
    Input.DISARM: ((lambda c: c.landed, "disarm refused: vehicle is in the air"),),
    Input.OFFBOARD: (
        (lambda c: c.setpoints_streaming, "offboard refused: no setpoint stream (> 2 Hz)"),
    ),
    Input.RTL: ((lambda c: not c.landed, "RTL refused: vehicle is landed"),),
    Input.AUTO_DISARM: ((lambda c: c.landed, "auto-disarm skipped: not landed"),),
    Input.TOUCHDOWN: ((lambda c: c.landed, "touchdown ignored: not landed"),),
}


def step(state: State, inp: Input, ctx: Context) -> Outcome:
    """Apply one input. Never raises for valid enum members; refusals are values."""
    nxt = TRANSITIONS.get((state, inp))
    if nxt is None:
        return Outcome(state, False, f"{inp.value} not allowed in {state.value}")
    # no-op arm of an armed vehicle: skip the landed guard (PX4 acks it in the air too)
    if not (inp is Input.ARM and state is not State.DISARMED):
        for pred, reason in GUARDS.get(inp, ()):
            if not pred(ctx):
                return Outcome(state, False, reason)
    return Outcome(nxt, True, "", changed=nxt is not state)


# PX4 custom mode numbers (main, sub) reported in HEARTBEAT.custom_mode
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_RTL, PX4_SUB_LAND = 2, 3, 5, 6

MODE_NUMBERS: dict[State, tuple[int, int]] = {
    State.DISARMED: (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    State.HOLD: (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    State.TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    State.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    State.LAND: (PX4_MAIN_AUTO, PX4_SUB_LAND),
    State.RTL: (PX4_MAIN_AUTO, PX4_SUB_RTL),
}

# DO_SET_MODE (main, sub) -> input; sub 0 / unknown handled by the caller
SET_MODE_INPUTS: dict[tuple[int, int], Input] = {
    (PX4_MAIN_AUTO, PX4_SUB_LOITER): Input.HOLD,
    (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): Input.TAKEOFF,
    (PX4_MAIN_AUTO, PX4_SUB_LAND): Input.LAND,
    (PX4_MAIN_AUTO, PX4_SUB_RTL): Input.RTL,
    (PX4_MAIN_OFFBOARD, 0): Input.OFFBOARD,
}

# HEARTBEAT.base_mode of every PX4 auto/offboard mode (SAFETY_ARMED is added when armed)
BASE_MODE_AUTO: int = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
)
SAFETY_ARMED: int = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def custom_mode(state: State) -> int:
    """HEARTBEAT.custom_mode for a state: ``(main << 16) | (sub << 24)``."""
    main, sub = MODE_NUMBERS[state]
    return (main << 16) | (sub << 24)


def base_mode(state: State) -> int:
    """HEARTBEAT.base_mode bits as PX4 sets them (auto/offboard modes set 4|8|16)."""
    return BASE_MODE_AUTO | SAFETY_ARMED if state in ARMED_STATES else BASE_MODE_AUTO


def mode_name(state: State) -> str:
    """PX4-style mode name used in STATUSTEXT."""
    return {
        State.DISARMED: "Hold (disarmed)",
        State.HOLD: "Hold",
        State.TAKEOFF: "Takeoff",
        State.OFFBOARD: "Offboard",
        State.LAND: "Land",
        State.RTL: "Return",
    }[state]
