"""The link's defences, on the in-memory bus: replays, floods, strangers and impossible states."""

from __future__ import annotations

from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.wire import AgentState, OperatorCommand, encode_command, encode_state
from companion.testing.fake_bus import InMemoryBus
from companion.testing.manual_clock import ManualClock

SWARM = "unit"
KEYS = SwarmKeys(SWARM)


def state(i: int, t: float, pos=(0.0, 0.0, -5.0), seq: int = 0) -> AgentState:
    return AgentState(agent_id=i, seq=seq, time_s=t, phase_rad=0.0, phase_rate_rad_s=0.2,
                      flight_state=6, n_live=2, pos_error_m=0.0, pos_ned_m=pos)


def test_a_captured_command_replayed_later_is_rejected():
    bus = InMemoryBus()
    me = bus.link(SWARM, 1)
    hold = OperatorCommand("hold", None, 1_000, 1.7e9, operator_id=7)
    land = OperatorCommand("land", None, 2_000, 1.7e9, operator_id=7)
    bus.send_command(SWARM, hold)
    bus.send_command(SWARM, land)
    assert [c.command for c in me.poll_commands()] == ["hold", "land"]
    for junk in range(300):  # no nonce memory to wash out any more
        bus.send_command(SWARM, OperatorCommand("start", None, 3_000 + junk, 1.7e9, 9))
    me.poll_commands()
    bus.send_command(SWARM, hold)  # the capture, replayed
    assert me.poll_commands() == []
    assert me.counters().cmd_replayed == 1


def test_a_flood_of_commands_in_one_tick_cannot_evict_a_land():
    bus = InMemoryBus()
    me = bus.link(SWARM, 1)
    land = OperatorCommand("land", None, 10, 1.7e9, operator_id=1)
    bus.send_command(SWARM, land)
    for k in range(1000):
        bus.send_command(SWARM, OperatorCommand("hold", None, 100 + k, 1.7e9, operator_id=2))
    got = me.snapshot().commands
    assert land in got and len(got) == 2  # land, and the newest hold: one slot per kind


def test_roster_entries_only_from_live_members():
    bus = InMemoryBus()
    me = bus.link(SWARM, 1)
    bus.inject(KEYS.roster(5), encode_state(state(5, 1.7e9)))  # nobody 5 is alive
    assert 5 not in me.roster() and me.counters().roster_not_live == 1


def test_a_far_future_timestamp_does_not_displace_the_real_neighbour():
    clock = ManualClock(start_s=100.0)
    bus = InMemoryBus(clock=clock.monotonic)
    me, real = bus.link(SWARM, 1), bus.link(SWARM, 3)
    me.set_neighbours(3, None)
    t = 1.7e9
    for k in range(50):
        real.publish_state(state(3, t + 0.02 * k, seq=k))
        bus.inject(KEYS.state(3), encode_state(state(3, t + 3600.0, seq=9_999)))  # forged
        clock.advance(0.02)
    got = me.latest(3)
    assert got is not None and got.state.seq == 49
    assert me.counters().state_implausible == 50


def test_an_impossible_jump_of_position_is_ignored_and_counted():
    clock = ManualClock(start_s=100.0)
    bus = InMemoryBus(clock=clock.monotonic)
    me, other = bus.link(SWARM, 1), bus.link(SWARM, 2)
    other.publish_roster(state(2, 1.7e9, (0.0, 0.0, -5.0)))
    clock.advance(0.1)
    other.publish_roster(state(2, 1.7e9 + 0.1, (40.0, 0.0, -5.0)))  # 400 m/s
    assert me.roster()[2].pos_ned_m == (0.0, 0.0, -5.0)
    assert me.counters().roster_implausible == 1
    clock.advance(1.0)  # the held entry is stale now: a drone whose estimate reset recovers
    other.publish_roster(state(2, 1.7e9 + 1.1, (40.0, 0.0, -5.0)))
    assert me.roster()[2].pos_ned_m == (40.0, 0.0, -5.0)


def test_command_counts_reach_the_snapshot():
    bus = InMemoryBus()
    me = bus.link(SWARM, 1)
    c = OperatorCommand("hold", None, 5, 1.7e9)
    bus.send_command(SWARM, c)
    bus.send_command(SWARM, c)  # a repeat: neither accepted twice nor refused
    bus.inject(KEYS.cmd(None), b"junk")
    snap = me.snapshot()
    assert (snap.cmd_accepted, snap.cmd_refused) == (1, 1)
    assert encode_command(c)  # encodable, for the record


def test_commands_are_told_apart_by_session_not_by_any_clock():
    """A laptop 10 min fast sends start; the same operator's land from a correct clock (a new
    session: another `companion swarm` run, or a second laptop under the same name) is taken,
    and so is a stop dated an hour before both; a replay within a session is still refused."""
    bus = InMemoryBus()
    me = bus.link(SWARM, 1)
    fast, right = 0x1234 << 32, 0x0042 << 32  # two sessions; the fast one's id is the higher
    start = OperatorCommand("start", None, fast | 1, 1.7e9 + 600.0, operator_id=7)
    land = OperatorCommand("land", None, right | 1, 1.7e9, operator_id=7)
    stop = OperatorCommand("stop", None, right | 2, 1.7e9 - 3600.0, operator_id=7)
    for c in (start, land, stop):
        bus.send_command(SWARM, c)
    assert [c.command for c in me.poll_commands()] == ["start", "land", "stop"]
    bus.send_command(SWARM, land)  # a capture of the land, after the stop of its session
    bus.send_command(SWARM, stop)  # and a repeat
    assert me.poll_commands() == []
    c = me.counters()
    assert (c.cmd_replayed, c.cmd_duplicate) == (1, 1)


def test_next_counter_is_one_random_session_and_a_sequence_without_the_clock(monkeypatch):
    from companion.link.swarm import zenoh_link
    from companion.link.swarm.command_gate import seq_of, session_of

    monkeypatch.setattr("time.time_ns", lambda: 0)  # a board with its clock at 1970
    a, b = zenoh_link.next_counter(), zenoh_link.next_counter()
    assert session_of(a) == session_of(b) != 0 and seq_of(b) == seq_of(a) + 1
