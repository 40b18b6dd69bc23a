"""The deconflicted join from the ground (companion/drone/joining.py): slots and layers, the
waits, and ten drones from one row of take-off spots in closed loop (fakes, simulated time)."""

from __future__ import annotations

import itertools
import math

import pytest

from companion.config.load import parse_config
from companion.drone.joining import (
    COLUMN_NEAR_M,
    JOIN_LAYER_GAP_M,
    JoinPlan,
    formation_flying,
    in_layers,
    join_slots,
)
from companion.flight.machine import State
from companion.law.safety import highest_altitude_m
from companion.testing.fake_swarm import FakeSwarm

TEN = list(range(1, 11))


def ten_drone_config(**swarm):
    return parse_config({"curve": {"radius_m": 2.0}, "swarm": {"drones": TEN, **swarm}})


def slots_of(cfg):
    ctl = cfg.controller()
    top = highest_altitude_m(ctl.curve, ctl.frame)
    return join_slots(cfg.swarm.drones, ctl.curve, ctl.frame, top,
                      cfg.limits.geofence_max_altitude_m), top


def test_slots_are_evenly_spaced_and_layers_ordered_like_their_entry_points():
    slots, top = slots_of(ten_drone_config())
    assert slots is not None and sorted(slots) == TEN
    layers = sorted(-s.layer_down_m for s in slots.values())
    assert layers[0] == top + JOIN_LAYER_GAP_M
    assert all(abs(b - a - JOIN_LAYER_GAP_M) < 1e-9 for a, b in itertools.pairwise(layers))
    for i in TEN:  # an entry point above another: its layer is above that one's too
        for j in TEN:
            a, b = slots[i], slots[j]
            if a.entry_ned_m[2] < b.entry_ned_m[2] - 1e-9:
                assert a.layer_down_m < b.layer_down_m
    pts = [s.entry_ned_m for s in slots.values()]
    assert min(math.dist(p, q) for k, p in enumerate(pts) for q in pts[k + 1:]) >= 1.0


def test_no_slots_when_the_layers_do_not_fit_under_the_ceiling_or_for_one_drone():
    cfg = ten_drone_config()
    ctl = cfg.controller()
    top = highest_altitude_m(ctl.curve, ctl.frame)
    assert join_slots(cfg.swarm.drones, ctl.curve, ctl.frame, top, top + 5.0) is None
    assert join_slots((3,), ctl.curve, ctl.frame, top, 100.0) is None


def test_a_leg_waits_for_the_others_then_gives_up_after_the_timeout():
    slots, _ = slots_of(ten_drone_config())
    assert slots is not None
    plan = JoinPlan(1, slots, 0.0)
    mine = slots[1]
    at_layer = (-5.0, 0.0, mine.layer_down_m)
    others = {2: (int(State.TAKING_OFF), (-5.0, 2.5, -2.5))}
    cfg = ten_drone_config()
    ctl = cfg.controller()
    for t in (0.0, 10.0):
        plan.step(t, at_layer, (0.0, 0.0, 0.0), others, ctl.gains, ctl.limits, (0.0, 0.0, 0.0))
        assert plan.leg == 0
    assert any("waiting for drone 2" in n for n in plan.notes)
    plan.step(31.0, at_layer, (0.0, 0.0, 0.0), others, ctl.gains, ctl.limits, (0.0, 0.0, 0.0))
    assert plan.leg == 1 and any("not ready after" in n for n in plan.notes)


def test_a_drone_seen_having_done_the_leg_counts_while_it_wanders_in_gusts():
    """In 5 m/s of gusty wind a held drone wanders more than AT_M about its point: seen over
    its entry once, it counts until the next leg (ten were never all within it at once)."""
    slots, _ = slots_of(ten_drone_config())
    assert slots is not None
    cfg = ten_drone_config()
    ctl = cfg.controller()
    still = (0.0, 0.0, 0.0)
    plan = JoinPlan(1, slots, 0.0, leg=1)
    mine, theirs = slots[1], slots[2]
    over_mine = (mine.entry_ned_m[0], mine.entry_ned_m[1], mine.layer_down_m)
    e = theirs.entry_ned_m
    joining = int(State.JOINING)
    over = {2: (joining, (e[0] + 0.1, e[1], theirs.layer_down_m))}
    blown = {2: (joining, (e[0] + 0.6, e[1], theirs.layer_down_m))}  # a gust: 0.6 m off
    far = (over_mine[0] + 3.0, over_mine[1], over_mine[2])  # this one still crossing
    plan.step(0.0, far, still, over, ctl.gains, ctl.limits, still)
    assert plan.leg == 1
    plan.step(1.0, over_mine, still, blown, ctl.gains, ctl.limits, still)
    assert plan.leg == 2 and not any("waiting" in n for n in plan.notes)
    # never seen over it: waited for
    plan = JoinPlan(1, slots, 0.0, leg=1)
    plan.step(1.0, over_mine, still, blown, ctl.gains, ctl.limits, still)
    assert plan.leg == 1 and any("waiting for drone 2" in n for n in plan.notes)
    # seen over it while this one was still climbing: it has crossed, however far it wanders
    plan = JoinPlan(1, slots, 0.0)
    climbing = (-5.0, 0.0, mine.layer_down_m + 3.0)
    plan.step(0.0, climbing, still, over, ctl.gains, ctl.limits, still)
    plan.leg = 1
    plan.step(1.0, over_mine, still, blown, ctl.gains, ctl.limits, still)
    assert plan.leg == 2


def test_the_formation_holds_for_a_drone_coming_down_that_a_gust_blew_aside():
    slots, top = slots_of(ten_drone_config())
    assert slots is not None
    e = slots[2].entry_ned_m
    joining = int(State.JOINING)
    assert in_layers(slots, top, {2: (joining, (e[0] + 0.7, e[1], e[2] - 1.0))}) == 2
    assert in_layers(slots, top, {2: (joining, (e[0] + 1.5, e[1], e[2] - 1.0))}) is None
    assert in_layers(slots, top, {2: (joining, (e[0] + 0.7, e[1], e[2]))}) == 2  # settling
    assert in_layers(slots, top, {2: (int(State.FORMATION), (e[0] + 0.7, e[1], e[2]))}) is None


def test_drones_on_the_curve_hold_for_one_still_in_the_layers():
    slots, top = slots_of(ten_drone_config())
    assert slots is not None
    high = (0.0, 0.0, -(top + 3.0))
    assert in_layers(slots, top, {4: (int(State.JOINING), high)}) == 4
    assert in_layers(slots, top, {4: (int(State.FORMATION), high)}) is None
    # at its entry point and not yet in formation: still coming onto its slot (gusts held
    # such a drone 0.5-0.7 m off its slot, and a formation flying on came 0.45 m from it)
    assert in_layers(slots, top, {4: (int(State.JOINING), slots[4].entry_ned_m)}) == 4
    below = (*slots[4].entry_ned_m[:2], slots[4].entry_ned_m[2] + 0.5)
    assert in_layers(slots, top, {4: (int(State.JOINING), below)}) is None
    assert in_layers(slots, top, {5: (int(State.TAKING_OFF), (0.0, 0.0, -1.0))}) == 5
    e = min((s.entry_ned_m for s in slots.values()), key=lambda p: -p[2])  # the lowest entry
    low = next(i for i, s in slots.items() if s.entry_ned_m == e)
    coming_down = (e[0], e[1], e[2] - 1.0)  # over its entry, 1 m above it: below the top
    assert -coming_down[2] < top and in_layers(slots, top, {low: (int(State.JOINING),
                                                                  coming_down)}) == low
    beside = (e[0] + 1.0, e[1], e[2] - 1.0)  # a formation-law joiner near the curve
    assert in_layers(slots, top, {low: (int(State.JOINING), beside)}) is None


@pytest.mark.slow
def test_ten_drones_join_from_one_row_without_the_guard_and_never_closer_than_1_m():
    s = FakeSwarm(ten_drone_config(), 10)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 240.0)
        await s.wait(10.0)

    s.play(scenario, limit_s=400)
    assert s.min_flying_separation_m >= 1.0, s.min_flying_separation_m
    assert [d.app.core.guard.activations for d in s.drones.values()] == [0] * 10
    for d in s.drones.values():
        assert any("join: climb to its layer" in x for x in d.lines)
        assert any("join: at its slot" in x for x in d.lines)


def test_without_swarm_drones_the_join_is_the_formation_law_alone():
    s = FakeSwarm(parse_config({"curve": {"radius_m": 2.0}}), 3)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 120.0)

    s.play(scenario, limit_s=200)
    assert not any("join:" in x for d in s.drones.values() for x in d.lines)


def test_a_formation_flies_when_a_drone_is_in_it_or_held_on_the_curve_only():
    cfg = ten_drone_config()
    ctl = cfg.controller()
    slots, _ = slots_of(cfg)
    assert slots is not None
    on = slots[3].entry_ned_m
    beside = (on[0] + 0.5, on[1], on[2])  # held half a metre off its point: still on it
    at_layer = (on[0], on[1], slots[3].layer_down_m)
    climbing = (-5.0, 2.5, -2.0)  # held on its climb from the take-off row
    held, formation = int(State.HOLDING), int(State.FORMATION)
    assert formation_flying(ctl, {3: (formation, at_layer)}) == 3
    assert formation_flying(ctl, {3: (held, on)}) == 3
    assert formation_flying(ctl, {3: (held, beside)}) == 3
    assert formation_flying(ctl, {3: (held, at_layer), 4: (held, climbing)}) is None
    assert formation_flying(ctl, {3: (int(State.JOINING), on)}) is None
    assert formation_flying(ctl, {}) is None


@pytest.mark.slow
def test_a_drone_held_on_its_climb_leaves_the_others_join_deconflicted():
    """Overloaded drones went to PX4 Hold during a joint start, and everyone who took off
    after them joined by the formation law: two onto one point (30 drones on two cores)."""
    s = FakeSwarm(ten_drone_config(), 10, autostart=False)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.READY), 60.0)
        await s.wait(2.0)  # (a start is refused while a drone still listens to the swarm)
        s.command("start", 1)
        assert await s.until(lambda: s.drones[1].state is State.JOINING, 60.0)
        await s.wait(1.0)  # climbing towards its layer
        s.command("hold", 1)
        assert await s.until(lambda: s.drones[1].state is State.HOLDING, 10.0)
        for i in range(2, 11):
            s.command("start", i)
        assert await s.until(lambda: all(d.state is State.JOINING
                                         for i, d in s.drones.items() if i > 1), 60.0)
        await s.wait(5.0)

    s.play(scenario, limit_s=200)
    for i, d in s.drones.items():
        if i > 1:
            assert any("join: climb to its layer" in x for x in d.lines), (i, d.lines[-5:])


def test_the_upper_of_two_entry_points_in_one_column_descends_after_the_lower_is_down():
    cfg = ten_drone_config()
    ctl = cfg.controller()
    slots, _ = slots_of(cfg)
    assert slots is not None
    near = [(i, j) for i in TEN for j in TEN
            if slots[j].layer_down_m > slots[i].layer_down_m and math.hypot(
                slots[i].entry_ned_m[0] - slots[j].entry_ned_m[0],
                slots[i].entry_ned_m[1] - slots[j].entry_ned_m[1]) < COLUMN_NEAR_M]
    assert near, "the dumbbell's crossing puts two entry points in one column"
    upper, lower = near[0]
    over = {k: (s.entry_ned_m[0], s.entry_ned_m[1], s.layer_down_m) for k, s in slots.items()}
    zero = (0.0, 0.0, 0.0)
    under = {j for i, j in near if i == upper}

    def after_crossing(down):
        plan = JoinPlan(upper, slots, 0.0, leg=1)
        others = {k: (int(State.JOINING), slots[k].entry_ned_m if k in down else p)
                  for k, p in over.items() if k != upper}
        plan.step(1.0, over[upper], zero, others, ctl.gains, ctl.limits, zero)
        return plan

    waiting = after_crossing(under - {lower})  # the lower one still at its layer: wait
    assert waiting.leg == 1 and any(f"waiting for drone {lower}" in n for n in waiting.notes)
    assert after_crossing(under).leg == 2  # every one below in its column is down: descend
    alone = JoinPlan(lower, slots, 0.0, leg=1)  # the lower one waits for nobody above it
    others = {k: (int(State.JOINING), p) for k, p in over.items() if k != lower}
    alone.step(1.0, over[lower], zero, others, ctl.gains, ctl.limits, zero)
    assert alone.leg == 2


def test_the_column_is_the_cores_clearance_of_its_configured_separation():
    from companion.drone import DroneCore

    cfg = parse_config({"curve": {"radius_m": 2.0}, "swarm": {"drones": TEN},
                        "safety": {"min_separation_m": 0.8}})
    core = DroneCore(cfg, 1)
    assert core.join.column_m == core.clear_m == pytest.approx(1.5 * 0.8)
    assert core.join.flying(cfg.controller(), 0.0, {}, (0.0, 0.0, 0.0))
    assert core.join.plan is not None and core.join.plan.column_m == core.clear_m
