"""An overloaded control loop holds the drone (companion/drone/overload.py)."""

from __future__ import annotations

import asyncio

from companion.config.load import parse_config
from companion.drone.overload import LATE_FACTOR, LATE_FRACTION, WINDOW_S, LoopWatch
from companion.flight.machine import State
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm

PERIOD_S = 0.02


LATE_GAP_S = (LATE_FACTOR + 1.0) * PERIOD_S


def ticks(watch: LoopWatch, start_s: float, seconds: float, late_every: int | None = None,
          gap_s: float = LATE_GAP_S) -> tuple[float, list[str]]:
    """Tick ``watch`` for ``seconds``; every ``late_every``-th gap ``gap_s`` long."""
    t, k, said = start_s, 0, []
    while t < start_s + seconds:
        k += 1
        t += gap_s if late_every and k % late_every == 0 else PERIOD_S
        why = watch.tick(t)
        if why:
            said.append(why)
    return t, said


def test_a_loop_on_time_and_one_with_a_stall_now_and_then_are_not_overloaded():
    w = LoopWatch(PERIOD_S)
    t, said = ticks(w, 0.0, 30.0)
    assert said == []
    for _ in range(5):  # a stall of half a second every 5 s: one late tick each
        t += 0.5
        assert w.tick(t) is None
        t, said = ticks(w, t, WINDOW_S)
        assert said == []


def test_ticks_a_period_behind_are_jitter_not_an_overload():
    w = LoopWatch(PERIOD_S)  # every fourth tick one period behind, for half a minute
    _, said = ticks(w, 0.0, 30.0, late_every=4, gap_s=2 * PERIOD_S)
    assert said == []


def test_late_ticks_above_the_fraction_in_the_window_are_an_overload_and_it_passes():
    w = LoopWatch(PERIOD_S)
    t, said = ticks(w, 0.0, 10.0, late_every=int(1.25 / LATE_FRACTION))  # below the fraction
    assert said == []
    t, said = ticks(w, t, 3.0, late_every=4)
    assert said and "control loop overloaded" in said[-1] and "of the last 250 ticks" in said[-1]
    t, said = ticks(w, t, WINDOW_S + 0.1)
    assert w.tick(t + PERIOD_S) is None  # the window forgot the late ticks


def test_no_verdict_before_the_loop_has_ticked_a_whole_window():
    w = LoopWatch(PERIOD_S)
    _, said = ticks(w, 0.0, WINDOW_S - 0.1, late_every=2)
    assert said == []


def test_a_restart_forgets_the_late_ticks_and_judges_a_whole_new_window():
    w = LoopWatch(PERIOD_S)
    t, said = ticks(w, 0.0, WINDOW_S + 1.0, late_every=2)
    assert said
    w.restart()  # the operator's start
    t, said = ticks(w, t, WINDOW_S - 0.1)  # on time: the old late ticks are gone
    assert said == [] and not w.late
    _, said = ticks(w, t, WINDOW_S + 1.0, late_every=2)
    assert said  # an overload that goes on holds again, a window later


class StarvedClock:
    """Drone 2's clock: its control loop's sleeps take ``LATE_FACTOR`` periods longer while
    ``starved`` (another process has the CPU)."""

    def __init__(self, base) -> None:
        self.base, self.starved = base, False

    def monotonic(self) -> float:
        return self.base.monotonic()

    def unix(self) -> float:
        return self.base.unix()

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        if self.starved and 0.0 < seconds <= 1.5 * PERIOD_S:  # the control loop's waits
            await self.base.sleep(seconds + LATE_FACTOR * PERIOD_S)
            return
        await self.base.sleep(seconds, wake)


def test_an_overloaded_drone_holds_in_px4_hold_the_others_hold_around_it_and_start_resumes():
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}})
    s = FakeSwarm(cfg, 3)
    starved = StarvedClock(s.clock)
    s.drones[2].app.clock = starved

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        starved.starved = True
        assert await s.until(lambda: s.drones[2].state is State.HOLDING, 10.0)
        assert s.drones[2].autopilot.mode == "HOLD"
        await s.wait(3.0)
        assert s.drones[1].state is State.FORMATION and s.drones[3].state is State.FORMATION
        assert s.drones[1].app.core.holding_for is not None  # the formation holds around it
        starved.starved = False
        await s.wait(WINDOW_S)
        assert s.drones[2].state is State.HOLDING  # held until the operator says otherwise
        s.command("start", target=2)
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(2.0)
        assert s.drones[2].state is State.FORMATION  # not overloaded any more: it stays
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0, 0, 0]
    said = "\n".join(s.drones[2].lines)
    assert "control loop overloaded" in said and "holding (PX4 Hold)" in said
    assert all("overloaded" not in line for i in (1, 3) for line in s.drones[i].lines)
    assert s.min_flying_separation_m > cfg.safety.min_separation_m


def test_a_start_right_after_an_overload_resumes_and_a_new_one_holds_again():
    """The operator's start as soon as the load is gone: the late ticks still in the window do
    not hold the drone again at once; a new overload does, once it has lasted a window."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}})
    s = FakeSwarm(cfg, 2)
    starved = StarvedClock(s.clock)
    s.drones[2].app.clock = starved
    held_again_after_s: list[float] = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        starved.starved = True
        assert await s.until(lambda: s.drones[2].state is State.HOLDING, 10.0)
        starved.starved = False
        await s.wait(0.5)
        s.command("start", target=2)
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(WINDOW_S)
        assert s.drones[2].state is State.FORMATION
        starved.starved, t0 = True, s.clock.monotonic()
        assert await s.until(lambda: s.drones[2].state is State.HOLDING, 10.0)
        held_again_after_s.append(s.clock.monotonic() - t0)
        starved.starved = False
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0, 0]
    assert held_again_after_s and held_again_after_s[0] < 2.0 * WINDOW_S


def test_an_overload_from_the_start_holds_only_once_offboard_runs():
    """Starved before take-off, with PX4 slow to switch to offboard (8 s): the hold waits for
    the offboard start (a hold queued behind it would leave PX4 flying the last join setpoint
    until its offboard-loss timeout: 30 drones on two cores came to 0.55 m so)."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}})

    def make(i, home):
        return FakeAutopilot(home_ned_m=home,
                             delay_s={"start_offboard": 8.0} if i == 2 else {})

    s = FakeSwarm(cfg, 2, autopilot=make)
    starved = StarvedClock(s.clock)
    starved.starved = True
    s.drones[2].app.clock = starved
    offboard_when_held: list[float | None] = []

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.drones[2].state is State.HOLDING, 60.0)
        offboard_when_held.append(s.drones[2].app.core.offboard_since_s)
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert offboard_when_held and offboard_when_held[0] is not None


class StalledClock(StarvedClock):
    """Drone 2's clock: one control-loop wait lasts ``stall_s`` (SIGSTOP, a frozen VM)."""

    def __init__(self, base) -> None:
        super().__init__(base)
        self.stall_s = 0.0

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        if self.stall_s and 0.0 < seconds <= 1.5 * PERIOD_S:
            stall_s, self.stall_s = self.stall_s, 0.0
            await self.base.sleep(stall_s)
            return
        await self.base.sleep(seconds, wake)


def test_a_stall_mid_leave_holds_then_leaves_on_by_the_layers_instead_of_landing_in_place():
    """1.3 s without a tick while leaving: PX4 left offboard for Hold after 1 s without a
    setpoint (offboard loss). The companion, which knows it stalled, holds and then resumes the
    leave. It does not take PX4's Hold for a failsafe and land in place onto a drone below."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}})
    s = FakeSwarm(cfg, 3)
    stalled = StalledClock(s.clock)
    s.drones[2].app.clock = stalled
    seen: set[State] = set()

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.command("land")
        assert await s.until(lambda: s.drones[2].state is State.LEAVING, 10.0)
        stalled.stall_s = 1.3
        assert await s.until(lambda: seen.add(s.drones[2].state) or s.all_exited(), 90.0)

    s.play(scenario)
    assert State.HOLDING in seen and State.FAILSAFE not in seen, seen
    assert s.exit_codes() == [0, 0, 0]
    said = "\n".join(s.drones[2].lines)
    assert "control loop stalled" in said and "holding (PX4 Hold); then leaving on" in said, said
    assert "resuming offboard to leave by the transit layers" in said, said
    assert s.min_flying_separation_m > cfg.safety.min_separation_m
