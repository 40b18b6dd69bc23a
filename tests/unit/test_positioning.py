"""The positioning rule (law/safety.py): the accuracy a formation's spacing needs, the
positioning that gives it, and what a drone does in the air when its accuracy degrades."""

import math

import pytest

from companion.drone.accuracy import DEGRADED_AFTER_S, AccuracyWatch, clearances
from companion.drone.guard import SeparationGuard
from companion.law.curves import make_curve
from companion.law.safety import (
    ACCURACY_SIGMAS,
    accuracy_needed_m,
    formation_min_separation_m,
    positioning_for,
    uncertainty_m,
)
from companion.link.autopilot.protocol import AutopilotStatus
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AgentState

#: docs/airframe.md's table (curve, N at radius 1.5 m): the spacing and the positioning needed.
TABLE = [("circle", 3, 2.60, "RTK fixed"), ("circle", 5, 1.76, "RTK fixed"),
         ("circle", 2, 3.00, "RTK float"), ("dumbbell", 3, 2.44, "RTK fixed"),
         ("dumbbell", 8, 1.11, "motion capture"), ("dumbbell", 10, 0.91, None),
         ("bernoulli", 3, 1.48, "RTK fixed"), ("gerono", 5, 1.69, "RTK fixed")]


@pytest.mark.parametrize(("curve", "n", "spacing_m", "system"), TABLE)
def test_the_table_of_what_each_curve_needs(curve, n, spacing_m, system):
    spacing = formation_min_separation_m(make_curve(curve, 1.5), n)
    assert spacing == pytest.approx(spacing_m, abs=0.005)
    assert positioning_for(accuracy_needed_m(spacing, 1.0)) == system


def test_the_rule_holds_the_separation_with_two_drones_off_by_their_bound():
    need = accuracy_needed_m(1.76, 1.0)
    assert need == pytest.approx(0.76 / 6.0)
    # two drones each off by the bound, straight at each other: exactly min_separation left
    assert 1.76 - 2 * uncertainty_m(need, need) == pytest.approx(1.0)
    assert uncertainty_m(0.1, 0.3) == pytest.approx(ACCURACY_SIGMAS * 0.3)
    assert uncertainty_m(math.nan, 0.2) == pytest.approx(0.6)
    assert math.isnan(uncertainty_m(math.nan, math.nan))
    assert positioning_for(-0.01) is None and positioning_for(math.inf) == "GNSS"


def test_a_degraded_accuracy_counts_after_its_grace_and_not_before():
    w = AccuracyWatch(need_m=0.1)
    ok, bad = AutopilotStatus(eph_m=0.02, epv_m=0.03), AutopilotStatus(eph_m=0.5, epv_m=0.75)
    assert w.check(ok, 0.0) == (False, None)
    assert w.check(bad, 1.0)[0] is False
    degraded, note = w.check(bad, 1.0 + DEGRADED_AFTER_S)
    assert degraded and "eph 0.50 m" in note and "holding, then leaving" in note
    assert w.check(AutopilotStatus(), 5.0) == (True, None)  # not reported: nothing to judge
    back, note = w.check(ok, 6.0)
    assert not back and "again" in note


def test_the_guard_keeps_a_degraded_drone_its_uncertainty_further():
    here, there = (0.0, 0.0, -5.0), (1.5, 0.0, -5.0)

    def rx(eph_m: float) -> dict[int, Received]:
        s = AgentState(agent_id=2, seq=1, time_s=1.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                       flight_state=7, n_live=3, pos_ned_m=there, eph_m=eph_m,
                       epv_m=1.5 * eph_m)
        return {2: Received(s, 0.0)}

    assert clearances(rx(0.02), 0.1) == {}  # within the rule: the spacing holds it
    extra = clearances(rx(0.4), 0.1)
    assert extra == {there: pytest.approx(ACCURACY_SIGMAS * 0.6)}
    g = SeparationGuard(1, 0.8, 2.0)
    assert g.push(here, [there], joining=False) == ((0.0, 0.0, 0.0), None)
    push, note = g.push(here, [there], joining=False, extra_m=extra)
    assert push[0] < -0.5 and note is not None  # pushed away from it, 1.5 m off


def test_in_closed_loop_a_drone_whose_accuracy_degrades_holds_then_leaves_and_lands():
    """The real shell on fakes: drone 2's reported accuracy goes from 1 mm to 1 m in formation
    (circle of 2 m, 3 drones: the rule needs 0.41 m). It holds, then leaves by the layers and
    lands; the others hold while it is an obstacle, keep their guard its uncertainty further,
    and fly on as two once it is down. Nobody comes within 1 m of anyone."""
    from companion.config.load import parse_config
    from companion.drone.air_hold import HoldWhy
    from companion.flight.checks import ACCURACY_FAILSAFE
    from companion.flight.machine import State
    from companion.testing.fake_swarm import FakeSwarm

    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}, "swarm": {"drones": [1, 2, 3]}})
    s = FakeSwarm(cfg, 3)
    seen: dict[str, object] = {}

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        assert s.drones[2].app.core.accuracy.need_m == pytest.approx(0.41, abs=0.01)
        s.min_flying_separation_m = math.inf
        s.drones[2].autopilot.eph_m = 1.0
        assert await s.until(lambda: s.drones[2].state is State.HOLDING, 3.0)
        core = s.drones[2].app.core
        assert core.air_hold.why is HoldWhy.ACCURACY and core.failsafe == ACCURACY_FAILSAFE
        await s.wait(1.0)
        seen["held_by_1"] = s.drones[1].app.core.holding_for
        seen["heard"] = s.drones[1].link.snapshot().roster[2].state
        assert await s.until(lambda: s.drones[2].state is State.LEAVING, 10.0)
        assert await s.until(lambda: s.drones[2].exit_code is not None, 90.0)
        assert await s.until(lambda: all(s.drones[i].app.core.holding_for is None
                                         for i in (1, 3)), 30.0)
        await s.wait(5.0)

    s.play(scenario)
    assert seen["held_by_1"] is not None  # the others held while it was out in the air
    heard = seen["heard"]
    assert heard.eph_m == pytest.approx(1.0) and heard.failsafe == ACCURACY_FAILSAFE
    assert heard.hold_why == int(HoldWhy.ACCURACY)
    assert s.drones[2].exit_code == 0 and not s.drones[2].autopilot.in_air
    assert all(s.drones[i].state is State.FORMATION for i in (1, 3))
    assert s.min_flying_separation_m > 1.0, s.min_flying_separation_m
    assert any("position accuracy degraded" in x for x in s.drones[2].lines)
