"""The flight state machine over every (state, input) pair."""

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.flight.machine import (
    AIRBORNE,
    TRANSITIONS,
    Action,
    FlightMachine,
    Input,
    State,
    TransitionRefused,
)

PAIRS = list(itertools.product(State, Input))


@pytest.mark.parametrize(("state", "inp"), PAIRS, ids=[f"{s.name}-{i.name}" for s, i in PAIRS])
def test_every_pair_transitions_per_table_or_is_refused(state, inp):
    m = FlightMachine(state)
    if (state, inp) in TRANSITIONS:
        nxt, actions = TRANSITIONS[(state, inp)]
        assert m.handle(inp) == actions
        assert m.state is nxt
    else:
        with pytest.raises(TransitionRefused, match=f"'{inp.value}' is not accepted"):
            m.handle(inp)
        assert m.state is state  # a refused input changes nothing


def test_done_is_terminal_and_every_exit_ends_in_done():
    assert not any(s is State.DONE for s, _ in TRANSITIONS)
    for (_, _), (nxt, actions) in TRANSITIONS.items():
        exits = {Action.EXIT_OK, Action.EXIT_FAILED} & set(actions)
        assert (nxt is State.DONE) == bool(exits)
        assert len(exits) <= 1


def test_failsafe_never_ends_with_success():
    for (state, _), (nxt, actions) in TRANSITIONS.items():
        if state is State.FAILSAFE and nxt is State.DONE:
            assert Action.EXIT_FAILED in actions


def test_every_airborne_state_has_a_way_down_for_signals_and_losses():
    for state in AIRBORNE:
        for inp in (Input.SIGNAL_LAND, Input.SIGNAL_HOLD, Input.LINK_LOST):
            assert (state, inp) in TRANSITIONS, (state, inp)


def test_every_state_but_done_is_reachable():
    seen, frontier = {State.CONNECTING}, [State.CONNECTING]
    while frontier:
        s = frontier.pop()
        for (src, _), (nxt, _) in TRANSITIONS.items():
            if src is s and nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    assert seen == set(State)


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
    from companion.flight.machine import HISTORY_LEN

    m = FlightMachine(State.HOLDING)
    for _ in range(100_000):  # an operator (or a bug) repeating "hold": each one is accepted
        m.handle(Input.HOLD)
    assert len(m.history) == HISTORY_LEN
    m.handle(Input.LAND)
    assert m.history[-1] == (State.HOLDING, Input.LAND, State.LANDING)
    assert len(m.history) == HISTORY_LEN
