"""Every land ends on the ground by a safe path (drone/air_hold.py), in closed loop on fakes.

Separation here is the ground-inclusive figure: a flying vehicle and any other, landed or not
(:attr:`FakeSwarm.min_flying_separation_m`, every time step from the true positions).
"""

from __future__ import annotations

import math

from companion.config.load import parse_config
from companion.flight.machine import State
from companion.testing.fake_swarm import FakeSwarm


def stacked(s: FakeSwarm, within_m: float = 0.3) -> tuple[int, int] | None:
    """Two airborne drones one above the other (closer than ``within_m`` sideways), if any."""
    up = [(i, d.autopilot.pos) for i, d in s.drones.items() if d.autopilot.in_air]
    for k, (i, a) in enumerate(up):
        for j, b in up[k + 1:]:
            if math.hypot(a[0] - b[0], a[1] - b[1]) < within_m:
                return i, j
    return None


def test_land_after_a_hold_at_the_crossing_leaves_by_the_layers_not_onto_the_drone_below():
    """Four drones on the dumbbell; the operator's hold comes while two are stacked at the
    crossing, then a land: they resume offboard and leave through the layers (land in place
    put the upper one 0.10 m from the lower, landed one)."""
    cfg = parse_config({"swarm": {"drones": [1, 2, 3, 4]}})
    s = FakeSwarm(cfg, 4)
    pair: list[tuple[int, int]] = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 90.0)
        assert await s.until(lambda: stacked(s) is not None, 40.0)
        pair.append(stacked(s) or (0, 0))
        s.command("hold")
        assert await s.until(lambda: s.all_in(State.HOLDING), 3.0)
        await s.wait(6.0)
        s.command("land")
        assert await s.until(lambda: any(st is State.LEAVING for st in s.states()), 3.0)
        assert await s.until(s.all_exited, 120.0)

    s.play(scenario)
    assert s.exit_codes() == [0, 0, 0, 0]
    assert s.min_flying_separation_m >= cfg.safety.min_separation_m, (
        pair, s.min_flying_separation_m)
    for d in s.drones.values():  # each came down over its own take-off spot
        assert math.dist(d.autopilot.pos[:2], d.autopilot.home_ned_m[:2]) < 0.6
        assert any("resum" in ln or "holding → leaving" in ln or "land: holding" in ln
                   for ln in d.lines), d.lines[-20:]


def test_offboard_refused_on_the_way_down_holds_retries_then_lands_where_it_is():
    """PX4 refuses offboard after a hold: PX4 Hold again, three tries 3 s apart, then it
    cannot fly its way down and lands where it is (nothing below it) — a land always ends on
    the ground, and says why."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0}})
    s = FakeSwarm(cfg, 2)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.command("hold")
        assert await s.until(lambda: s.all_in(State.HOLDING), 3.0)
        s.drones[1].autopilot.refuse.add("start_offboard")
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    d = s.drones[1]
    assert s.exit_codes() == [0, 0]
    assert d.autopilot.calls.count("start_offboard") == 1 + 1 + 3  # join, land, 3 tries
    assert any("holding: offboard refused: cannot fly its way down; nothing below: landing "
               "where it is" in ln for ln in d.lines), d.lines[-10:]
    assert not d.autopilot.in_air
    assert s.min_flying_separation_m >= cfg.safety.min_separation_m


def test_a_drone_waiting_to_land_where_it_is_leaves_by_the_layers_once_it_hears_again():
    """Cut off, it wanted to come straight down but a drone may be below it (it waits in PX4
    Hold); the network heals: it resumes offboard and leaves by the layers instead of waiting
    for the column below to clear for good."""
    from companion.drone.air_hold import AirHold, HoldWhy
    from companion.flight.machine import Input

    hold = AirHold()
    hold.entered(State.LEAVING, Input.LAND, blind=True)
    assert hold.land_here
    assert hold.leaving(None, held=True, blind=True, clear_below=False) is None
    assert hold.why is HoldWhy.BELOW
    hold.hold(HoldWhy.BLIND)  # past the orphan timeout: PX4 Hold
    # still cut off: offboard again, to step aside from what is below (aside_spot)
    assert hold.decide(State.HOLDING, 100.0, hears=False, clear_below=False) is Input.LAND
    assert hold.decide(State.HOLDING, 101.0, hears=False, clear_below=False) is None  # 3 s apart
    assert hold.decide(State.HOLDING, 103.5, hears=True, clear_below=False) is Input.LAND
    assert not hold.land_here  # it hears the swarm: the layers
    assert hold.decide(State.HOLDING, 104.0, hears=True, clear_below=True) is None
    assert hold.decide(State.HOLDING, 106.5, hears=True, clear_below=True) is Input.LAND


def test_a_drone_with_one_landed_below_it_steps_aside_to_land_where_nothing_is_below():
    from companion.drone.air_hold import ASIDE_SHARE, aside_spot, nothing_below

    me, landed, other = (0.0, 0.0, -4.0), (0.2, 0.0, 0.0), (3.0, 0.0, -4.0)
    assert not nothing_below(me, [landed, other], 1.5)
    spot = aside_spot(me, [landed, other], 1.5)
    assert spot is not None and spot[2] == me[2]
    assert nothing_below(spot, [landed, other], 1.5)
    assert math.hypot(spot[0] - landed[0], spot[1] - landed[1]) >= ASIDE_SHARE * 1.5 - 1e-9
    assert spot[0] < landed[0]  # the side with the most room from the other drone
    assert aside_spot(me, [other], 1.5) is None  # nothing below: no step
    assert aside_spot(me, [landed, (math.nan, 0.0, 0.0)], 1.5) is None  # unknown: stay
