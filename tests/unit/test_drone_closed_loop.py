"""The real shell (DroneApp: core, action worker, control loop) in closed loop without sockets.

Every drone runs :class:`companion.shell.app.DroneApp` against :class:`FakeAutopilot` and the
in-memory bus on one simulated clock (:mod:`companion.testing`), so a minute of flight takes a
second of test and nothing here re-implements the shell.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import statistics

import pytest

from companion.analysis.summary import summarize
from companion.config.load import parse_config
from companion.flight.machine import State
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm, closest_approach_m


def config(overrides: dict | None = None):
    base = {"curve": {"type": "circle", "radius_m": 2.0}, "limits": {"join_speed_m_s": 2.0}}
    for k, v in (overrides or {}).items():
        base.setdefault(k, {}).update(v)
    return parse_config(base)


def formation(s: FakeSwarm):
    return s.until(lambda: s.all_in(State.FORMATION), 60.0)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_swarm_takes_off_joins_spreads_and_lands(n):
    s = FakeSwarm(config(), n)

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        await s.wait(30.0)
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0] * n
    if n > 1:
        form = s.log()
        mask = form.columns["state"] == "formation"
        assert summarize(form.select(mask)).final_spacing_error_pct < 5.0
        # everyone left at once: the transit layers keep them apart on the way down
        assert closest_approach_m(s.rows(), ("leaving", "landing")) > 1.0
    for d in s.drones.values():
        assert not d.autopilot.armed and d.log.closed
        # it came down over its own take-off spot
        assert math.dist(d.autopilot.pos[:2], d.autopilot.home_ned_m[:2]) < 0.6


def test_operator_land_one_drone_others_respace():
    s = FakeSwarm(config(), 4)

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        s.command("land", target=2)
        await s.wait(40.0)

    s.play(scenario)
    assert s.drones[2].exit_code == 0 and s.drones[2].state is State.DONE
    for i in (1, 3, 4):
        d = s.drones[i]
        assert d.state is State.FORMATION and d.app.core.n_live == 3
        last = d.log.rows[-1]
        gap = (last.lead_phase_rad - last.phase_rad) % (2 * math.pi)
        assert gap == pytest.approx(2 * math.pi / 3, rel=0.05)


def test_hold_and_resume():
    s = FakeSwarm(config(), 2)

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        s.command("hold")
        await s.wait(1.0)
        assert s.all_in(State.HOLDING)
        assert all(d.autopilot.mode == "HOLD" for d in s.drones.values())
        s.command("start")
        assert await formation(s)

    s.play(scenario)


def test_waits_on_the_ground_for_start():
    s = FakeSwarm(config(), 1, autostart=False)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(2.0)
        assert s.states() == [State.READY] and not d.autopilot.armed
        s.command("hold")  # refused on the ground: nothing happens
        await s.wait(0.5)
        assert s.states() == [State.READY]
        s.command("start")
        assert await formation(s)

    s.play(scenario)
    assert any("ignored: 'hold' is not accepted in state 'ready'" in x for x in d.lines)


def test_position_loss_is_a_failsafe_landing_with_nonzero_exit():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.autopilot.position_frozen = True
        await s.wait(2.0)
        assert d.state is State.FAILSAFE and d.autopilot.mode == "LAND"
        d.autopilot.position_frozen = False
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    assert s.exit_codes() == [1]


def test_offboard_taken_away_is_a_failsafe():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.autopilot.mode = "POSCTL"  # a pilot took over
        await s.wait(1.0)
        assert d.state is State.FAILSAFE

    s.play(scenario)


def test_arm_refused_ends_with_failure():
    s = FakeSwarm(config(), 1, autopilot=lambda i, home: FakeAutopilot(home_ned_m=home,
                                                                       refuse={"arm"}))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(s.all_exited, 10.0)

    s.play(scenario)
    assert s.exit_codes() == [1] and s.drones[1].autopilot.calls == ["arm"]
    assert any("arm refused" in x for x in s.drones[1].lines)


def test_takeoff_refused_is_a_failsafe_landing():
    s = FakeSwarm(config(), 1, autopilot=lambda i, home: FakeAutopilot(home_ned_m=home,
                                                                       refuse={"takeoff"}))

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    d = s.drones[1]
    assert s.exit_codes() == [1] and d.autopilot.calls == ["arm", "takeoff", "land"]
    assert not d.autopilot.armed


def test_autopilot_that_never_connects_exits_1():
    def unreachable(i, home):
        ap = FakeAutopilot(home_ned_m=home)
        ap.link_up = False
        return ap

    s = FakeSwarm(config(), 1, autopilot=unreachable)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(s.all_exited, 5.0)

    s.play(scenario)
    assert s.exit_codes() == [1]
    assert any(x.startswith("cannot connect") for x in s.drones[1].lines)


def test_a_slow_autopilot_never_stalls_the_setpoint_stream():
    # start_offboard takes 3 s to answer (a congested link): the stream must go on meanwhile
    s = FakeSwarm(config(), 1, autopilot=lambda i, home: FakeAutopilot(
        home_ned_m=home, delay_s={"start_offboard": 3.0}))
    d = s.drones[1]
    sent_during: list[int] = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: d.state is State.JOINING, 30.0)
        before = d.autopilot.setpoints_sent
        await s.wait(2.0)  # still waiting for the offboard answer
        sent_during.append(d.autopilot.setpoints_sent - before)
        assert await formation(s)

    s.play(scenario)
    # 50 Hz for 2 s: every tick sent its setpoint although the action had not returned
    assert sent_during[0] >= 95


def test_signal_lands_and_exits_0():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.app.on_signal()
        assert d.state is State.LEAVING
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0] and not d.autopilot.armed
    assert any(x.startswith("signal: leaving formation to land") for x in d.lines)


def test_signal_with_hold_policy_holds_and_exits_0():
    s = FakeSwarm(config({"flight": {"on_signal": "hold"}}), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.app.on_signal()
        assert await s.until(s.all_exited, 5.0)

    s.play(scenario)
    assert s.exit_codes() == [0] and d.autopilot.mode == "HOLD" and d.autopilot.armed


def test_shutdown_deadline_gives_up_with_land_and_exit_1():
    # leaving cannot finish in 2 s: at the deadline the shell commands land and exits 1
    s = FakeSwarm(config({"flight": {"shutdown_timeout_s": 2.0}}), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        t0 = s.clock.now_s
        d.app.on_signal()
        assert await s.until(s.all_exited, 10.0)
        assert s.clock.now_s - t0 == pytest.approx(2.0, abs=0.15)  # polled every 0.1 s

    s.play(scenario)
    assert s.exit_codes() == [1] and d.autopilot.mode == "LAND"
    assert any(x.startswith("shutdown took too long") for x in d.lines)


def test_second_signal_lands_at_once_and_exits_1():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.app.on_signal()
        await s.wait(0.2)
        d.app.on_signal()
        assert await s.until(s.all_exited, 1.0)

    s.play(scenario)
    assert s.exit_codes() == [1] and d.autopilot.calls[-1] == "land"
    assert "second signal: commanding land and exiting" in d.lines  # what it asked, not late
    assert not any(x.startswith("shutdown took too long") for x in d.lines)


def test_failsafe_that_never_lands_gives_up_after_the_shutdown_timeout():
    # the autopilot link drops in formation and never comes back: nothing can be commanded,
    # PX4's own failsafe acts, and the companion ends after flight.shutdown_timeout_s
    s = FakeSwarm(config({"flight": {"shutdown_timeout_s": 5.0}}), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        t0 = s.clock.now_s
        d.autopilot.link_up = False
        assert await s.until(s.all_exited, 20.0)
        # position stale after flight.position_timeout_s (0.5 s): failsafe; 5 s later: give up
        assert s.clock.now_s - t0 == pytest.approx(0.5 + 5.0, abs=0.2)

    s.play(scenario)
    assert s.exit_codes() == [1]
    assert any("failsafe did not end in a landing" in x for x in d.lines)
    assert any("land failed" in x for x in d.lines)


def test_real_sigterm_is_handled_by_the_shell():
    import os
    import signal

    s = FakeSwarm(config(), 1)

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        os.kill(os.getpid(), signal.SIGTERM)
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario, handle_signals=True)
    assert s.exit_codes() == [0]
    assert any(x.startswith("signal:") for x in s.drones[1].lines)


@pytest.mark.parametrize("kind", ["velocity", "pva"])
def test_other_setpoint_kinds_fly_the_formation(kind):
    s = FakeSwarm(config({"control": {"setpoint": kind}}), 3)

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        await s.wait(30.0)
        assert s.all_in(State.FORMATION)

    s.play(scenario)
    log = s.log()
    assert summarize(log.select(log.columns["state"] == "formation")).final_spacing_error_pct < 5


def test_separation_guard_keeps_drones_in_a_column_apart():
    # two columns of two: the drones behind have nearly the phase of the ones in front
    homes = [(-5.0, 5.0, 0.0), (-7.5, 5.0, 0.0), (-5.0, 2.5, 0.0), (-7.5, 2.5, 0.0)]
    s = FakeSwarm(config({"limits": {"join_speed_m_s": 1.0},
                          "curve": {"type": "dumbbell", "radius_m": 1.5}}), 4, homes=homes)
    assert closest_in_the_air_m(s, land_within_s=60.0) > 0.5


def closest_in_the_air_m(s: FakeSwarm, land_within_s: float) -> float:
    """Fly ``s`` into formation, land it (all exited within ``land_within_s``), and the
    closest approach of two drones in the air over the whole flight."""

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        s.command("land")
        assert await s.until(s.all_exited, land_within_s)

    s.play(scenario)
    airborne = ("taking_off", "joining", "formation", "leaving", "landing")
    return closest_approach_m(s.rows(), airborne)


def test_a_row_joining_by_the_law_never_closes_inside_the_separation():
    """Six drones 1.3 m apart in a row, no ``swarm.drones`` (the join by the law): the law
    never closes on a drone inside the guard and comes to its edge without overshooting
    (guard.py's approach caps), so no two come closer than ``safety.min_separation_m``
    (without the caps: 0.68 m)."""
    homes = [(-5.0 + 1.3 * k, 0.0, 0.0) for k in range(6)]
    cfg = config({"limits": {"join_speed_m_s": 1.0}, "curve": {"radius_m": 2.5}})
    s = FakeSwarm(cfg, 6, homes=homes)
    assert closest_in_the_air_m(s, land_within_s=90.0) >= cfg.safety.min_separation_m


def test_leaving_the_geofence_is_a_failsafe_landing():
    s = FakeSwarm(config({"limits": {"geofence_radius_m": 12.0}}), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        d.autopilot.pos[0] += 20.0  # the estimate jumps outside the fence
        await s.wait(0.5)
        assert d.state is State.FAILSAFE and d.autopilot.mode == "LAND"

    s.play(scenario)


def test_stop_on_the_ground_ends_the_companion_cleanly():
    s = FakeSwarm(config(), 2, autostart=False)

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(1.0)
        s.command("stop")
        assert await s.until(s.all_exited, 0.5)

    s.play(scenario)
    assert s.exit_codes() == [0, 0]
    assert not any(d.autopilot.armed for d in s.drones.values())


def test_return_command_hands_over_to_the_autopilots_rtl():
    s = FakeSwarm(config(), 1)
    d = s.drones[1]

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        s.command("return")
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    assert s.exit_codes() == [0] and not d.autopilot.armed
    assert math.dist(d.autopilot.pos[:2], d.autopilot.home_ned_m[:2]) < 0.1


def test_a_signal_while_connecting_ends_the_wait_at_once_with_130():
    class Silent(FakeAutopilot):
        async def connect(self, timeout_s: float) -> None:
            assert self.sleep is not None
            await self.sleep(1e6)  # no heartbeat, ever (the connect timeout is 20 s)

    s = FakeSwarm(config(), 1, autopilot=lambda i, home: Silent(home_ned_m=home))

    async def scenario(s: FakeSwarm) -> None:
        await s.wait(1.0)
        s.drones[1].app.on_signal()
        assert await s.until(s.all_exited, 0.2)

    s.play(scenario)
    assert s.exit_codes() == [130]
    assert "interrupted while connecting" in s.drones[1].lines


def test_a_sample_starts_its_tick_at_once_and_a_late_one_makes_no_second_tick():
    """Samples on the autopilot's own 50 Hz schedule (7 ms into the loop's period, every tenth
    one 8 ms late, after its tick's deadline 5 ms after the expected arrival): each tick runs
    on the sample it waits for (latency 0 on simulated time; the clock's lead without the
    ``on_sample`` hook), and a sample that comes after its tick's deadline does not make a
    second tick: ticks stay ≥ half a period apart."""
    period_s = 0.02
    aps: dict[int, FakeAutopilot] = {}

    def make(i, home):
        aps[i] = FakeAutopilot(home_ned_m=home, samples_on_step=False)
        return aps[i]

    s = FakeSwarm(config(), 2, autopilot=make)

    async def scenario(s: FakeSwarm) -> None:
        async def stream() -> None:
            await s.clock.sleep(0.007)
            for k in itertools.count(1):
                late_s = 0.008 if k % 10 == 0 else 0.0
                await s.clock.sleep(late_s)
                for ap in aps.values():
                    ap.publish()
                await s.clock.sleep(period_s - late_s)

        task = asyncio.ensure_future(stream())
        try:
            assert await formation(s)
            await s.wait(5.0)
            s.command("land")
            assert await s.until(s.all_exited, 60.0)
        finally:
            task.cancel()

    s.play(scenario)
    assert s.exit_codes() == [0, 0]
    for d in s.drones.values():
        rows = [r for r in d.log.rows if r.state == "formation"]
        lat = [r.latency_ms for r in rows]
        assert len(rows) > 200 and statistics.median(lat) < 0.01, statistics.median(lat)
        late = sum(1 for x in lat if x > 2.0)
        assert 0 < late < 0.15 * len(lat), late  # the late samples' ticks ran on the old one
        gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(d.log.rows)]
        assert min(gaps) >= 0.5 * period_s, min(gaps)


def test_a_refused_command_is_counted_as_refused_and_named_in_the_state_for_the_tool():
    """`start` to a swarm in formation is refused by the flight machine: not counted as taken;
    the drone's state names that command (its tag) and why, for `companion swarm`."""
    from companion.ground.operator_link import refusal

    s = FakeSwarm(config(), 2)
    got: dict = {}

    async def scenario(s: FakeSwarm) -> None:
        assert await formation(s)
        ann = s.drones[1].app.core.announcer
        taken = ann.taken
        tool = s.bus.watcher("unit")  # what `companion swarm` watches: the roster
        s.command("start")
        counter = s._counter
        await s.wait(1.5)
        got["taken"], got["refused"] = ann.taken - taken, ann.refused
        msg = tool.roster()[1]
        got["why"] = refusal(msg, counter)
        got["other"] = refusal(msg, counter + 1)
        s.command("land")
        await s.wait(1.0)
        got["land_taken"] = ann.taken - taken

    s.play(scenario)
    assert got["taken"] == 0 and got["refused"] == 1
    assert got["why"] == "not accepted in its flight state" and got["other"] is None
    assert got["land_taken"] == 1
    assert any("ignored: 'start' is not accepted in state 'formation'" in x
               for x in s.drones[1].lines)
