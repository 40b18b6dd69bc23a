"""The PX4-like mode machine, property-tested over every (state, input, context)."""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st

from swarm_sitl import modes
from swarm_sitl.modes import ARMED_STATES, GUARDS, TRANSITIONS, Context, Input, State

contexts = st.builds(Context, landed=st.booleans(), healthy=st.booleans(),
                     setpoints_streaming=st.booleans())
ALL_CONTEXTS = [Context(a, b, c) for a, b, c in itertools.product([False, True], repeat=3)]


def test_every_pair_transitions_per_table_or_is_refused_with_reason() -> None:
    for s, i, c in itertools.product(State, Input, ALL_CONTEXTS):
        out = modes.step(s, i, c)
        if out.accepted:
            assert out.state is TRANSITIONS[(s, i)]
            assert out.changed == (out.state is not s)
        else:
            assert out.state is s and out.reason
            assert (s, i) not in TRANSITIONS or any(not g(c) for g, _ in GUARDS.get(i, ()))


@given(st.sampled_from(State), st.lists(st.tuples(st.sampled_from(Input), contexts),
                                        max_size=40))
def test_random_sequences_keep_invariants(start: State, seq: list[tuple[Input, Context]]) -> None:
    s = start
    for inp, ctx in seq:
        out = modes.step(s, inp, ctx)
        # armed-in-air invariant: only a forced disarm disarms an airborne vehicle
        if s in ARMED_STATES and not ctx.landed and out.state is State.DISARMED:
            assert inp is Input.FORCE_DISARM
        # leaving DISARMED only by arming, on the ground, healthy
        if s is State.DISARMED and out.state is not State.DISARMED:
            assert inp is Input.ARM and ctx.landed and ctx.healthy
        # OFFBOARD is entered only with a setpoint stream
        if out.state is State.OFFBOARD and s is not State.OFFBOARD:
            assert ctx.setpoints_streaming
        s = out.state


def test_guards_refuse_like_px4() -> None:
    air = Context(landed=False, healthy=True, setpoints_streaming=False)
    ground = Context(landed=True, healthy=True)
    assert not modes.step(State.DISARMED, Input.ARM, Context(healthy=False)).accepted
    assert not modes.step(State.DISARMED, Input.ARM, air).accepted
    assert modes.step(State.DISARMED, Input.ARM, ground).state is State.HOLD
    assert not modes.step(State.HOLD, Input.DISARM, air).accepted
    assert modes.step(State.HOLD, Input.FORCE_DISARM, air).state is State.DISARMED
    refused = modes.step(State.HOLD, Input.OFFBOARD, air)
    assert not refused.accepted and "setpoint" in refused.reason
    ok = modes.step(State.HOLD, Input.OFFBOARD, Context(landed=False, setpoints_streaming=True))
    assert ok.state is State.OFFBOARD
    assert modes.step(State.OFFBOARD, Input.OFFBOARD_LOSS_LAND, air).state is State.LAND
    assert modes.step(State.OFFBOARD, Input.OFFBOARD_LOSS_HOLD, air).state is State.HOLD
    assert not modes.step(State.DISARMED, Input.TAKEOFF, ground).accepted
    assert modes.step(State.LAND, Input.TOUCHDOWN, ground).state is State.DISARMED
    assert not modes.step(State.LAND, Input.TOUCHDOWN, air).accepted


def test_heartbeat_fields() -> None:
    assert modes.custom_mode(State.OFFBOARD) == 6 << 16
    assert modes.custom_mode(State.HOLD) == (4 << 16) | (3 << 24)
    assert modes.custom_mode(State.LAND) == (4 << 16) | (6 << 24)
    assert modes.base_mode(State.DISARMED) & 128 == 0
    for s in ARMED_STATES:
        assert modes.base_mode(s) & (128 | 1) == 129
