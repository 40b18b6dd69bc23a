"""Fuzzing every decoder: 100 000+ messages, no exception, nothing absurd accepted.

Messages are built field by field with the real layout (right magic and version, so they get
past the header) from values that include NaN, ±inf, huge and negative numbers, plus the same
messages a few bytes too long or too short, plus raw bytes of any length; each goes through the
wire decoders and through a :class:`LinkStore` on a key of the right or the wrong kind. The
100 000 (50 000 states, 50 000 commands) come from a seeded generator (most fields plausible,
one or two wild: any double's bit pattern, the awkward values, integer bounds; a few seconds);
hypothesis searches the same layouts for 2 000 more of each with its own edge cases. The fuzz
is shown to catch a decoder whose bound is loosened
(:func:`test_a_loosened_bound_fails_the_state_fuzz`). Marked ``slow``: ``-m "not slow"`` skips.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.link.swarm import wire
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.store import LinkStore
from companion.link.swarm.wire import (
    FLIGHT_MODES,
    MAX_FLAGS,
    MAX_PHASE_RAD,
    MAX_PHASE_RATE_RAD_S,
    MAX_POS_M,
    MAX_TIME_S,
    MAX_UPTIME_S,
    STATE_BYTES,
    STATE_VERSION,
    UNKNOWN_U8,
    VERSION,
    AgentState,
    OperatorCommand,
    WireError,
    decode_command,
    decode_state,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]
SEEDED = 50_000  # per decoder, from the seeded generator: 100 000 messages
EXAMPLES = 2_000  # per decoder, from hypothesis
KEYS = SwarmKeys("fuzz")
AWKWARD = [0.0, -0.0, 1e300, -1e300, 7.0, 2e10, -1.0, 1e5 + 1, math.pi,
           # just past a bound (phase, phase rate, position, time, a negative error)
           6.3, -6.3, 50.5, -60.0, -1.01e5, 1.1e10, -0.5, -1e-9]

wild = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(AWKWARD)
u8, u16 = st.integers(0, 0xFF), st.integers(0, 0xFFFF)
u32, u64 = st.integers(0, 0xFFFF_FFFF), st.integers(0, 2**64 - 1)


def f32(x: float) -> float:
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.inf if x > 0 else -math.inf


STATE_LAYOUT = "<BBHIdddBHffffHHIfBBBBBBfBffBIffB"  # wire.py's state, written out: 96 bytes
COMMAND_LAYOUT = "<BBBHHQd"  # 23 bytes
COMMAND_BYTES = struct.calcsize(COMMAND_LAYOUT)
full_state_bytes = st.builds(
    lambda aid, seq, t, ph, rate, fs, n, err, p, acc, rej, inst, up, fl, bat, gps, mode, layer,
    tail:
    struct.pack(STATE_LAYOUT, 0x53, STATE_VERSION, aid, seq, t, ph, rate, fs, n, f32(err),
                *(f32(x) for x in p), acc, rej, inst, f32(up), fl, bat, gps, mode, layer,
                tail[0], f32(tail[1]), tail[2], f32(tail[3]), f32(tail[4]), tail[5], tail[6],
                f32(tail[7]), f32(tail[8]), tail[9]),
    u16, u32, wild, wild, wild, u8, u16, wild, st.tuples(wild, wild, wild), u16, u16, u32, wild,
    u8, u8, u8, u8, u8, st.tuples(u8, wild, u8, wild, wild, u8, u32, wild, wild, u8),
)
full_command_bytes = st.builds(
    lambda code, target, op, counter, t: struct.pack(COMMAND_LAYOUT, 0x43, VERSION, code,
                                                     target, op, counter, t),
    u8, u16, u16, u64, wild,
)


def misframed(full: st.SearchStrategy[bytes]) -> st.SearchStrategy[bytes]:
    """``full`` messages 1..16 bytes too long, or 1..8 bytes too short: header right, length
    wrong."""
    longer = st.builds(lambda m, tail: m + tail, full, st.binary(min_size=1, max_size=16))
    shorter = st.builds(lambda m, cut: m[:-cut], full, st.integers(1, 8))
    return longer | shorter


state_bytes = full_state_bytes | misframed(full_state_bytes) | st.binary(max_size=2 * STATE_BYTES)
command_bytes = (full_command_bytes | misframed(full_command_bytes)
                 | st.binary(max_size=2 * COMMAND_BYTES))
KEY_CHOICES = [KEYS.state(3), KEYS.roster(3), KEYS.cmd(None), KEYS.cmd(3), KEYS.state(4),
               "swarm/other/agent/3/state", "swarm/fuzz/agent/x/state"]
keys = st.sampled_from(KEY_CHOICES)


class Seeded:
    """The same layouts as the strategies above, drawn from one seeded ``random.Random``.

    Each field is plausible (within what the decoders accept) or, one time in :data:`WILD`,
    wild: so most messages carry one or two bad fields beside good ones, and a decoder that let
    one bad field through would accept some of them.
    """

    WILD = 0.15

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def wild(self) -> float:
        r = self.rng.random()
        if r < 0.4:
            return self.rng.choice([*AWKWARD, math.nan, math.inf, -math.inf])
        if r < 0.7:
            return self.rng.uniform(-1e6, 1e6)
        return float(struct.unpack("<d", self.rng.randbytes(8))[0])  # any bit pattern

    def num(self, lo: float, hi: float) -> float:
        return self.wild() if self.rng.random() < self.WILD else self.rng.uniform(lo, hi)

    def uint(self, bits: int) -> int:
        top = (1 << bits) - 1
        return self.rng.choice([0, 1, top - 1, top]) if self.rng.random() < 0.2 else \
            self.rng.getrandbits(bits)

    def small(self, lo: int, hi: int, bits: int) -> int:
        return self.uint(bits) if self.rng.random() < self.WILD else self.rng.randint(lo, hi)

    def raw(self, max_size: int) -> bytes:
        return self.rng.randbytes(self.rng.randint(0, max_size))

    def misframe(self, full: bytes) -> bytes:
        """``full`` with 1..16 bytes more (any) or 1..8 bytes fewer."""
        if self.rng.random() < 0.5:
            return full + self.raw(15) + b"\x00"
        return full[:-self.rng.randint(1, 8)]

    def state(self) -> bytes:
        r = self.rng.random()
        if r < 0.05:
            return self.raw(2 * STATE_BYTES)
        if r < 0.1:
            return self.misframe(self.full_state())
        return self.full_state()

    def full_state(self) -> bytes:
        """A state of the wire's length and header, each field plausible or (rarely) wild."""
        n, u, k = self.num, self.uint, self.small
        pos = [f32(n(-100.0, 100.0)) for _ in range(3)]
        return struct.pack(STATE_LAYOUT, 0x53, STATE_VERSION, k(1, 30, 16), u(32),
                           n(0.0, 2e9), n(-3.2, 3.2), n(-5.0, 5.0), u(8), k(1, 30, 16),
                           f32(n(0.0, 5.0)), *pos, u(16), u(16), u(32), f32(n(0.0, 1e5)),
                           k(0, 0x3F, 8), k(0, 100, 8), k(0, 8, 8), k(0, 14, 8), u(8),
                           k(0, 5, 8), f32(n(0.0, 1e3)), k(0, 7, 8), f32(n(0.0, 5.0)),
                           f32(n(0.1, 3.0)), u(8), u(32), f32(n(0.0, 3.0)), f32(n(0.0, 3.0)),
                           u(8))

    def command(self) -> bytes:
        r = self.rng.random()
        if r < 0.05:
            return self.raw(2 * COMMAND_BYTES)
        if r < 0.1:
            return self.misframe(self.full_command())
        return self.full_command()

    def full_command(self) -> bytes:
        return struct.pack(COMMAND_LAYOUT, 0x43, VERSION, self.small(1, 5, 8),
                           self.small(0, 4, 16), self.uint(16), self.uint(64),
                           self.num(0.0, 2e9))

    def key(self) -> str:
        return self.rng.choice(KEY_CHOICES)


def seeded(check: Callable[[bytes, str], bool], make: Callable[[Seeded], bytes],
           seed: int, count: int = SEEDED) -> None:
    """``count`` messages through ``check`` (which says whether the decoder took it); a fuzz
    whose layout drifted from the wire's would have every message rejected at the header, and
    test nothing (which is why the layouts are checked against the wire's length too)."""
    gen = Seeded(seed)
    taken = sum(check(make(gen), gen.key()) for _ in range(count))
    assert taken >= count // 50, f"only {taken} of {count} decoded: is the layout the wire's?"


def plausible_state(s: AgentState) -> bool:
    """The fuzz's own statement of the wire's bounds (its constants as imported, so a decoder
    whose bound is loosened at run time is judged by the bound as written)."""
    return (0.0 <= s.time_s <= MAX_TIME_S and abs(s.phase_rad) <= MAX_PHASE_RAD
            and abs(s.phase_rate_rad_s) <= MAX_PHASE_RATE_RAD_S
            and all(math.isnan(v) or abs(v) <= MAX_POS_M for v in s.pos_ned_m)
            and (math.isnan(s.pos_error_m) or 0.0 <= s.pos_error_m <= MAX_POS_M)
            and 0.0 <= s.uptime_s <= MAX_UPTIME_S and 0 <= s.autopilot_flags <= MAX_FLAGS
            and (s.battery_pct == UNKNOWN_U8 or 0 <= s.battery_pct <= 100)
            and (s.gps_fix == UNKNOWN_U8 or 0 <= s.gps_fix <= 8)
            and 0 <= s.flight_mode < len(FLIGHT_MODES) and s.n_live >= 1)


def fresh_store() -> LinkStore:
    store = LinkStore(KEYS, 3, clock=lambda: 100.0)
    store.on_alive(KEYS.alive(3), True)
    store.set_wanted(frozenset({3, 4}))
    return store


STORE = fresh_store()


def check_state(raw: bytes, key: str, store: LinkStore = STORE) -> bool:
    try:
        s = decode_state(raw)
    except WireError:
        s = None
    if s is not None:
        assert len(raw) == STATE_BYTES, f"took {len(raw)} bytes for a state"
        assert plausible_state(s), s
    for ingest in (store.on_state, store.on_roster, store.on_command):
        ingest(key, raw)  # must not raise, whatever the key
    snap = store.snapshot()
    for r in [*snap.roster.values(), *snap.latest.values()]:
        assert plausible_state(r.state), r.state
    return s is not None


def check_command(raw: bytes, key: str, store: LinkStore = STORE) -> bool:
    try:
        c: OperatorCommand | None = decode_command(raw)
    except WireError:
        c = None
    if c is not None:
        assert len(raw) == COMMAND_BYTES, f"took {len(raw)} bytes for a command"
        assert 0.0 <= c.time_s <= MAX_TIME_S and c.command in ("start", "hold", "land",
                                                               "return", "stop"), c
    store.on_command(key, raw)
    store.on_state(key, raw)
    for cmd in store.snapshot().commands:
        assert cmd.target_id in (None, 3) and 0.0 <= cmd.time_s <= MAX_TIME_S, cmd
    return c is not None


def test_the_layouts_are_the_wires() -> None:
    """The fuzz writes its messages by its own layouts: they must be the wire's lengths, and
    a plausible message by them must decode (else the fuzz only exercises the length check)."""
    assert struct.calcsize(STATE_LAYOUT) == STATE_BYTES
    assert len(wire.encode_command(OperatorCommand("land", None, 1, 1.0))) == COMMAND_BYTES
    gen = Seeded(0)
    gen.WILD = 0.0  # every field plausible
    for _ in range(200):
        assert decode_state(gen.full_state()) is not None
        assert decode_command(gen.full_command()) is not None


def test_a_message_of_the_wrong_length_is_never_taken_even_with_a_good_header() -> None:
    gen = Seeded(3)
    gen.WILD = 0.0
    for _ in range(2_000):
        for full, decode in ((gen.full_state(), decode_state),
                             (gen.full_command(), decode_command)):
            decode(full)  # plausible: taken
            for wrong in (full + b"\x00", full + full[:7], full[:-1], full[:-8]):
                with pytest.raises(WireError, match=r"expected \d+ bytes"):
                    decode(wrong)


#: A decoder bound and a looser value for it: the state fuzz must catch each loosening.
LOOSENED_STATE_BOUNDS = [("MAX_TIME_S", 1e300), ("MAX_PHASE_RAD", 1e6),
                         ("MAX_PHASE_RATE_RAD_S", 1e9), ("MAX_POS_M", 1e30),
                         ("MAX_UPTIME_S", 1e30)]


@pytest.mark.parametrize(("bound", "looser"), LOOSENED_STATE_BOUNDS,
                         ids=[b for b, _ in LOOSENED_STATE_BOUNDS])
def test_a_loosened_bound_fails_the_state_fuzz(monkeypatch, bound: str, looser: float) -> None:
    """A mutant decoder (one bound loosened in ``wire``, as a careless edit would) lets absurd
    states through, and the fuzz says so; the same fuzz passes the real decoder (above)."""
    monkeypatch.setattr(wire, bound, looser)
    store = fresh_store()
    with pytest.raises(AssertionError, match=r"AgentState\("):
        seeded(lambda raw, key: check_state(raw, key, store), Seeded.state, seed=1,
               count=SEEDED // 5)


def test_a_loosened_time_bound_fails_the_command_fuzz(monkeypatch) -> None:
    monkeypatch.setattr(wire, "MAX_TIME_S", 1e300)
    store = fresh_store()
    with pytest.raises(AssertionError, match=r"OperatorCommand\("):
        seeded(lambda raw, key: check_command(raw, key, store), Seeded.command, seed=2,
               count=SEEDED // 5)


def test_state_decoders_never_raise_and_accept_nothing_absurd() -> None:
    seeded(check_state, Seeded.state, seed=1)


def test_command_decoders_never_raise_and_accept_nothing_absurd() -> None:
    seeded(check_command, Seeded.command, seed=2)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(state_bytes, keys)
def test_state_decoders_on_hypothesis_edge_cases(raw: bytes, key: str) -> None:
    check_state(raw, key)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(command_bytes, keys)
def test_command_decoders_on_hypothesis_edge_cases(raw: bytes, key: str) -> None:
    check_command(raw, key)
