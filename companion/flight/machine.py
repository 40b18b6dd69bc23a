"""The flight sequence as a pure state machine (sans-I/O, in the manner of h11).

States, inputs and the transition table are data: :data:`TRANSITIONS` writes out every accepted
``(state, input) → (next state, actions)``, and :data:`ON_ENTRY` and :data:`ON_ACTION` what a
move does to the drone's own bookkeeping. :meth:`FlightMachine.step` returns the actions to
carry out and those effects as values; the drone core and the app perform them. An input
that has no entry for the current state is refused with :class:`TransitionRefused` — the app
reports it (an operator ``hold`` on the ground, say) and the state does not change.

    CONNECTING → PREFLIGHT → READY ─start→ ARMING → TAKING_OFF → JOINING → FORMATION
                                                                  │           │
                           land/stop/signal (in the air): LEAVING ←───────────┘
                                                           │
                               LANDING ←──────── left ─────┘ → DONE (exit 0)
    hold → HOLDING (PX4 Hold; start resumes the join; land, stop and signals resume offboard
    and leave by the transit layers, never straight down onto a drone below),
    return → RETURNING (PX4 RTL), position/link/offboard lost → FAILSAFE (land) → DONE (exit 1)

A drone lands where it is (PX4 Land) only where nothing is below it: from the ground states,
while taking off (over its own take-off spot), above its landing spot after leaving, and as the
last resort — ``land_here``, once nothing is below — when it cannot fly its way down
(``drone/air_hold.py``), or in a failsafe, when the companion cannot steer at all.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Final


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
    LAND_HERE = "land_here"  # holding, it cannot fly its way down: nothing is below it now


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


class Effect(Enum):
    """What the drone does to its own bookkeeping when the machine moves (the machine says
    which, as values; :class:`~companion.drone.tick.DroneCore` performs them)."""

    START_STATE_CLOCK = "start_state_clock"  # the new state's timeouts count from now
    RESTART_SETTLE = "restart_settle"  # the on-curve settle time starts over
    DROP_STEP_ASIDE = "drop_step_aside"  # no step aside is carried into the new state
    NEW_LEAVE_PLAN = "new_leave_plan"  # a transit layer and legs are handed out afresh
    NEW_JOIN = "new_join"  # whether this join flies the deconflicted legs is decided afresh
    MODE_COMMANDED = "mode_commanded"  # a LAND/HOLD/RETURN went out: its retry clock starts
    OFFBOARD_PENDING = "offboard_pending"  # offboard runs once the shell reports the switch
    EXIT_OK = "exit_ok"  # the companion's exit code is 0
    EXIT_FAILED = "exit_failed"  # the companion's exit code is 1


#: The operator commands, in one place: their names (``companion swarm NAME``) and the input
#: each one is. Their wire codes are written out in :data:`companion.link.swarm.wire.COMMAND_CODES`.
OPERATOR_COMMANDS: dict[str, Input] = {
    "start": Input.START, "hold": Input.HOLD, "land": Input.LAND,
    "return": Input.RETURN, "stop": Input.STOP,
}

S, I, A, E = State, Input, Action, Effect  # noqa: E741 (table shorthand)

#: The flight sequence: ``(state, input) → (next state, actions)``, every accepted pair written
#: out. A pair that is not here is refused (:class:`TransitionRefused`). A next state equal to
#: the state is an input taken without a move (``land`` while already leaving, say).
TRANSITIONS: Final[dict[tuple[State, Input], tuple[State, tuple[Action, ...]]]] = {
    # on the ground: a stop or a signal ends the companion, a loss or a duplicate id fails it
    (S.CONNECTING, I.CONNECTED): (S.PREFLIGHT, (A.PREFLIGHT,)),
    (S.CONNECTING, I.CONNECT_FAILED): (S.DONE, (A.EXIT_FAILED,)),
    (S.CONNECTING, I.STOP): (S.DONE, (A.EXIT_OK,)),
    (S.CONNECTING, I.SIGNAL_LAND): (S.DONE, (A.EXIT_OK,)),
    (S.CONNECTING, I.SIGNAL_HOLD): (S.DONE, (A.EXIT_OK,)),
    (S.PREFLIGHT, I.PREFLIGHT_OK): (S.READY, ()),
    (S.PREFLIGHT, I.PREFLIGHT_FAILED): (S.DONE, (A.EXIT_FAILED,)),
    (S.PREFLIGHT, I.STOP): (S.DONE, (A.EXIT_OK,)),
    (S.PREFLIGHT, I.SIGNAL_LAND): (S.DONE, (A.EXIT_OK,)),
    (S.PREFLIGHT, I.SIGNAL_HOLD): (S.DONE, (A.EXIT_OK,)),
    (S.PREFLIGHT, I.LINK_LOST): (S.DONE, (A.EXIT_FAILED,)),
    (S.PREFLIGHT, I.DUPLICATE_ID): (S.DONE, (A.EXIT_FAILED,)),
    (S.READY, I.START): (S.ARMING, (A.ARM,)),
    (S.READY, I.STOP): (S.DONE, (A.EXIT_OK,)),
    (S.READY, I.SIGNAL_LAND): (S.DONE, (A.EXIT_OK,)),
    (S.READY, I.SIGNAL_HOLD): (S.DONE, (A.EXIT_OK,)),
    (S.READY, I.LINK_LOST): (S.DONE, (A.EXIT_FAILED,)),
    (S.READY, I.DUPLICATE_ID): (S.DONE, (A.EXIT_FAILED,)),
    # arming: anything but armed lands (it may already have spun up)
    (S.ARMING, I.ARMED): (S.TAKING_OFF, (A.TAKEOFF,)),
    (S.ARMING, I.ARM_FAILED): (S.DONE, (A.EXIT_FAILED,)),
    (S.ARMING, I.LINK_LOST): (S.DONE, (A.EXIT_FAILED,)),
    (S.ARMING, I.DUPLICATE_ID): (S.LANDING, (A.LAND,)),
    (S.ARMING, I.LAND): (S.LANDING, (A.LAND,)),
    (S.ARMING, I.STOP): (S.LANDING, (A.LAND,)),
    (S.ARMING, I.SIGNAL_LAND): (S.LANDING, (A.LAND,)),
    (S.ARMING, I.SIGNAL_HOLD): (S.LANDING, (A.LAND,)),
    # taking off: not yet streaming, so a land is PX4's land at once
    (S.TAKING_OFF, I.TAKEOFF_DONE): (S.JOINING, (A.START_OFFBOARD,)),
    (S.TAKING_OFF, I.TAKEOFF_FAILED): (S.FAILSAFE, (A.LAND,)),
    (S.TAKING_OFF, I.OFFBOARD_FAILED): (S.FAILSAFE, (A.LAND,)),
    (S.TAKING_OFF, I.LAND): (S.LANDING, (A.LAND,)),
    (S.TAKING_OFF, I.STOP): (S.LANDING, (A.LAND,)),
    (S.TAKING_OFF, I.SIGNAL_LAND): (S.LANDING, (A.LAND,)),
    (S.TAKING_OFF, I.HOLD): (S.HOLDING, (A.HOLD,)),
    (S.TAKING_OFF, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.TAKING_OFF, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    (S.TAKING_OFF, I.POSITION_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.TAKING_OFF, I.OFFBOARD_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.TAKING_OFF, I.GEOFENCE): (S.FAILSAFE, (A.LAND,)),
    (S.TAKING_OFF, I.LINK_LOST): (S.FAILSAFE, ()),  # nothing to command: PX4's failsafe acts
    # joining and in formation: a land leaves the formation first (transit layers)
    (S.JOINING, I.ON_CURVE): (S.FORMATION, ()),
    (S.JOINING, I.OFFBOARD_FAILED): (S.FAILSAFE, (A.LAND,)),
    (S.JOINING, I.LAND): (S.LEAVING, ()),
    (S.JOINING, I.STOP): (S.LEAVING, ()),
    (S.JOINING, I.SIGNAL_LAND): (S.LEAVING, ()),
    (S.JOINING, I.HOLD): (S.HOLDING, (A.HOLD,)),
    (S.JOINING, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.JOINING, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    (S.JOINING, I.POSITION_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.JOINING, I.OFFBOARD_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.JOINING, I.GEOFENCE): (S.FAILSAFE, (A.LAND,)),
    (S.JOINING, I.LINK_LOST): (S.FAILSAFE, ()),
    (S.FORMATION, I.FORMATION_TIME_UP): (S.LEAVING, ()),
    (S.FORMATION, I.LAND): (S.LEAVING, ()),
    (S.FORMATION, I.STOP): (S.LEAVING, ()),
    (S.FORMATION, I.SIGNAL_LAND): (S.LEAVING, ()),
    (S.FORMATION, I.HOLD): (S.HOLDING, (A.HOLD,)),
    (S.FORMATION, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.FORMATION, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    (S.FORMATION, I.POSITION_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.FORMATION, I.OFFBOARD_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.FORMATION, I.GEOFENCE): (S.FAILSAFE, (A.LAND,)),
    (S.FORMATION, I.LINK_LOST): (S.FAILSAFE, ()),
    # holding (PX4 Hold): start resumes the join; a land resumes offboard and leaves by the
    # transit layers (landing in place came down onto the drone below: 0.10 m, measured)
    (S.HOLDING, I.START): (S.JOINING, (A.START_OFFBOARD,)),
    (S.HOLDING, I.HOLD): (S.HOLDING, ()),
    (S.HOLDING, I.LAND): (S.LEAVING, (A.START_OFFBOARD,)),
    (S.HOLDING, I.STOP): (S.LEAVING, (A.START_OFFBOARD,)),
    (S.HOLDING, I.SIGNAL_LAND): (S.LEAVING, (A.START_OFFBOARD,)),
    (S.HOLDING, I.LAND_HERE): (S.LANDING, (A.LAND,)),
    (S.HOLDING, I.SIGNAL_HOLD): (S.DONE, (A.EXIT_OK,)),
    (S.HOLDING, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.HOLDING, I.LINK_LOST): (S.FAILSAFE, ()),
    (S.HOLDING, I.POSITION_LOST): (S.FAILSAFE, (A.LAND,)),
    # leaving: above the landing spot it lands; another land is already under way
    (S.LEAVING, I.LEFT): (S.LANDING, (A.LAND,)),
    (S.LEAVING, I.LAND): (S.LEAVING, ()),
    (S.LEAVING, I.STOP): (S.LEAVING, ()),
    (S.LEAVING, I.SIGNAL_LAND): (S.LEAVING, ()),
    (S.LEAVING, I.HOLD): (S.HOLDING, (A.HOLD,)),
    (S.LEAVING, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.LEAVING, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    # offboard refused on the way out of a hold: PX4 Hold again (air_hold.py tries again, or
    # lands where it is once nothing is below)
    (S.LEAVING, I.OFFBOARD_FAILED): (S.HOLDING, (A.HOLD,)),
    (S.LEAVING, I.POSITION_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.LEAVING, I.OFFBOARD_LOST): (S.FAILSAFE, (A.LAND,)),
    (S.LEAVING, I.GEOFENCE): (S.FAILSAFE, (A.LAND,)),
    (S.LEAVING, I.LINK_LOST): (S.FAILSAFE, ()),
    # landing and returning: PX4 flies them (a lost position too); landed ends the flight
    (S.LANDING, I.LANDED): (S.DONE, (A.EXIT_OK,)),
    (S.LANDING, I.LINK_LOST): (S.FAILSAFE, ()),
    (S.LANDING, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    (S.LANDING, I.STOP): (S.LANDING, ()),
    (S.LANDING, I.SIGNAL_LAND): (S.LANDING, ()),
    (S.LANDING, I.LAND): (S.LANDING, ()),
    (S.LANDING, I.RETURN): (S.RETURNING, (A.RETURN,)),
    (S.LANDING, I.POSITION_LOST): (S.LANDING, ()),
    (S.RETURNING, I.LANDED): (S.DONE, (A.EXIT_OK,)),
    (S.RETURNING, I.LINK_LOST): (S.FAILSAFE, ()),
    (S.RETURNING, I.SIGNAL_HOLD): (S.DONE, (A.HOLD, A.EXIT_OK)),
    (S.RETURNING, I.STOP): (S.RETURNING, ()),
    (S.RETURNING, I.SIGNAL_LAND): (S.RETURNING, ()),
    (S.RETURNING, I.LAND): (S.LEAVING, (A.START_OFFBOARD,)),  # PX4 RTL's path: ours instead
    (S.RETURNING, I.RETURN): (S.RETURNING, ()),
    (S.RETURNING, I.POSITION_LOST): (S.RETURNING, ()),
    # failsafe (landing): nothing changes its course; landed is a failed flight
    (S.FAILSAFE, I.LANDED): (S.DONE, (A.EXIT_FAILED,)),
    (S.FAILSAFE, I.LAND): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.STOP): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.SIGNAL_LAND): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.SIGNAL_HOLD): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.LINK_LOST): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.POSITION_LOST): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.OFFBOARD_LOST): (S.FAILSAFE, ()),
    (S.FAILSAFE, I.GEOFENCE): (S.FAILSAFE, ()),
}

#: What entering each state does (only a move enters: an input taken in place does not).
ON_ENTRY: Final[dict[State, tuple[Effect, ...]]] = {
    S.CONNECTING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.PREFLIGHT: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.READY: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.ARMING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.TAKING_OFF: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.JOINING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE, E.NEW_JOIN),
    S.FORMATION: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.HOLDING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.LEAVING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE, E.NEW_LEAVE_PLAN),
    S.LANDING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.RETURNING: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.FAILSAFE: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
    S.DONE: (E.START_STATE_CLOCK, E.RESTART_SETTLE, E.DROP_STEP_ASIDE),
}

#: What each action the machine returns does to the drone's bookkeeping (after the entry's).
ON_ACTION: Final[dict[Action, tuple[Effect, ...]]] = {
    A.PREFLIGHT: (),
    A.ARM: (),
    A.TAKEOFF: (),
    A.START_OFFBOARD: (E.OFFBOARD_PENDING,),
    A.HOLD: (E.MODE_COMMANDED,),
    A.LAND: (E.MODE_COMMANDED,),
    A.RETURN: (E.MODE_COMMANDED,),
    A.EXIT_OK: (E.EXIT_OK,),
    A.EXIT_FAILED: (E.EXIT_FAILED,),
}


@dataclass(frozen=True, slots=True)
class Step:
    """One accepted input: the state before and after, the actions for the shell to carry out
    (in order), and the effects for the drone's own bookkeeping (entry first, then each
    action's)."""

    before: State
    after: State
    actions: tuple[Action, ...]
    effects: tuple[Effect, ...]


class TransitionRefused(ValueError):
    """An input that means nothing in the current state (e.g. ``hold`` before take-off)."""


HISTORY_LEN = 256
"""Transitions :attr:`FlightMachine.history` keeps: the newest ones, so a flood of operator
commands (each accepted one is a transition) cannot grow memory."""


def _history() -> deque[tuple[State, Input, State]]:
    return deque(maxlen=HISTORY_LEN)


@dataclass
class FlightMachine:
    """The flight state of one drone. :meth:`step` (or :meth:`handle`) is the only way to
    change it.

    ``history`` holds the last :data:`HISTORY_LEN` transitions ``(from, input, to)``.
    """

    state: State = State.CONNECTING
    history: deque[tuple[State, Input, State]] = field(default_factory=_history)

    def step(self, inp: Input) -> Step:
        """Take ``inp``: the move with its actions and effects, or :class:`TransitionRefused`
        (the state unchanged)."""
        try:
            nxt, actions = TRANSITIONS[(self.state, inp)]
        except KeyError:
            raise TransitionRefused(
                f"'{inp.value}' is not accepted in state '{self.state.label}'"
            ) from None
        before = self.state
        entry = ON_ENTRY[nxt] if nxt is not before else ()
        effects = entry + tuple(e for a in actions for e in ON_ACTION[a])
        self.history.append((before, inp, nxt))
        self.state = nxt
        return Step(before, nxt, actions, effects)

    def handle(self, inp: Input) -> tuple[Action, ...]:
        """Take ``inp`` and return its actions (see :meth:`step`)."""
        return self.step(inp).actions

    def accepts(self, inp: Input) -> bool:
        return (self.state, inp) in TRANSITIONS

    @property
    def done(self) -> bool:
        return self.state is State.DONE
