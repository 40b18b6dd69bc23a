"""Field truths in closed loop (the real shell on fakes): clocks that disagree, a second
process with an id already flying, and a swarm that is not all there."""

from __future__ import annotations

import math

import pytest

from companion.analysis.summary import summarize
from companion.config.load import parse_config
from companion.flight.machine import State
from companion.testing.fake_swarm import FakeSwarm


def config(extra: dict | None = None):
    base = {"curve": {"type": "circle", "radius_m": 2.0}, "limits": {"join_speed_m_s": 2.0}}
    for k, v in (extra or {}).items():
        base.setdefault(k, {}).update(v)
    return parse_config(base)


def fly_formation(skews: list[float]) -> FakeSwarm:
    s = FakeSwarm(config(), len(skews), clock_skews_s=skews)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(30.0)

    s.play(scenario)
    return s


def formation_summary(s: FakeSwarm):
    log = s.log()
    return summarize(log.select(log.columns["state"] == "formation"))


@pytest.mark.parametrize("skews", [[0.0, -60.0, -2.0, 2.0, 60.0], [0.0, 0.0, 30.0]])
def test_wall_clocks_a_minute_apart_fly_as_synchronised_ones(skews):
    synced, skewed = fly_formation([0.0] * len(skews)), fly_formation(skews)
    a, b = formation_summary(synced), formation_summary(skewed)
    assert b.final_spacing_error_pct < 5.0
    assert b.final_spacing_error_pct == pytest.approx(a.final_spacing_error_pct, abs=0.5)
    assert b.time_to_spacing_5pct_s == pytest.approx(a.time_to_spacing_5pct_s, abs=0.5)
    for d in skewed.drones.values():  # nobody dropped from ring or guard
        assert d.app.core.n_live == len(skews) and d.state is State.FORMATION
    # the logs of all drones share the swarm's clock: their last rows are at one time
    ends = [d.log.rows[-1].t_s for d in skewed.drones.values()]
    assert max(ends) - min(ends) < 0.1
    # and a drone far off the swarm's clock says so
    for d, skew in zip(skewed.drones.values(), skews, strict=True):
        warned = any(x.startswith("clock: this drone's wall clock") for x in d.lines)
        assert warned == (abs(skew) > 1.0), (skew, d.lines[-3:])  # WARN_OFFSET_S


def test_a_second_process_with_a_flying_id_refuses_and_the_first_flies_on():
    s = FakeSwarm(config(), 2)
    late: list = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        late.append(s.spawn(2, (-8.0, 0.0, 0.0)))
        assert await s.until(lambda: late[0].exit_code is not None, 10.0)
        await s.wait(5.0)
        assert s.all_in(State.FORMATION)

    s.play(scenario)
    newcomer = late[0]
    assert newcomer.exit_code == 1 and not newcomer.autopilot.armed
    assert any("refusing to fly with this id" in x for x in newcomer.lines)
    assert any("announces drone 2; it is the newcomer" in x for x in s.drones[2].lines)


def test_of_two_on_the_ground_the_younger_refuses():
    s = FakeSwarm(config(), 1, autostart=False)
    late: list = []

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(5.0)
        late.append(s.spawn(1, (-8.0, 0.0, 0.0)))
        assert await s.until(lambda: late[0].exit_code is not None, 10.0)
        assert s.drones[1].state is State.READY

    s.play(scenario)
    assert late[0].exit_code == 1


def test_a_drone_that_sees_too_few_members_does_not_take_off():
    cfg = config({"swarm": {"drones": [1, 2, 3]}})
    s = FakeSwarm(cfg, 2, autostart=False)  # drone 3 never comes

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(2.0)
        s.command("start")
        await s.wait(2.0)
        assert s.all_in(State.READY)

    s.play(scenario)
    for d in s.drones.values():
        assert not d.autopilot.armed
        assert any("start refused: sees 2 of 3 drones" in x and "missing [3]" in x
                   for x in d.lines), d.lines


def test_autostart_waits_for_the_members_then_flies():
    cfg = config({"swarm": {"drones": [1, 2], "min_members": 2}})
    s = FakeSwarm(cfg, 1)
    late: list = []

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(3.0)
        assert s.drones[1].state is State.READY  # alone: waits
        late.append(s.spawn(2, (-5.0, 3.0, 0.0)))
        assert await s.until(lambda: s.drones[1].state is State.FORMATION
                             and late[0].state is State.FORMATION, 60.0)

    s.play(scenario)
    assert sum("waiting: sees 1 of 2" in x for x in s.drones[1].lines) == 1
    assert math.isfinite(s.drones[1].log.rows[-1].phase_rad)


def test_a_newcomer_with_a_flying_id_touches_nothing_on_its_vehicle():
    """The newcomer listens to the swarm before its preflight: it hears the other companion of
    its id and exits without a checklist or a geofence upload (it would go to a vehicle that
    another companion may be flying by)."""
    s = FakeSwarm(config(), 2)
    late: list = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        late.append(s.spawn(2, (-8.0, 0.0, 0.0)))
        assert await s.until(lambda: late[0].exit_code is not None, 10.0)

    s.play(scenario)
    newcomer = late[0]
    assert newcomer.exit_code == 1 and newcomer.autopilot.fences == []
    assert not any(x.startswith("preflight") for x in newcomer.lines), newcomer.lines
    assert s.drones[2].autopilot.fences  # the first one's preflight did upload its fence
