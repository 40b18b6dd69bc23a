"""The flight sequence as a pure state machine (sans-I/O, in the manner of h11).

States, inputs and the transition table are data. :meth:`FlightMachine.handle` returns the
actions to carry out as values; the app performs them. An input that has no entry for the
current state is refused with :class:`TransitionRefused` — the app reports it (an operator
``hold`` on the ground, say) and the state does not change.

    CONNECTING → PREFLIGHT → READY ─start→ ARMING → TAKING_OFF → JOINING → FORMATION
                                                                  │           │
                           land/stop/signal (in the air): LEAVING ←───────────┘
                                                           │
                               LANDING ←──────── left ─────┘ → DONE (exit 0)
    hold → HOLDING (PX4 Hold; start resumes), return → RETURNING (PX4 RTL),
    position/link/offboard lost → FAILSAFE (land) → DONE (exit 1)
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum, IntEnum


class State(IntEnum):
    """Flight states; the integer is what the wire and the roster carry."""

    CONNECTING = 0
    PREFLIGHT = 1
    READY = 2
    ARMING = 3
    TAKING_OFF = 4
    JOINING = 5
    FORMATION = 6
    HOLDING = 7
    LEAVING = 8
    LANDING = 9
    RETURNING = 10
    FAILSAFE = 11
    DONE = 12

    @property
    def label(self) -> str:
        return self.name.lower()


IN_RING = frozenset({State.JOINING, State.FORMATION})
"""States whose drones take part in the phase consensus (and count in N_live)."""
STREAMING = frozenset({State.JOINING, State.FORMATION, State.LEAVING})
"""States in which the companion streams offboard setpoints."""
AIRBORNE = frozenset({State.TAKING_OFF, State.JOINING, State.FORMATION, State.HOLDING,
                      State.LEAVING, State.LANDING, State.RETURNING, State.FAILSAFE})


class Input(Enum):
    CONNECTED = "connected"
    CONNECT_FAILED = "connect_failed"
    PREFLIGHT_OK = "preflight_ok"
    PREFLIGHT_FAILED = "preflight_failed"
    START = "start"  # operator command (or --autostart)
    HOLD = "hold"  # operator command
    LAND = "land"  # operator command
    RETURN = "return"  # operator command
    STOP = "stop"  # operator command: leave, land and end the companion
    SIGNAL_LAND = "signal_land"  # SIGINT/SIGTERM with flight.on_signal = "land"
    SIGNAL_HOLD = "signal_hold"  # SIGINT/SIGTERM with flight.on_signal = "hold"
    ARMED = "armed"
    ARM_FAILED = "arm_failed"
    TAKEOFF_DONE = "takeoff_done"
    TAKEOFF_FAILED = "takeoff_failed"
    OFFBOARD_FAILED = "offboard_failed"
    ON_CURVE = "on_curve"
    FORMATION_TIME_UP = "formation_time_up"
    LEFT = "left"  # above the landing spot, ready to descend
    LANDED = "landed"
    POSITION_LOST = "position_lost"
    OFFBOARD_LOST = "offboard_lost"  # the autopilot left offboard by itself
    LINK_LOST = "link_lost"  # the autopilot stopped talking
    GEOFENCE = "geofence"
    DUPLICATE_ID = "duplicate_id"  # another process flies under this id: the newcomer stops


class Action(Enum):
    PREFLIGHT = "preflight"
    ARM = "arm"
    TAKEOFF = "takeoff"
    START_OFFBOARD = "start_offboard"
    HOLD = "hold"  # PX4 Hold (stops offboard)
    LAND = "land"
    RETURN = "return_to_launch"
    EXIT_OK = "exit_ok"
    EXIT_FAILED = "exit_failed"


#: The operator commands, in one place: their names (``companion swarm NAME``, the wire's
#: command codes in this order, see :mod:`companion.link.swarm.wire`) and the input each one is.
OPERATOR_COMMANDS: dict[str, Input] = {
    "start": Input.START, "hold": Input.HOLD, "land": Input.LAND,
    "return": Input.RETURN, "stop": Input.STOP,
}

S, I, A = State, Input, Action  # noqa: E741 (table shorthand)
_T = dict[tuple[State, Input], tuple[State, tuple[Action, ...]]]


def _table() -> _T:
    t: _T = {}

    def add(states: tuple[State, ...], inp: Input, nxt: State | None, *acts: Action) -> None:
        for s in states:
            t[(s, inp)] = (s if nxt is None else nxt, acts)

    ground = (S.CONNECTING, S.PREFLIGHT, S.READY)
    add((S.CONNECTING,), I.CONNECTED, S.PREFLIGHT, A.PREFLIGHT)
    add((S.CONNECTING,), I.CONNECT_FAILED, S.DONE, A.EXIT_FAILED)
    add((S.PREFLIGHT,), I.PREFLIGHT_OK, S.READY)
    add((S.PREFLIGHT,), I.PREFLIGHT_FAILED, S.DONE, A.EXIT_FAILED)
    for inp in (I.STOP, I.SIGNAL_LAND, I.SIGNAL_HOLD):
        add(ground, inp, S.DONE, A.EXIT_OK)
    add((S.PREFLIGHT, S.READY), I.LINK_LOST, S.DONE, A.EXIT_FAILED)
    add((S.READY,), I.START, S.ARMING, A.ARM)
    add((S.PREFLIGHT, S.READY), I.DUPLICATE_ID, S.DONE, A.EXIT_FAILED)
    add((S.ARMING,), I.DUPLICATE_ID, S.LANDING, A.LAND)

    add((S.ARMING,), I.ARMED, S.TAKING_OFF, A.TAKEOFF)
    add((S.ARMING,), I.ARM_FAILED, S.DONE, A.EXIT_FAILED)
    add((S.ARMING,), I.LINK_LOST, S.DONE, A.EXIT_FAILED)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND, I.SIGNAL_HOLD):
        add((S.ARMING,), inp, S.LANDING, A.LAND)

    add((S.TAKING_OFF,), I.TAKEOFF_DONE, S.JOINING, A.START_OFFBOARD)
    add((S.TAKING_OFF,), I.TAKEOFF_FAILED, S.FAILSAFE, A.LAND)
    add((S.TAKING_OFF,), I.OFFBOARD_FAILED, S.FAILSAFE, A.LAND)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND):
        add((S.TAKING_OFF,), inp, S.LANDING, A.LAND)

    flying = (S.JOINING, S.FORMATION)
    add((S.JOINING,), I.ON_CURVE, S.FORMATION)
    add((S.JOINING,), I.OFFBOARD_FAILED, S.FAILSAFE, A.LAND)
    add((S.FORMATION,), I.FORMATION_TIME_UP, S.LEAVING)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND):
        add(flying, inp, S.LEAVING)
    add((S.LEAVING,), I.LEFT, S.LANDING, A.LAND)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND):
        add((S.LEAVING,), inp, None)  # already on the way down

    for st in (S.TAKING_OFF, *flying, S.LEAVING):
        add((st,), I.HOLD, S.HOLDING, A.HOLD)
        add((st,), I.RETURN, S.RETURNING, A.RETURN)
        add((st,), I.SIGNAL_HOLD, S.DONE, A.HOLD, A.EXIT_OK)
        for inp in (I.POSITION_LOST, I.OFFBOARD_LOST, I.GEOFENCE):
            add((st,), inp, S.FAILSAFE, A.LAND)
        add((st,), I.LINK_LOST, S.FAILSAFE)  # nothing to command: PX4's own failsafe acts

    add((S.HOLDING,), I.START, S.JOINING, A.START_OFFBOARD)
    add((S.HOLDING,), I.HOLD, None)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND):
        add((S.HOLDING,), inp, S.LANDING, A.LAND)
    add((S.HOLDING,), I.SIGNAL_HOLD, S.DONE, A.EXIT_OK)
    add((S.HOLDING,), I.RETURN, S.RETURNING, A.RETURN)
    add((S.HOLDING,), I.LINK_LOST, S.FAILSAFE)
    add((S.HOLDING,), I.POSITION_LOST, S.FAILSAFE, A.LAND)

    for st in (S.LANDING, S.RETURNING):
        add((st,), I.LANDED, S.DONE, A.EXIT_OK)
        add((st,), I.LINK_LOST, S.FAILSAFE)
        add((st,), I.SIGNAL_HOLD, S.DONE, A.HOLD, A.EXIT_OK)
        for inp in (I.STOP, I.SIGNAL_LAND):
            add((st,), inp, None)
    add((S.LANDING,), I.LAND, None)
    add((S.LANDING,), I.RETURN, S.RETURNING, A.RETURN)
    add((S.RETURNING,), I.LAND, S.LANDING, A.LAND)
    add((S.RETURNING,), I.RETURN, None)
    add((S.LANDING, S.RETURNING), I.POSITION_LOST, None)  # PX4 lands or returns by itself

    add((S.FAILSAFE,), I.LANDED, S.DONE, A.EXIT_FAILED)
    for inp in (I.LAND, I.STOP, I.SIGNAL_LAND, I.SIGNAL_HOLD, I.LINK_LOST, I.POSITION_LOST,
                I.OFFBOARD_LOST, I.GEOFENCE):
        add((S.FAILSAFE,), inp, None)
    return t


TRANSITIONS = _table()


class TransitionRefused(ValueError):
    """An input that means nothing in the current state (e.g. ``hold`` before take-off)."""


HISTORY_LEN = 256
"""Transitions :attr:`FlightMachine.history` keeps: the newest ones, so a flood of operator
commands (each accepted one is a transition) cannot grow memory."""


def _history() -> deque[tuple[State, Input, State]]:
    return deque(maxlen=HISTORY_LEN)


@dataclass
class FlightMachine:
    """The flight state of one drone. ``handle`` is the only way to change it.

    ``history`` holds the last :data:`HISTORY_LEN` transitions ``(from, input, to)``.
    """

    state: State = State.CONNECTING
    history: deque[tuple[State, Input, State]] = field(default_factory=_history)

    def handle(self, inp: Input) -> tuple[Action, ...]:
        try:
            nxt, actions = TRANSITIONS[(self.state, inp)]
        except KeyError:
            raise TransitionRefused(
                f"'{inp.value}' is not accepted in state '{self.state.label}'"
            ) from None
        self.history.append((self.state, inp, nxt))
        self.state = nxt
        return actions

    def accepts(self, inp: Input) -> bool:
        return (self.state, inp) in TRANSITIONS

    @property
    def done(self) -> bool:
        return self.state is State.DONE
