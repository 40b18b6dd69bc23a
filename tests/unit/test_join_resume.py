"""A join that a hold stopped on its legs (companion/drone/joining.py, ``JoinLegs``): resumed
where the formation still waits for it, and a drone above it in its column waiting for it while
it is in the way; in closed loop on the fakes (simulated time), and the decision alone."""

from __future__ import annotations

import pytest

from companion.config.load import parse_config
from companion.drone.joining import JoinLegs, JoinPlan, join_slots
from companion.flight.machine import State
from companion.law.safety import highest_altitude_m
from companion.testing.fake_swarm import FakeSwarm
from tests.unit.test_overload import StarvedClock

THREE = {"swarm": {"drones": [1, 2, 3]}}
FORMATION, HOLDING = int(State.FORMATION), int(State.HOLDING)


def fly_with_a_hold_on_the_way_down(held_s: float, then: str) -> tuple[FakeSwarm, float]:
    """Three drones join; drone 3 (the lowest slot of the column it shares with drone 2)
    overloads as it starts down onto its slot, holds, and after ``held_s`` the operator says
    ``then`` to it; the others form. The swarm and its closest approach (true positions)."""
    cfg = parse_config(THREE)
    s = FakeSwarm(cfg, 3)
    starved = StarvedClock(s.clock)
    s.drones[3].app.clock = starved

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: any("descend onto its slot" in line
                                         for line in s.drones[3].lines), 90.0)
        starved.starved = True
        assert await s.until(lambda: s.drones[3].state is State.HOLDING, 10.0)
        starved.starved = False
        await s.wait(held_s)
        s.command(then, target=3)
        stay = (1, 2, 3) if then == "start" else (1, 2)
        assert await s.until(lambda: all(s.drones[i].state is State.FORMATION for i in stay),
                             120.0)
        s.command("land")
        assert await s.until(s.all_exited, 120.0)

    s.play(scenario)
    return s, s.min_flying_separation_m


@pytest.mark.parametrize("held_s", [1.0, 40.0])  # 40 s: past the join's 30 s waits
def test_a_drone_held_on_its_way_down_resumes_it_and_the_one_above_waits(held_s):
    """Before, the resumed join climbed back to its layer into drone 2 coming down its column
    (0.69 m), or drone 2 came down beside the held one (0.74 m)."""
    s, closest = fly_with_a_hold_on_the_way_down(held_s, "start")
    assert s.exit_codes() == [0, 0, 0]
    assert closest >= s.cfg.safety.min_separation_m, closest
    assert "join: resumed: descend onto its slot" in s.drones[3].lines
    assert any(line.startswith("join: drone 3 (holding) is in the way of its descent")
               for line in s.drones[2].lines), s.drones[2].lines


def test_a_drone_held_on_its_way_down_then_landed_is_not_passed_in_its_column():
    """Landed from there it climbs to its transit layer first; before, drone 2 came down its
    column past it (0.69 m)."""
    s, closest = fly_with_a_hold_on_the_way_down(1.0, "land")
    assert s.exit_codes() == [0, 0, 0]
    assert closest >= s.cfg.safety.min_separation_m, closest
    said = [line for line in s.drones[2].lines if "is in the way of its descent" in line]
    assert said and said[0].startswith("join: drone 3 (holding)"), said  # then leaving


def legs_stopped_at(leg: int) -> tuple[JoinLegs, dict, float, object]:
    """Drone 3's join of three, its legs stopped at ``leg``; its slots, curve top, controller."""
    cfg = parse_config(THREE)
    ctl = cfg.controller()
    top = highest_altitude_m(ctl.curve, ctl.frame)
    slots = join_slots((1, 2, 3), ctl.curve, ctl.frame, top, cfg.limits.geofence_max_altitude_m)
    assert slots is not None
    legs = JoinLegs(3, slots, top)
    legs.plan, legs.decided = JoinPlan(3, slots, 0.0, leg=leg), True
    legs.reset()  # held, then the operator's start: a new join
    return legs, slots, top, ctl


def test_legs_resume_above_the_curve_and_on_the_way_down_with_the_formation_at_its_slots():
    legs, slots, _top, ctl = legs_stopped_at(1)
    at_layer = (0.0, 0.0, slots[3].layer_down_m)
    others = {1: (FORMATION, slots[1].entry_ned_m), 2: (HOLDING, slots[2].entry_ned_m)}
    assert legs.flying(ctl, 5.0, others, at_layer)
    assert legs.plan is not None and legs.plan.leg == 1
    assert legs.plan.notes[-1] == "join: resumed: cross to above its slot"


def test_a_formation_moved_on_from_its_slots_or_a_climb_below_the_top_join_by_the_law():
    legs, slots, top, ctl = legs_stopped_at(0)
    moved = slots[1].entry_ned_m[0] + 2.0, *slots[1].entry_ned_m[1:]
    high = (0.0, 0.0, -(top + 1.0))
    assert not legs.flying(ctl, 5.0, {1: (FORMATION, moved)}, high)
    assert legs.plan is None  # the formation law, as a late drone's join
    legs, slots, top, ctl = legs_stopped_at(0)
    low = (-5.0, 2.5, -(top - 2.0))  # on its climb, under the curve's top: nobody waits
    assert not legs.flying(ctl, 5.0, {1: (FORMATION, slots[1].entry_ned_m)}, low)
    legs, slots, top, ctl = legs_stopped_at(0)
    assert legs.flying(ctl, 5.0, {1: (int(State.JOINING), slots[1].entry_ned_m)}, low)
    assert legs.plan is not None and legs.plan.leg == 0  # nobody formed: it climbs on
