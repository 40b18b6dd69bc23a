"""The flight state machine against a golden table, and the graph's properties.

:data:`GOLDEN` is the whole flight sequence written out once more, by hand, in the words the
logs use (state labels, input and action values): every accepted ``state input → next
actions`` (``-``: none). Any pair not in it must be refused. A change to the machine shows up
here as a changed line, never as a table re-derived from itself.
"""

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.flight.machine import (
    AIRBORNE,
    HISTORY_LEN,
    ON_ACTION,
    ON_ENTRY,
    OPERATOR_COMMANDS,
    TRANSITIONS,
    Action,
    Effect,
    FlightMachine,
    Input,
    State,
    TransitionRefused,
)
from companion.link.swarm.wire import (
    COMMAND_CODES,
    COMMANDS,
    OperatorCommand,
    decode_command,
    encode_command,
)

#: state  input  next  actions
GOLDEN = """
connecting  connected          preflight   preflight
connecting  connect_failed     done        exit_failed
connecting  stop               done        exit_ok
connecting  signal_land        done        exit_ok
connecting  signal_hold        done        exit_ok
preflight   preflight_ok       ready       -
preflight   preflight_failed   done        exit_failed
preflight   stop               done        exit_ok
preflight   signal_land        done        exit_ok
preflight   signal_hold        done        exit_ok
preflight   link_lost          done        exit_failed
preflight   duplicate_id       done        exit_failed
ready       start              arming      arm
ready       stop               done        exit_ok
ready       signal_land        done        exit_ok
ready       signal_hold        done        exit_ok
ready       link_lost          done        exit_failed
ready       duplicate_id       done        exit_failed
arming      armed              taking_off  takeoff
arming      arm_failed         done        exit_failed
arming      link_lost          done        exit_failed
arming      duplicate_id       landing     land
arming      land               landing     land
arming      stop               landing     land
arming      signal_land        landing     land
arming      signal_hold        landing     land
taking_off  takeoff_done       joining     start_offboard
taking_off  takeoff_failed     failsafe    land
taking_off  offboard_failed    failsafe    land
taking_off  land               landing     land
taking_off  stop               landing     land
taking_off  signal_land        landing     land
taking_off  hold               holding     hold
taking_off  return             returning   return_to_launch
taking_off  signal_hold        done        hold exit_ok
taking_off  position_lost      failsafe    land
taking_off  offboard_lost      failsafe    land
taking_off  geofence           failsafe    land
taking_off  link_lost          failsafe    -
joining     on_curve           formation   -
joining     offboard_failed    failsafe    land
joining     land               leaving     -
joining     stop               leaving     -
joining     signal_land        leaving     -
joining     hold               holding     hold
joining     return             returning   return_to_launch
joining     signal_hold        done        hold exit_ok
joining     position_lost      failsafe    land
joining     offboard_lost      failsafe    land
joining     geofence           failsafe    land
joining     link_lost          failsafe    -
formation   formation_time_up  leaving     -
formation   land               leaving     -
formation   stop               leaving     -
formation   signal_land        leaving     -
formation   hold               holding     hold
formation   return             returning   return_to_launch
formation   signal_hold        done        hold exit_ok
formation   position_lost      failsafe    land
formation   offboard_lost      failsafe    land
formation   geofence           failsafe    land
formation   link_lost          failsafe    -
holding     start              joining     start_offboard
holding     hold               holding     -
holding     land               leaving     start_offboard
holding     stop               leaving     start_offboard
holding     signal_land        leaving     start_offboard
holding     land_here          landing     land
holding     signal_hold        done        exit_ok
holding     return             returning   return_to_launch
holding     link_lost          failsafe    -
holding     position_lost      failsafe    land
leaving     left               landing     land
leaving     land               leaving     -
leaving     stop               leaving     -
leaving     signal_land        leaving     -
leaving     hold               holding     hold
leaving     return             returning   return_to_launch
leaving     signal_hold        done        hold exit_ok
leaving     offboard_failed    holding     hold
leaving     position_lost      failsafe    land
leaving     offboard_lost      failsafe    land
leaving     geofence           failsafe    land
leaving     link_lost          failsafe    -
landing     landed             done        exit_ok
landing     link_lost          failsafe    -
landing     signal_hold        done        hold exit_ok
landing     stop               landing     -
landing     signal_land        landing     -
landing     land               landing     -
landing     return             returning   return_to_launch
landing     position_lost      landing     -
returning   landed             done        exit_ok
returning   link_lost          failsafe    -
returning   signal_hold        done        hold exit_ok
returning   stop               returning   -
returning   signal_land        returning   -
returning   land               leaving     start_offboard
returning   return             returning   -
returning   position_lost      returning   -
failsafe    landed             done        exit_failed
failsafe    land               failsafe    -
failsafe    stop               failsafe    -
failsafe    signal_land        failsafe    -
failsafe    signal_hold        failsafe    -
failsafe    link_lost          failsafe    -
failsafe    position_lost      failsafe    -
failsafe    offboard_lost      failsafe    -
failsafe    geofence           failsafe    -
"""


def golden() -> dict[tuple[State, Input], tuple[State, tuple[Action, ...]]]:
    table: dict[tuple[State, Input], tuple[State, tuple[Action, ...]]] = {}
    for line in GOLDEN.strip().splitlines():
        state, inp, nxt, actions = line.split(None, 3)
        key = (State[state.upper()], Input(inp))
        assert key not in table, line
        table[key] = (State[nxt.upper()],
                      () if actions == "-" else tuple(Action(a) for a in actions.split()))
    return table


def test_the_table_is_the_golden_table():
    assert golden() == TRANSITIONS


def test_every_pair_moves_as_the_golden_table_says_or_is_refused_changing_nothing():
    expected = golden()
    for state, inp in itertools.product(State, Input):
        m = FlightMachine(state)
        if (state, inp) in expected:
            assert m.accepts(inp)
            nxt, actions = expected[(state, inp)]
            assert m.handle(inp) == actions, (state, inp)
            assert m.state is nxt and m.history[-1] == (state, inp, nxt)
        else:
            assert not m.accepts(inp)
            with pytest.raises(TransitionRefused,
                               match=f"'{inp.value}' is not accepted in state '{state.label}'"):
                m.handle(inp)
            assert m.state is state and not m.history  # a refused input changes nothing


ENTER = (Effect.START_STATE_CLOCK, Effect.RESTART_SETTLE, Effect.DROP_STEP_ASIDE)


def test_the_effects_of_a_move_are_the_golden_ones():
    assert {
        State.CONNECTING: ENTER, State.PREFLIGHT: ENTER, State.READY: ENTER,
        State.ARMING: ENTER, State.TAKING_OFF: ENTER,
        State.JOINING: (*ENTER, Effect.NEW_JOIN),
        State.FORMATION: ENTER, State.HOLDING: ENTER,
        State.LEAVING: (*ENTER, Effect.NEW_LEAVE_PLAN),
        State.LANDING: ENTER, State.RETURNING: ENTER, State.FAILSAFE: ENTER, State.DONE: ENTER,
    } == ON_ENTRY
    assert {
        Action.PREFLIGHT: (), Action.ARM: (), Action.TAKEOFF: (),
        Action.START_OFFBOARD: (Effect.OFFBOARD_PENDING,),
        Action.HOLD: (Effect.MODE_COMMANDED,), Action.LAND: (Effect.MODE_COMMANDED,),
        Action.RETURN: (Effect.MODE_COMMANDED,),
        Action.EXIT_OK: (Effect.EXIT_OK,), Action.EXIT_FAILED: (Effect.EXIT_FAILED,),
    } == ON_ACTION
    step = FlightMachine(State.LEAVING).step(Input.SIGNAL_HOLD)
    assert (step.before, step.after, step.actions) == (State.LEAVING, State.DONE,
                                                       (Action.HOLD, Action.EXIT_OK))
    assert step.effects == (*ENTER, Effect.MODE_COMMANDED, Effect.EXIT_OK)
    assert FlightMachine(State.FORMATION).step(Input.LAND).effects == (
        *ENTER, Effect.NEW_LEAVE_PLAN)
    # an input taken in place enters nothing
    assert FlightMachine(State.LEAVING).step(Input.LAND).effects == ()
    assert FlightMachine(State.HOLDING).step(Input.HOLD).effects == ()


def test_every_state_is_reachable_from_the_start():
    seen, frontier = {State.CONNECTING}, [State.CONNECTING]
    while frontier:
        s = frontier.pop()
        for (src, _), (nxt, _) in TRANSITIONS.items():
            if src is s and nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    assert seen == set(State)


def test_done_is_terminal_and_every_exit_ends_in_done():
    assert not any(s is State.DONE for s, _ in TRANSITIONS)
    for (_, _), (nxt, actions) in TRANSITIONS.items():
        exits = {Action.EXIT_OK, Action.EXIT_FAILED} & set(actions)
        assert (nxt is State.DONE) == bool(exits)
        assert len(exits) <= 1


def test_a_failsafe_never_exits_0():
    """From FAILSAFE, whatever comes, every way to DONE exits 1."""
    seen, frontier = {State.FAILSAFE}, [State.FAILSAFE]
    while frontier:
        s = frontier.pop()
        for (src, _), (nxt, actions) in TRANSITIONS.items():
            if src is s:
                assert Action.EXIT_OK not in actions, (src, nxt)
                if nxt not in seen:
                    seen.add(nxt)
                    frontier.append(nxt)
    assert seen == {State.FAILSAFE, State.DONE}


def test_every_airborne_state_has_a_way_down_for_signals_and_losses():
    for state in AIRBORNE:
        for inp in (Input.SIGNAL_LAND, Input.SIGNAL_HOLD, Input.LINK_LOST):
            assert (state, inp) in TRANSITIONS, (state, inp)


def test_every_operator_command_is_accepted_or_refused_explicitly_in_every_state():
    assert OPERATOR_COMMANDS == {"start": Input.START, "hold": Input.HOLD, "land": Input.LAND,
                                 "return": Input.RETURN, "stop": Input.STOP}
    for state, inp in itertools.product(State, OPERATOR_COMMANDS.values()):
        m = FlightMachine(state)
        try:
            m.handle(inp)
        except TransitionRefused:
            assert m.state is state and (state, inp) not in TRANSITIONS
        else:
            assert (state, inp) in TRANSITIONS


def test_each_operator_command_has_its_own_fixed_wire_code():
    assert COMMAND_CODES == {"start": 1, "hold": 2, "land": 3, "return": 4, "stop": 5}
    assert set(COMMAND_CODES) == set(OPERATOR_COMMANDS) and tuple(COMMAND_CODES) == COMMANDS
    for name, code in COMMAND_CODES.items():
        raw = encode_command(OperatorCommand(name, None, 1, 1.7e9))
        assert raw[2] == code  # magic, version, then the code
        assert decode_command(raw).command == name


def test_normal_flight():
    m = FlightMachine()
    script = [
        (Input.CONNECTED, State.PREFLIGHT, (Action.PREFLIGHT,)),
        (Input.PREFLIGHT_OK, State.READY, ()),
        (Input.START, State.ARMING, (Action.ARM,)),
        (Input.ARMED, State.TAKING_OFF, (Action.TAKEOFF,)),
        (Input.TAKEOFF_DONE, State.JOINING, (Action.START_OFFBOARD,)),
        (Input.ON_CURVE, State.FORMATION, ()),
        (Input.LAND, State.LEAVING, ()),
        (Input.LEFT, State.LANDING, (Action.LAND,)),
        (Input.LANDED, State.DONE, (Action.EXIT_OK,)),
    ]
    for inp, state, actions in script:
        assert m.handle(inp) == actions
        assert m.state is state


@given(st.lists(st.sampled_from(list(Input)), max_size=60))
def test_random_input_sequences_keep_invariants(inputs):
    m = FlightMachine()
    was_airborne = False
    for inp in inputs:
        before = m.state
        try:
            actions = m.handle(inp)
        except TransitionRefused:
            assert m.state is before
            continue
        was_airborne |= m.state in AIRBORNE
        if m.state is State.DONE:
            # after flying, the only successful ends are a landing or an operator's hold
            if was_airborne and Action.EXIT_OK in actions:
                assert inp in (Input.LANDED, Input.SIGNAL_HOLD)
            break


def test_history_keeps_only_the_newest_transitions_under_a_command_flood():
    m = FlightMachine(State.HOLDING)
    for _ in range(100_000):  # an operator (or a bug) repeating "hold": each one is accepted
        m.handle(Input.HOLD)
    assert len(m.history) == HISTORY_LEN
    m.handle(Input.LAND)
    assert m.history[-1] == (State.HOLDING, Input.LAND, State.LEAVING)
    assert len(m.history) == HISTORY_LEN
