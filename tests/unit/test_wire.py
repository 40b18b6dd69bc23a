"""Wire encodings: round trips, and every malformed input is a WireError (never another error)."""

from __future__ import annotations

import contextlib
import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.link.swarm.wire import (
    COMMANDS,
    MAX_AGENT_ID,
    MAX_SEQ,
    STATE_BYTES,
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_state,
    encode_command,
    encode_state,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
states = st.builds(
    AgentState,
    agent_id=st.integers(0, MAX_AGENT_ID),
    seq=st.integers(0, MAX_SEQ),
    time_s=st.floats(0.0, 4e9),
    phase_rad=st.floats(-2 * math.pi, 2 * math.pi),
    phase_rate_rad_s=st.floats(-50.0, 50.0),
    flight_state=st.integers(0, 255),
    n_live=st.integers(1, 0xFFFF),
    pos_error_m=st.floats(0.0, 1e3, width=32),
    pos_ned_m=st.tuples(*[st.floats(-1e5, 1e5, width=32)] * 3),
    cmd_accepted=st.integers(0, 0xFFFF),
    cmd_rejected=st.integers(0, 0xFFFF),
    instance=st.integers(0, 2**32 - 1),
    uptime_s=st.floats(0.0, 1e6, width=32),
    autopilot_flags=st.integers(0, 63),
    battery_pct=st.integers(0, 100) | st.just(255),
    gps_fix=st.integers(0, 8) | st.just(255),
    flight_mode=st.integers(0, 14),
    layer=st.integers(0, 255),
    hold_why=st.integers(0, 15),
    state_age_s=st.floats(0.0, 1e6, width=32),
    obl_action=st.integers(0, 7) | st.just(255),
    obl_loss_s=st.floats(0.0, 600.0, width=32) | st.just(-1.0),
    land_speed_m_s=st.floats(0.0, 20.0, width=32) | st.just(-1.0),
    refused_code=st.integers(0, 255),
    refused_tag=st.integers(0, 2**32 - 1),
    eph_m=st.floats(0.0, 1e4, width=32) | st.just(-1.0),
    epv_m=st.floats(0.0, 1e4, width=32) | st.just(-1.0),
    failsafe=st.integers(0, 255),
)
commands = st.builds(
    OperatorCommand,
    command=st.sampled_from(COMMANDS),
    target_id=st.none() | st.integers(0, MAX_AGENT_ID),
    counter=st.integers(0, 2**64 - 1),
    time_s=st.floats(0.0, 4e9),
    operator_id=st.integers(0, 0xFFFF),
)

GOOD = AgentState(agent_id=3, seq=7, time_s=1.7e9, phase_rad=1.25, phase_rate_rad_s=0.5,
                  flight_state=4, n_live=5, pos_error_m=0.25)


@given(states)
def test_state_round_trip(s: AgentState) -> None:
    b = encode_state(s)
    assert len(b) == STATE_BYTES == 96
    assert decode_state(b) == s
    assert decode_state(bytearray(b)) == s
    assert decode_state(memoryview(b)) == s


def test_state_without_reference_carries_nan_error() -> None:
    s = AgentState(agent_id=3, seq=7, time_s=1.7e9, phase_rad=1.25, phase_rate_rad_s=0.5,
                   flight_state=2, n_live=1)
    assert math.isnan(decode_state(encode_state(s)).pos_error_m)
    for bad in (-1.0, math.inf):
        with pytest.raises(WireError, match="pos_error_m"):
            encode_state(AgentState(agent_id=3, seq=7, time_s=1.7e9, phase_rad=1.25,
                                    phase_rate_rad_s=0.5, flight_state=2, n_live=1,
                                    pos_error_m=bad))
    with pytest.raises(WireError, match="pos_ned_m"):
        encode_state(AgentState(agent_id=3, seq=7, time_s=1.7e9, phase_rad=1.25,
                                phase_rate_rad_s=0.5, flight_state=2, n_live=1, pos_error_m=0.0,
                                pos_ned_m=(0.0, math.inf, 0.0)))
    assert all(math.isnan(v) for v in decode_state(encode_state(s)).pos_ned_m)


@given(commands)
def test_command_round_trip(c: OperatorCommand) -> None:
    b = encode_command(c)
    assert len(b) == 23
    assert decode_command(b) == c


def test_state_is_frozen() -> None:
    with pytest.raises(AttributeError):
        GOOD.phase_rad = 0.0  # type: ignore[misc]


def test_wire_error_is_a_value_error() -> None:
    from companion.errors import ProtocolError

    assert issubclass(WireError, ValueError) and issubclass(WireError, ProtocolError)


@pytest.mark.parametrize(
    "field, value",
    [
        ("agent_id", -1),
        ("agent_id", MAX_AGENT_ID + 1),
        ("agent_id", True),
        ("seq", -1),
        ("seq", MAX_SEQ + 1),
        ("time_s", math.nan),
        ("time_s", -1.0),
        ("phase_rad", math.nan),
        ("phase_rad", math.inf),
        ("phase_rate_rad_s", -math.inf),
        ("flight_state", 256),
        ("n_live", 0),
        ("n_live", 0x10000),
        ("phase_rad", "1.0"),
        ("phase_rad", 7.0),  # finite but impossible: beyond ±2π
        ("phase_rate_rad_s", 51.0),
        ("time_s", 2e10),
        ("cmd_accepted", 0x10000),
    ],
)
def test_encode_state_rejects(field: str, value: object) -> None:
    kw = {f: getattr(GOOD, f) for f in AgentState.__dataclass_fields__}
    kw[field] = value
    with pytest.raises(WireError, match=field):
        encode_state(AgentState(**kw))


def _raw_state(**over: object) -> bytes:
    v = dict(magic=0x53, version=3, agent_id=3, seq=7, time_s=1.7e9, phase=1.0, rate=0.5, fs=4,
             n=5, err=0.0, north=0.0, east=0.0, down=-5.0, acc=0, rej=0, inst=7, up=1.0,
             flags=0, battery=255, gps=255, mode=0, layer=0)
    v.update(over)
    return struct.pack("<BBHIdddBHffffHHIfBBBBB", *v.values())


@pytest.mark.parametrize(
    "raw",
    [
        b"",
        _raw_state()[:-1],
        _raw_state() + b"\0",
        _raw_state(magic=0x43),
        _raw_state(version=1),
        _raw_state(version=2),
        _raw_state(version=0),
        _raw_state(phase=100.0),
        _raw_state(rate=1e6),
        _raw_state(time_s=1e12),
        _raw_state(north=3e5),
        _raw_state(err=-1.0),
        _raw_state(up=-1.0),
        _raw_state(up=math.nan),
        _raw_state(battery=101),
        _raw_state(flags=32),
        _raw_state(mode=15),
        _raw_state(phase=math.nan),
        _raw_state(phase=math.inf),
        _raw_state(rate=math.nan),
        _raw_state(time_s=-math.inf),
        _raw_state(agent_id=0xFFFF),
        _raw_state(n=0),
    ],
)
def test_decode_state_rejects(raw: bytes) -> None:
    with pytest.raises(WireError):
        decode_state(raw)


def test_decode_state_rejects_a_command_and_vice_versa() -> None:
    c = encode_command(OperatorCommand("land", None, 1, 1.0))
    with pytest.raises(WireError):
        decode_state(c)
    with pytest.raises(WireError):
        decode_command(encode_state(GOOD))


def test_decode_rejects_non_bytes() -> None:
    with pytest.raises(WireError):
        decode_state("x" * 67)  # type: ignore[arg-type]


@given(st.binary(max_size=64))
def test_decode_arbitrary_bytes_only_raises_wire_error(b: bytes) -> None:
    for decode in (decode_state, decode_command):
        with contextlib.suppress(WireError):
            decode(b)


@pytest.mark.parametrize(
    "raw",
    [
        struct.pack("<BBBHHQd", 0x43, 2, 0, 1, 0, 1, 1.0),  # code 0
        struct.pack("<BBBHHQd", 0x43, 2, 6, 1, 0, 1, 1.0),  # code past "stop"
        struct.pack("<BBBHHQd", 0x43, 9, 1, 1, 0, 1, 1.0),  # version
        struct.pack("<BBBHHQd", 0x43, 1, 1, 1, 0, 1, 1.0),  # the old version 1
        struct.pack("<BBBHHQd", 0x43, 2, 1, 1, 0, 1, math.nan),
        struct.pack("<BBBHHQd", 0x43, 2, 1, 1, 0, 1, 1e12),  # time beyond 2286
        struct.pack("<BBBHHQd", 0x43, 2, 1, 1, 0, 1, 1.0)[:-2],
    ],
)
def test_decode_command_rejects(raw: bytes) -> None:
    with pytest.raises(WireError):
        decode_command(raw)


def test_command_whole_swarm_and_one_drone() -> None:
    assert decode_command(encode_command(OperatorCommand("stop", None, 5, 2.0))).target_id is None
    assert decode_command(encode_command(OperatorCommand("start", 0, 5, 2.0))).target_id == 0


@pytest.mark.parametrize(
    "c",
    [
        OperatorCommand("jump", None, 1, 1.0),
        OperatorCommand("land", -1, 1, 1.0),
        OperatorCommand("land", MAX_AGENT_ID + 1, 1, 1.0),
        OperatorCommand("land", None, -1, 1.0),
        OperatorCommand("land", None, 2**64, 1.0),
        OperatorCommand("land", None, 1, math.inf),
    ],
)
def test_encode_command_rejects(c: OperatorCommand) -> None:
    with pytest.raises(WireError):
        encode_command(c)
