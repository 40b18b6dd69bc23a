"""Fuzzing every decoder: 100 000+ messages, no exception, nothing absurd accepted.

Messages are built field by field with the real layout (right magic and version, so they get
past the header) from values that include NaN, ±inf, huge and negative numbers, plus raw bytes
of any length; each goes through the wire decoders and through a :class:`LinkStore` on a key
of the right or the wrong kind. Marked ``slow`` (about half a minute): ``-m "not slow"`` skips.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.link.keys import SwarmKeys
from companion.link.store import LinkStore
from companion.link.wire import (
    MAX_PHASE_RAD,
    MAX_PHASE_RATE_RAD_S,
    MAX_POS_M,
    MAX_TIME_S,
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_state,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # ~1 min each on 3.11, 2+ on 3.10
EXAMPLES = 50_000  # per test; two tests: 100 000 messages
KEYS = SwarmKeys("fuzz")

wild = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 1e300, -1e300, 7.0, 2e10, -1.0, 1e5 + 1, math.pi])
u8, u16 = st.integers(0, 0xFF), st.integers(0, 0xFFFF)
u32, u64 = st.integers(0, 0xFFFF_FFFF), st.integers(0, 2**64 - 1)


def f32(x: float) -> float:
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.inf if x > 0 else -math.inf


state_bytes = st.builds(
    lambda aid, seq, t, ph, rate, fs, n, err, p, acc, rej, inst, up, fl, bat, gps, mode:
    struct.pack("<BBHIdddBHffffHHIfBBBB", 0x53, 2, aid, seq, t, ph, rate, fs, n, f32(err),
                *(f32(x) for x in p), acc, rej, inst, f32(up), fl, bat, gps, mode),
    u16, u32, wild, wild, wild, u8, u16, wild, st.tuples(wild, wild, wild), u16, u16, u32, wild,
    u8, u8, u8, u8,
) | st.binary(max_size=80)
command_bytes = st.builds(
    lambda code, target, op, counter, t: struct.pack("<BBBHHQd", 0x43, 2, code, target, op,
                                                     counter, t),
    u8, u16, u16, u64, wild,
) | st.binary(max_size=40)
keys = st.sampled_from([KEYS.state(3), KEYS.roster(3), KEYS.cmd(None), KEYS.cmd(3),
                        KEYS.state(4), "swarm/other/agent/3/state", "swarm/fuzz/agent/x/state"])


def plausible_state(s: AgentState) -> bool:
    return (0.0 <= s.time_s <= MAX_TIME_S and abs(s.phase_rad) <= MAX_PHASE_RAD
            and abs(s.phase_rate_rad_s) <= MAX_PHASE_RATE_RAD_S
            and all(math.isnan(v) or abs(v) <= MAX_POS_M for v in s.pos_ned_m)
            and (math.isnan(s.pos_error_m) or 0.0 <= s.pos_error_m <= MAX_POS_M))


def fresh_store() -> LinkStore:
    store = LinkStore(KEYS, 3, clock=lambda: 100.0)
    store.on_alive(KEYS.alive(3), True)
    store.set_wanted(frozenset({3, 4}))
    return store


STORE = fresh_store()


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(state_bytes, keys)
def test_state_decoders_never_raise_and_accept_nothing_absurd(raw: bytes, key: str) -> None:
    try:
        s = decode_state(raw)
    except WireError:
        s = None
    if s is not None:
        assert plausible_state(s)
    for ingest in (STORE.on_state, STORE.on_roster, STORE.on_command):
        ingest(key, raw)  # must not raise, whatever the key
    snap = STORE.snapshot()
    assert all(plausible_state(st_) for st_ in snap.roster.values())
    assert all(plausible_state(r.state) for r in snap.latest.values())


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(command_bytes, keys)
def test_command_decoders_never_raise_and_accept_nothing_absurd(raw: bytes, key: str) -> None:
    try:
        c: OperatorCommand | None = decode_command(raw)
    except WireError:
        c = None
    if c is not None:
        assert 0.0 <= c.time_s <= MAX_TIME_S and c.command in ("start", "hold", "land",
                                                               "return", "stop")
    STORE.on_command(key, raw)
    STORE.on_state(key, raw)
    for cmd in STORE.snapshot().commands:
        assert cmd.target_id in (None, 3) and 0.0 <= cmd.time_s <= MAX_TIME_S
