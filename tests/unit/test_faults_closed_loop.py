"""Faults in closed loop (the real shell on fakes and simulated time): a companion that dies
in the air leaves an obstacle the others never fly through; a network that splits."""

from __future__ import annotations

import math

import pytest

from companion.analysis.summary import summarize
from companion.config.load import parse_config
from companion.flight.machine import State
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm


def config(extra: dict | None = None):
    base = {"curve": {"type": "circle", "radius_m": 2.0}, "limits": {"join_speed_m_s": 2.0},
            "safety": {"orphan_timeout_s": 8.0}}
    for k, v in (extra or {}).items():
        base.setdefault(k, {}).update(v)
    return parse_config(base)


def orphan_flight(action: str) -> FakeSwarm:
    mode = "LAND" if action == "land" else "HOLD"
    s = FakeSwarm(config({"safety": {"orphan_action": action}}), 4,
                  autopilot=lambda i, home: FakeAutopilot(home_ned_m=home,
                                                          offboard_loss_mode=mode))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(10.0)
        s.min_flying_separation_m = math.inf  # from the kill on
        s.kill(2)
        await s.wait(1.0)
        for i in (1, 3, 4):
            assert s.drones[i].app.core.holding_for is not None
        await s.wait(30.0)

    s.play(scenario)
    return s


def test_an_orphan_that_hovers_holds_the_formation_then_lands_the_swarm():
    s = orphan_flight("hold")
    assert s.drones[2].autopilot.in_air  # PX4 holds it where it was
    assert [s.drones[i].exit_code for i in (1, 3, 4)] == [0, 0, 0]  # the others landed
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
    lines = s.drones[1].lines
    assert any("obstacle: drone 2 lost in the air" in x for x in lines)
    assert any("may still hover there" in x for x in lines)


def test_an_orphan_that_lands_holds_the_formation_then_the_rest_fly_on():
    s = orphan_flight("land")
    assert not s.drones[2].autopilot.in_air  # PX4 landed it
    for i in (1, 3, 4):
        d = s.drones[i]
        assert d.state is State.FORMATION and d.app.core.holding_for is None
        assert d.app.core.n_live == 3
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
    last = [r for r in s.rows() if r.state == "formation" and r.t_s > s.rows()[-1].t_s - 5]
    log = s.log()
    assert summarize(log.select(log.columns["t_s"] > last[0].t_s)).final_spacing_error_pct < 5


def test_a_held_drone_is_an_obstacle_the_formation_waits_for():
    s = FakeSwarm(config(), 3)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.min_flying_separation_m = math.inf
        s.command("hold", target=2)
        await s.wait(20.0)
        assert s.drones[2].state is State.HOLDING
        assert all(s.drones[i].app.core.holding_for for i in (1, 3))
        s.command("start", target=2)
        assert await s.until(lambda: s.all_in(State.FORMATION), 30.0)
        await s.wait(2.0)
        assert not any(s.drones[i].app.core.holding_for for i in (1, 3))

    s.play(scenario)
    assert s.min_flying_separation_m > 1.0


def test_a_partition_that_does_not_heal_lands_both_sides():
    """Even where every PX4 would land an orphan (the others could fly on around it)."""
    s = FakeSwarm(config({"safety": {"orphan_action": "land"}}), 6,
                  autopilot=lambda i, home: FakeAutopilot(home_ned_m=home,
                                                          offboard_loss_mode="LAND"))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 90.0)
        s.bus.partition({1, 2, 3}, {4, 5, 6}, SWARM_NAME)
        await s.wait(2.0)
        assert all(d.app.core.holding_for for d in s.drones.values())
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0] * 6
    assert any("the partition did not heal" in x for x in s.drones[1].lines)


def test_a_partition_that_heals_flies_on():
    s = FakeSwarm(config(), 6)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 90.0)
        s.bus.partition({1, 2, 3}, {4, 5, 6}, SWARM_NAME)
        await s.wait(3.0)
        s.bus.heal(SWARM_NAME)
        await s.wait(15.0)
        assert s.all_in(State.FORMATION)
        assert not any(d.app.core.holding_for for d in s.drones.values())

    s.play(scenario)


SWARM_NAME = "unit"


def test_a_hold_anywhere_holds_everyone_who_hears_it_and_nobody_passes_it_on():
    """Only drones 2 and 4 lose each other: their own pictures hold; 1 and 3 see nothing
    wrong, but hold for them (holding.py), and all fly on together when the pair relinks."""
    from companion.link.swarm.wire import FORMATION_HELD

    s = FakeSwarm(config(), 4)

    def sent_held(i: int) -> bool:  # as the roster shows it to drone 1 (or 2, for drone 1)
        rx = s.drones[2 if i == 1 else 1].app.link.snapshot().roster[i]
        return bool(rx.state.autopilot_flags & FORMATION_HELD)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.min_flying_separation_m = math.inf
        s.bus.partition({2}, {4}, SWARM_NAME)
        await s.wait(4.0)
        cores = {i: s.drones[i].app.core for i in (1, 2, 3, 4)}
        assert cores[2].holds_own and cores[4].holds_own
        assert sent_held(2) and sent_held(4)
        for i in (1, 3):
            assert not cores[i].holds_own and not sent_held(i)  # not passed on
            assert cores[i].holding_for == "drone 2's formation holds", cores[i].holding_for
        phases = {i: s.drones[i].app.core.ref_ned_m for i in (1, 3)}
        await s.wait(1.0)
        for i in (1, 3):  # held: its reference on the curve stays put
            assert math.dist(s.drones[i].app.core.ref_ned_m, phases[i]) < 0.01
        s.bus.heal(SWARM_NAME)
        await s.wait(10.0)
        assert s.all_in(State.FORMATION)
        assert not any(d.app.core.holding_for for d in s.drones.values())
        assert not any(sent_held(i) for i in (1, 2, 3, 4))

    s.play(scenario)
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
    assert any("formation holds: drone 2's formation holds" in x for x in s.drones[1].lines)


def test_a_failsafe_land_lost_with_the_link_is_sent_again_until_it_lands():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        d.autopilot.link_up = False  # a 3 s MAVLink cut: the land cannot get through
        await s.wait(3.0)
        assert d.state is State.FAILSAFE and d.autopilot.mode != "LAND"
        d.autopilot.link_up = True
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    assert s.exit_codes() == [1] and not d.autopilot.armed
    assert any("land not confirmed" in x and "sending it again" in x for x in d.lines)
    assert any(x == "autopilot in LAND, as commanded" for x in d.lines)


def test_a_refused_land_is_retried():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        d.autopilot.refuse.add("land")
        s.command("land")
        await s.wait(12.0)  # leaving, then land refused twice or more
        assert d.state is State.LANDING
        d.autopilot.refuse.discard("land")
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    assert s.exit_codes() == [0] and d.autopilot.calls.count("land") >= 3


def test_a_jump_of_the_position_estimate_is_noticed_and_a_large_one_fails_safe():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        d.autopilot.pos[0] += 1.0  # a 1 m EKF reset: noted, flown on
        await s.wait(2.0)
        assert d.state is State.FORMATION
        d.autopilot.pos[0] += 5.0  # 5 m: not trusted
        await s.wait(1.0)
        assert d.state is State.FAILSAFE

    s.play(scenario)
    notes = [x for x in d.lines if x.startswith("position estimate jumped")]
    assert len(notes) == 2 and "flown on" in notes[0] and "failsafe" in notes[1]


def test_a_killed_companion_started_again_rejoins_its_flying_vehicle():
    s = FakeSwarm(config(), 4, autopilot=lambda i, home: FakeAutopilot(
        home_ned_m=home, offboard_loss_mode="HOLD"))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(5.0)
        s.min_flying_separation_m = math.inf  # from the kill on
        s.kill(2)
        await s.wait(3.0)
        assert s.drones[2].autopilot.in_air
        s.restart(2)
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(10.0)
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    again = s.drones[2]
    assert any("armed and in the air already: rejoining" in x for x in again.lines)
    calls = again.autopilot.calls  # the vehicle's whole life: armed and took off once
    assert (calls.count("arm"), calls.count("takeoff"), calls.count("start_offboard")) == (1, 1, 2)
    assert again.exit_code == 0
    assert any("obstacle: drone 2 is back" in x for x in s.drones[1].lines)
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m


def test_a_live_drone_in_the_air_outside_the_flying_states_is_an_obstacle():
    from companion.drone.obstacles import ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AP_IN_AIR, AgentState

    watch = ObstacleWatch(20.0)
    ready = AgentState(agent_id=2, seq=1, time_s=0.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                       flight_state=int(State.READY), n_live=4, pos_error_m=0.0,
                       pos_ned_m=(1.0, 2.0, -5.0), autopilot_flags=AP_IN_AIR)
    grounded = AgentState(agent_id=3, seq=1, time_s=0.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                          flight_state=int(State.READY), n_live=4, pos_error_m=0.0,
                          pos_ned_m=(1.0, 9.0, 0.0))
    pic, _ = watch.update(LinkSnapshot(), {2: Received(ready, 0.0), 3: Received(grounded, 0.0)},
                          0.0)
    assert pic.positions == [(1.0, 2.0, -5.0)]
    assert pic.hold_reason == "drone 2 is out of formation in the air"


def test_a_live_drone_gone_silent_holds_the_formation_and_lands_it_past_the_timeout():
    from companion.drone.obstacles import ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AgentState

    watch = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0)
    flying = AgentState(agent_id=2, seq=1, time_s=0.0, phase_rad=0.0, phase_rate_rad_s=0.2,
                        flight_state=int(State.FORMATION), n_live=3, pos_error_m=0.0,
                        pos_ned_m=(1.0, 2.0, -5.0))
    heard = Received(flying, 10.0)

    def tick(now_s: float, rx: Received = heard):
        link = LinkSnapshot(live=frozenset({1, 2}), roster={2: rx})
        return watch.update(link, {}, now_s)

    pic, notes = tick(10.5)
    assert pic.hold_reason is None and not notes
    pic, notes = tick(11.2)  # 1.2 s without news; its liveliness is still there
    assert pic.hold_reason == "drone 2 silent (an obstacle)" and pic.positions == [(1.0, 2.0, -5.0)]
    assert notes and "silent for 1.2 s" in notes[0]
    pic, _ = tick(25.0)
    assert pic.hold_reason is not None and pic.land_reason is None
    pic, _ = tick(31.5)
    assert pic.land_reason == "drone 2 silent for 20 s"
    pic, notes = tick(32.0, Received(flying, 31.9))  # heard again
    assert pic.hold_reason is None and notes == ["obstacle: drone 2 heard again"]
    tick(34.0, Received(flying, 31.9))  # silent again, then its lease runs out: lost, not heard
    gone = LinkSnapshot(live=frozenset({1}), lost={2: Received(flying, 31.9)})
    pic, notes = watch.update(gone, {}, 35.0)
    assert notes == ["obstacle: drone 2 lost in the air at (1.0, 2.0, -5.0) m; the formation "
                     "holds"], notes


def test_an_orphan_is_pictured_where_its_last_velocity_carries_it_decaying():
    from companion.drone.obstacles import ORPHAN_BRAKE_S, ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AgentState

    watch = ObstacleWatch(20.0, own_id=1)

    def state(t_s: float, north_m: float) -> AgentState:
        return AgentState(agent_id=2, seq=1, time_s=t_s, phase_rad=0.0, phase_rate_rad_s=0.2,
                          flight_state=int(State.FORMATION), n_live=3, pos_error_m=0.0,
                          pos_ned_m=(north_m, 0.0, -5.0))

    a, b = Received(state(100.0, 0.0), 10.0), Received(state(100.1, 0.1), 10.1)  # 1 m/s north
    for rx, now in ((a, 10.0), (b, 10.1)):
        watch.update(LinkSnapshot(live=frozenset({1, 2}), roster={2: rx}), {2: rx}, now)
    lost = LinkSnapshot(live=frozenset({1}), lost={2: b})
    pic, notes = watch.update(lost, {}, 10.6)
    assert "obstacle: drone 2 lost in the air" in notes[0]
    expect = 0.1 + 1.0 * ORPHAN_BRAKE_S * (1.0 - math.exp(-0.5 / ORPHAN_BRAKE_S))
    assert pic.positions[0][0] == pytest.approx(expect) and pic.positions[0][1:] == (0.0, -5.0)
    pic, _ = watch.update(lost, {}, 30.0)  # it stopped (PX4 braked): at most v·τ further
    assert pic.positions[0][0] == pytest.approx(0.1 + ORPHAN_BRAKE_S)


def cut_while_leaving(extra: dict, cut_s: float, heal: bool, land_again: bool = False
                      ) -> tuple[FakeSwarm, dict]:
    """Drone 2 is sent to land, and its link is cut once it climbs: it holds where it is.
    Its vehicles do with an orphan what ``safety.orphan_action`` (if given) says."""
    mode = "LAND" if extra.get("safety", {}).get("orphan_action") == "land" else "HOLD"
    s = FakeSwarm(config(extra), 4,
                  autopilot=lambda i, home: FakeAutopilot(home_ned_m=home,
                                                          offboard_loss_mode=mode))
    seen: dict = {}

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.min_flying_separation_m = math.inf
        s.command("land", target=2)
        d = s.drones[2]
        assert await s.until(lambda: d.state is State.LEAVING
                             and d.autopilot.vel[2] < -0.3, 10.0)  # climbing
        s.bus.partition({2}, {1, 3, 4}, SWARM_NAME)
        assert await s.until(lambda: d.app.core.leave.held_at is not None, 5.0)
        seen["held_at"] = tuple(d.autopilot.pos)
        await s.wait(cut_s)
        seen["after_cut"] = tuple(d.autopilot.pos)
        seen["state_after_cut"] = d.state
        seen["others_holding"] = [s.drones[i].app.core.holding_for for i in (1, 3, 4)]
        if heal:
            s.bus.heal(SWARM_NAME)
        if land_again:  # the operator's land reaches it, cut off as it is
            s.command("land", target=2)
        await s.wait(40.0)

    s.play(scenario)
    return s, seen


def test_a_leaving_drone_cut_off_holds_where_it_is_and_leaves_on_when_it_hears_again():
    s, seen = cut_while_leaving({}, 6.0, heal=True)
    d = s.drones[2]
    assert math.dist(seen["held_at"], seen["after_cut"]) < 0.5, seen  # it held, blind
    assert seen["state_after_cut"] is State.LEAVING
    assert all(seen["others_holding"]), seen  # the others hold for the unheard leaver
    assert any("holding here until it does" in x for x in d.lines)
    assert any("hears the swarm again; leaving on" in x for x in d.lines)
    assert d.exit_code == 0 and not d.autopilot.in_air
    assert math.dist(d.autopilot.pos[:2], d.autopilot.home_ned_m[:2]) < 0.5  # landed at home
    assert any("obstacle: drone 2 silent" in x or "obstacle: drone 2 lost" in x
               for x in s.drones[1].lines)
    assert all(s.drones[i].state is State.FORMATION for i in (1, 3, 4))
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m


@pytest.mark.parametrize("action", ["land", "hold"])
def test_a_leaving_drone_cut_off_past_the_orphan_timeout_does_what_the_others_expect(action):
    s, seen = cut_while_leaving({"safety": {"orphan_action": action}}, 12.0, heal=False)
    d = s.drones[2]
    assert any(f"heard nobody for 8 s; {action} here" in x for x in d.lines), d.lines[-5:]
    if action == "land":  # down where it held, not at home; the others fly on
        assert not d.autopilot.in_air and d.exit_code == 0
        assert math.dist(d.autopilot.pos[:2], seen["held_at"][:2]) < 0.5
        assert all(s.drones[i].state is State.FORMATION for i in (1, 3, 4))
    else:  # PX4 Hold, where the others last heard of it; they land the swarm
        assert d.state is State.HOLDING and d.autopilot.mode == "HOLD" and d.autopilot.in_air
        assert [s.drones[i].exit_code for i in (1, 3, 4)] == [0, 0, 0]
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m


def test_a_hold_the_autopilot_takes_late_is_bridged_by_a_stop_not_the_last_setpoint():
    """PX4 answers the hold 2 s late: meanwhile it is still in offboard, and without a stream
    would fly the last setpoint on (an acceleration of about zero at cruise: on at speed)."""
    s = FakeSwarm(config(), 1, autopilot=lambda i, home: FakeAutopilot(
        home_ned_m=home, delay_s={"hold": 2.0}))
    ap = s.drones[1].autopilot
    seen: dict = {}

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(5.0)
        seen["before_m_s"] = math.hypot(*ap.vel)
        s.command("hold")
        await s.wait(0.9)
        seen["mode"], seen["after_m_s"] = ap.mode, math.hypot(*ap.vel)
        await s.wait(3.0)
        seen["then"] = ap.mode

    s.play(scenario)
    assert seen["before_m_s"] > 0.2, seen  # flying the formation
    assert seen["mode"] == "OFFBOARD" and seen["after_m_s"] < 0.1, seen  # stopped meanwhile
    assert seen["then"] == "HOLD" and s.drones[1].state is State.HOLDING, seen


def test_an_unheard_leaving_drone_blocks_its_column_up_to_its_layer_until_seen_again():
    """Lost while leaving: the column from its layer's height down, where it was, is in the
    way (it may climb on, hearing what this drone does not); with ``orphan_action = "hold"``
    it stays in the picture past the timeout, while the swarm lands around it."""
    from companion.drone.leaving import layer_altitude_m, path_clear
    from companion.drone.obstacles import ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AgentState

    watch = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0, curve_top_m=6.0)
    leaving = AgentState(agent_id=2, seq=1, time_s=100.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                         flight_state=int(State.LEAVING), n_live=3, pos_error_m=0.0,
                         pos_ned_m=(1.0, 0.0, -5.0), layer=2)
    rx = Received(leaving, 10.0)
    watch.update(LinkSnapshot(live=frozenset({1, 2}), roster={2: rx}), {2: rx}, 10.0)
    lost = LinkSnapshot(live=frozenset({1}), lost={2: rx})
    pic, notes = watch.update(lost, {}, 11.0)
    assert notes and "obstacle: drone 2 lost in the air" in notes[0]
    top = (1.0, 0.0, -layer_altitude_m(2, 6.0))
    assert pic.columns == [top] and pic.positions == [(1.0, 0.0, -5.0)]
    assert pic.hold_reason is not None
    crossing_low = ((-3.0, 0.0, -layer_altitude_m(1, 6.0)), (5.0, 0.0, -layer_altitude_m(1, 6.0)))
    assert not path_clear(*crossing_low, pic.columns, 1.5)  # a lower layer's way waits
    pic, _ = watch.update(lost, {}, 31.5)  # forgotten: the swarm lands ...
    assert pic.land_reason is not None and pic.hold_reason is None
    pic, _ = watch.update(lost, {}, 40.0)  # ... around it: still in the way
    assert pic.columns == [top] and pic.positions == [(1.0, 0.0, -5.0)]
    assert pic.land_reason is None and pic.hold_reason is None
    back = LinkSnapshot(live=frozenset({1, 2}), roster={2: Received(leaving, 41.0)})
    pic, _ = watch.update(back, {}, 41.0)  # seen again: its own news counts now
    assert not watch.hovering and pic.columns == []


def test_blind_is_a_cut_not_a_drone_that_died_before_the_rest_landed_and_went():
    """Blind (a leaving drone holds): those unheard in the air went quiet together with the
    last news of anyone. One that died earlier, the rest landed and gone, is not a cut: the
    last drone to leave then leaves (it held, and then hung in PX4 Hold, before)."""
    from companion.drone.obstacles import QUIET_TOGETHER_S, ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AgentState

    def state(i: int, t_s: float, st: State) -> AgentState:
        return AgentState(agent_id=i, seq=1, time_s=t_s, phase_rad=0.0, phase_rate_rad_s=0.2,
                          flight_state=int(st), n_live=3, pos_error_m=0.0,
                          pos_ned_m=(float(i), 0.0, -5.0))

    watch = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0)
    died = Received(state(3, 100.0, State.FORMATION), 10.0)
    watch.update(LinkSnapshot(live=frozenset({1}), lost={3: died}), {}, 11.0)  # an orphan
    landed = Received(state(2, 140.0, State.DONE), 40.0)
    alone = LinkSnapshot(live=frozenset({1}), lost={3: died, 2: landed})
    pic, _ = watch.update(alone, {}, 45.0)
    assert not pic.hears and not pic.blind
    pic, _ = watch.update(alone, {}, 60.0)  # forgotten, hovering still: not a cut either
    assert watch.hovering and not pic.blind

    cut = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0)
    a = Received(state(2, 150.0, State.FORMATION), 50.0)
    b = Received(state(3, 150.3, State.FORMATION), 50.0 + QUIET_TOGETHER_S / 2)
    cut.update(LinkSnapshot(live=frozenset({1, 2, 3}), roster={2: a, 3: b}), {}, 51.6)
    pic, _ = cut.update(LinkSnapshot(live=frozenset({1}), lost={2: a, 3: b}), {}, 53.0)
    assert not pic.hears and pic.blind


def test_a_held_formation_keeps_each_drone_at_its_point_of_the_curve_while_it_steps_aside():
    """A drone sent to land climbs through the held dumbbell: the drones in its way step aside
    and come back to the point of the curve they held (tracking the phase of wherever they
    were, two that stepped aside passed each other in phase and came back 0.6 m apart: 0.71 m,
    measured); each holds its own formation until it is back, and nobody comes within 1 m."""
    from companion.law.ops import wrap_2pi

    cfg = config({"curve": {"type": "dumbbell", "radius_m": 1.5}})
    s = FakeSwarm(cfg, 6)
    held: dict[int, float] = {}  # drone: the phase it held
    back: dict[int, float] = {}  # drone: how far its phase was from it when the hold ended
    stepped: set[int] = set()

    def watch(_dt_s: float) -> None:
        for i, d in s.drones.items():
            aside = d.app.core.aside
            if aside.spot is not None:
                stepped.add(i)
            if aside.held_phase_rad is not None:
                held[i] = aside.held_phase_rad
            elif i in held and i not in back:
                phase = d.app.core.ctl.phase(*d.autopilot.pos)
                back[i] = abs(math.remainder(wrap_2pi(phase - held[i]), 2.0 * math.pi))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 90.0)
        await s.wait(5.0)
        s.min_flying_separation_m = math.inf
        s.clock.on_advance.append(watch)
        s.command("land", target=3)
        assert await s.until(lambda: bool(stepped), 10.0)
        assert all(s.drones[i].app.core.holds_own for i in stepped)  # it holds the others
        assert await s.until(lambda: s.drones[3].exit_code is not None, 60.0)
        await s.wait(5.0)

    s.play(scenario)
    assert stepped - {3}, "nobody stepped aside: the test shows nothing"
    assert all(i in back and back[i] < 0.05 for i in stepped), (stepped, back)
    assert all(s.drones[i].state is State.FORMATION for i in (1, 2, 4, 5, 6))
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
    assert any("back at its point of the curve" in x for i in stepped for x in s.drones[i].lines)


def test_unheard_are_the_silent_and_the_partitioned_not_a_lone_orphan():
    """A silent drone or one lost in a partition may still fly (its companion lives): a climb
    keeps more room from it (leaving.UNHEARD_DRIFT_M); a lone orphan is held by PX4."""
    from companion.drone.obstacles import ObstacleWatch
    from companion.link.swarm.store import LinkSnapshot, Received
    from companion.link.swarm.wire import AgentState

    def rx(i: int, t_s: float) -> Received:
        st = AgentState(agent_id=i, seq=1, time_s=100.0 + t_s, phase_rad=0.0, phase_rate_rad_s=0.0,
                        flight_state=int(State.FORMATION), n_live=4, pos_error_m=0.0,
                        pos_ned_m=(float(i), 0.0, -5.0))
        return Received(st, t_s)

    watch = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0)
    heard = {i: rx(i, 10.0) for i in (2, 3, 4)}
    watch.update(LinkSnapshot(live=frozenset({1, 2, 3, 4}), roster=heard), heard, 10.0)
    pic, _ = watch.update(LinkSnapshot(live=frozenset({1, 2, 3, 4}), roster=heard), {}, 11.5)
    assert sorted(pic.unheard) == sorted(r.state.pos_ned_m for r in heard.values())  # silent
    watch = ObstacleWatch(20.0, own_id=1, silent_after_s=1.0)
    watch.update(LinkSnapshot(live=frozenset({1, 2, 3, 4}), roster=heard), heard, 10.0)
    alone = LinkSnapshot(live=frozenset({1, 3, 4}), roster={3: heard[3], 4: heard[4]},
                         lost={2: heard[2]})
    pic, _ = watch.update(alone, {3: heard[3], 4: heard[4]}, 10.5)
    assert pic.positions and pic.unheard == []  # a lone orphan: where PX4 holds it
    split = LinkSnapshot(live=frozenset({1, 4}), roster={4: heard[4]},
                         lost={2: heard[2], 3: heard[3]})
    pic, _ = watch.update(split, {4: heard[4]}, 10.8)
    assert sorted(pic.unheard) == [(2.0, 0.0, -5.0), (3.0, 0.0, -5.0)]  # a partition


def test_ten_drones_packed_closer_than_the_climb_keeps_never_walk_a_climb_down():
    """The default SITL dumbbell packs ten drones 0.9 m apart: a climb under a drone closer than
    CLIMB_KEEP_M waits where it is. Keeping that distance under the one above instead, each
    walked the one below it down; in CI the lowest was walked to the ground in offboard (it
    disarmed there, and its land failed)."""
    import tomllib

    from companion.config.load import DEFAULT_CONFIG

    s = FakeSwarm(parse_config(tomllib.loads(DEFAULT_CONFIG.read_text())), 10)
    began: dict[int, float] = {}
    lowest: dict[int, float] = {}  # NED down: larger is lower

    def watch(_dt_s: float) -> None:
        for i, d in s.drones.items():
            if d.state is State.LEAVING:
                z = d.autopilot.pos[2]
                began.setdefault(i, z)
                lowest[i] = max(lowest.get(i, z), z)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 120.0)
        await s.wait(10.0)
        s.clock.on_advance.append(watch)
        s.command("land")
        assert await s.until(s.all_exited, 150.0)

    s.play(scenario)
    assert s.exit_codes() == [0] * 10
    assert len(began) == 10
    assert all(lowest[i] - began[i] < 0.3 for i in began), {i: lowest[i] - began[i] for i in began}


def test_a_blind_px4_hold_resumes_leaving_once_it_hears_the_swarm_again():
    """Cut off while leaving past the orphan timeout (PX4 Hold: what its vehicle does), then
    the network heals: it resumes offboard and lands at home (it held in the air for good)."""
    s, seen = cut_while_leaving({"safety": {"orphan_action": "hold"}}, 12.0, heal=True)
    d = s.drones[2]
    assert seen["state_after_cut"] is State.HOLDING
    assert any("resuming offboard to leave by the transit layers" in x for x in d.lines)
    assert d.exit_code == 0 and not d.autopilot.in_air
    assert math.dist(d.autopilot.pos[:2], d.autopilot.home_ned_m[:2]) < 0.5  # landed at home
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m


def test_an_operator_land_reaching_a_blind_drone_lands_it_where_it_is_once_nothing_is_below():
    """Blind in PX4 Hold (nobody hears it), the operator's land gets through: it cannot fly
    its layers unseen, so it comes straight down where it holds — nothing is below it."""
    s, seen = cut_while_leaving({"safety": {"orphan_action": "hold"}}, 12.0, heal=False,
                                land_again=True)
    assert seen["state_after_cut"] is State.HOLDING
    d = s.drones[2]
    assert d.exit_code == 0 and not d.autopilot.in_air
    assert math.dist(d.autopilot.pos[:2], seen["held_at"][:2]) < 0.5  # down where it held
    assert any("nothing below: landing where it is" in x for x in d.lines), d.lines[-8:]
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m


@pytest.mark.parametrize("lands", [True, False])
def test_an_orphan_is_planned_by_what_its_own_px4_announced_not_by_the_config(lands):
    """No ``safety.orphan_action``: drone 2's PX4 lands an orphan (COM_OBL_RC_ACT 4) or holds
    it (5), the others' hold theirs; each drone announced its own. Killed, drone 2 is its
    column down until it must be down, then the rest fly on — or an obstacle where it hovers,
    and the swarm lands around it."""
    s = FakeSwarm(config(), 4, autopilot=lambda i, home: FakeAutopilot(
        home_ned_m=home, offboard_loss_mode="LAND" if lands and i == 2 else "HOLD"))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(5.0)
        s.min_flying_separation_m = math.inf
        s.kill(2)
        await s.wait(40.0)

    s.play(scenario)
    lines = s.drones[1].lines
    if lands:
        assert any("drone 2 must be down by now (its PX4 lands an orphan)" in x for x in lines)
        assert all(s.drones[i].state is State.FORMATION for i in (1, 3, 4))
        assert not s.drones[2].autopilot.in_air
    else:
        assert any("may still hover there (its PX4 holds an orphan)" in x for x in lines)
        assert [s.drones[i].exit_code for i in (1, 3, 4)] == [0, 0, 0]
        assert s.drones[2].autopilot.in_air  # PX4 Hold keeps it up there
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
