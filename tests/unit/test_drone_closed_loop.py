"""Drone logic in closed loop without sockets: DroneCore + FakeAutopilot + in-memory bus.

A simulated clock drives everything, so a minute of flight takes a second of test.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from companion.analysis import summarize
from companion.config import parse_config
from companion.drone import DroneCore
from companion.flight.machine import Action, Input, State
from companion.flightlog import COLUMNS, FlightLog
from companion.link.autopilot import AutopilotRefused
from companion.link.fake_autopilot import FakeAutopilot
from companion.link.neighbours import InMemoryBus
from companion.link.wire import OperatorCommand

DT = 0.02
SWARM = "unit"


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def run_action(core: DroneCore, ap: FakeAutopilot, action: Action) -> None:
    """What the asyncio shell does with an action, done at once (the fakes never wait)."""

    def call(coro) -> bool:
        try:
            coro.send(None)
        except StopIteration:
            return True
        except AutopilotRefused:
            return False
        raise AssertionError("fake awaited")

    def feed(inp: Input) -> None:
        for follow_up in core.handle(inp):
            run_action(core, ap, follow_up)

    sample, status = ap.latest(), ap.status()
    if action is Action.PREFLIGHT:
        feed(Input.PREFLIGHT_FAILED if core.preflight(sample, status) else Input.PREFLIGHT_OK)
        if core.state is State.READY and core.autostart:
            feed(Input.START)
    elif action is Action.ARM:
        ok = call(ap.arm())
        core.on_armed(sample)
        feed(Input.ARMED if ok else Input.ARM_FAILED)
    elif action is Action.TAKEOFF:
        if not call(ap.takeoff(core.cfg.mavlink.takeoff_altitude_m)):
            feed(Input.TAKEOFF_FAILED)
    elif action is Action.START_OFFBOARD:
        p = sample.pos_ned_m
        ap.send_setpoint(core.kind, p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if call(ap.start_offboard()):
            core.on_offboard_started()
        else:
            feed(Input.OFFBOARD_FAILED)
    elif action is Action.LAND:
        call(ap.land())
    elif action is Action.HOLD:
        call(ap.hold())
    elif action is Action.RETURN:
        call(ap.return_to_launch())


class Swarm:
    def __init__(self, n: int, overrides: dict | None = None, autostart: bool = True,
                 homes: list[tuple[float, float, float]] | None = None):
        self.clock = Clock()
        self.bus = InMemoryBus(clock=self.clock)
        base = {"curve": {"type": "circle", "radius_m": 2.0},
                "limits": {"join_speed_m_s": 2.0}}
        if overrides:
            for k, v in overrides.items():
                base.setdefault(k, {}).update(v)
        self.cfg = parse_config(base)
        self.drones = []
        for i in range(1, n + 1):
            home = homes[i - 1] if homes else (-5.0, (i - (n + 1) / 2) * 2.5, 0.0)
            ap = FakeAutopilot(home_ned_m=home, now_s=self.clock.t)
            core = DroneCore(self.cfg, i, autostart=autostart)
            link = self.bus.link(SWARM, i)
            self.drones.append((core, ap, link))
            call_connect(ap)
            for action in core.handle(Input.CONNECTED, now_s=self.clock.t):
                run_action(core, ap, action)
        self.rows: list[dict] = []

    def step(self) -> None:
        self.clock.t += DT
        for core, ap, link in self.drones:
            if core.state is State.DONE:
                continue
            ap.step(DT)
            out = core.tick(self.clock.t, self.clock.t, ap.latest(), ap.status(), link)
            for a in out.actions:
                run_action(core, ap, a)
            if out.setpoint is not None:
                sp = out.setpoint
                ap.send_setpoint(sp.kind, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)
            if out.state_msg is not None:
                link.publish_state(out.state_msg)
                if out.roster_due:
                    link.publish_roster(out.state_msg)
            link.set_neighbours(*out.neighbours)
            if out.row is not None:
                self.rows.append(out.row)

    def run(self, seconds: float, until=None) -> None:
        for _ in range(int(seconds / DT)):
            self.step()
            if until is not None and until():
                return

    def states(self) -> list[State]:
        return [c.state for c, _, _ in self.drones]

    def command(self, name: str, target: int | None = None) -> None:
        self.bus.send_command(SWARM, OperatorCommand(name, target, int(self.clock.t * 1e6),
                                                     self.clock.t))

    def log(self) -> FlightLog:
        cols = {c: np.array([r.get(c, math.nan) for r in self.rows],
                            dtype=object if c == "state" else np.float64) for c in COLUMNS}
        return FlightLog(cols, {c.id: {"k_phi": 2.0} for c, _, _ in self.drones})


def call_connect(ap: FakeAutopilot) -> None:
    with contextlib.suppress(StopIteration):
        ap.connect(1.0).send(None)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_swarm_takes_off_joins_spreads_and_lands(n):
    s = Swarm(n)
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    assert s.states() == [State.FORMATION] * n
    s.run(30.0)
    summary = summarize(s.log())
    if n > 1:
        assert summary.final_spacing_error_pct < 5.0
    s.command("land")
    s.run(60.0, until=lambda: all(c.state is State.DONE for c, _, _ in s.drones))
    assert [c.exit_code for c, _, _ in s.drones] == [0] * n
    for _, ap, _ in s.drones:
        assert not ap.armed
        # it came down over its own take-off spot
        assert math.dist(ap.pos[:2], ap.home_ned_m[:2]) < 0.6
    if n > 1:
        # everyone left at once: the transit layers keep them apart on the way down
        leaving = [r for r in s.rows if r["state"] in ("leaving", "landing")]
        by_time: dict[float, list] = {}
        for r in leaving:
            by_time.setdefault(round(r["t_s"], 3), []).append((r["x_m"], r["y_m"], r["z_m"]))
        closest = min(math.dist(a, b) for pts in by_time.values()
                      for i, a in enumerate(pts) for b in pts[i + 1:])
        assert closest > 1.0


def test_operator_land_one_drone_others_respace():
    s = Swarm(4)
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    s.command("land", target=2)
    s.run(40.0)
    assert s.drones[1][0].state is State.DONE
    remaining = [c for c, _, _ in s.drones if c.id != 2]
    assert all(c.state is State.FORMATION for c in remaining)
    assert all(c.n_live == 3 for c in remaining)
    last = {r["id"]: r for r in s.rows[-12:]}
    for agent in (1, 3, 4):
        gap = (last[agent]["lead_phase_rad"] - last[agent]["phase_rad"]) % (2 * math.pi)
        assert gap == pytest.approx(2 * math.pi / 3, rel=0.05)


def test_hold_and_resume():
    s = Swarm(2)
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    s.command("hold")
    s.run(1.0)
    assert s.states() == [State.HOLDING] * 2
    assert all(ap.mode == "HOLD" for _, ap, _ in s.drones)
    s.command("start")
    s.run(30.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    assert s.states() == [State.FORMATION] * 2


def test_waits_on_the_ground_for_start():
    s = Swarm(1, autostart=False)
    s.run(2.0)
    assert s.states() == [State.READY]
    assert not s.drones[0][1].armed
    s.command("hold")  # refused on the ground: nothing happens
    s.run(0.5)
    assert s.states() == [State.READY]
    s.command("start")
    s.run(30.0, until=lambda: s.states() == [State.FORMATION])
    assert s.states() == [State.FORMATION]


def test_position_loss_is_a_failsafe_landing_with_nonzero_exit():
    s = Swarm(1)
    s.run(60.0, until=lambda: s.states() == [State.FORMATION])
    core, ap, _ = s.drones[0]
    ap.position_frozen = True
    s.run(2.0)
    assert core.state is State.FAILSAFE and ap.mode == "LAND"
    ap.position_frozen = False
    s.run(30.0, until=lambda: core.state is State.DONE)
    assert core.exit_code == 1


def test_offboard_taken_away_is_a_failsafe():
    s = Swarm(1)
    s.run(60.0, until=lambda: s.states() == [State.FORMATION])
    core, ap, _ = s.drones[0]
    ap.mode = "POSCTL"  # a pilot took over
    s.run(1.0)
    assert core.state is State.FAILSAFE


def test_arm_refused_ends_with_failure():
    clock = Clock()
    bus = InMemoryBus(clock=clock)
    cfg = parse_config({})
    core, ap = DroneCore(cfg, 1, autostart=True), FakeAutopilot(refuse={"arm"})
    call_connect(ap)
    for action in core.handle(Input.CONNECTED):
        run_action(core, ap, action)
    assert core.state is State.DONE and core.exit_code == 1
    bus.link(SWARM, 1).close()


@pytest.mark.parametrize("kind", ["velocity", "pva"])
def test_other_setpoint_kinds_fly_the_formation(kind):
    s = Swarm(3, overrides={"control": {"setpoint": kind}})
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    s.run(30.0)
    assert all(st is State.FORMATION for st in s.states())
    assert summarize(s.log()).final_spacing_error_pct < 5.0


def closest_approach_m(rows: list[dict]) -> float:
    by_time: dict[float, list] = {}
    for r in rows:
        if r["state"] not in ("ready", "preflight", "done"):
            by_time.setdefault(round(r["t_s"], 3), []).append((r["x_m"], r["y_m"], r["z_m"]))
    return min(math.dist(a, b) for pts in by_time.values()
               for i, a in enumerate(pts) for b in pts[i + 1:])


def test_separation_guard_keeps_drones_in_a_column_apart():
    # two columns of two: the drones behind have nearly the phase of the ones in front
    homes = [(-5.0, 5.0, 0.0), (-7.5, 5.0, 0.0), (-5.0, 2.5, 0.0), (-7.5, 2.5, 0.0)]
    s = Swarm(4, homes=homes, overrides={
        "limits": {"join_speed_m_s": 1.0}, "curve": {"type": "dumbbell", "radius_m": 1.5}})
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    s.command("land")
    s.run(60.0, until=lambda: all(c.state is State.DONE for c, _, _ in s.drones))
    assert closest_approach_m(s.rows) > 0.5


def test_separation_guard_steers_away_from_an_intruder():
    s = Swarm(2, overrides={"control": {"setpoint": "velocity"}})
    s.run(60.0, until=lambda: all(st is State.FORMATION for st in s.states()))
    (_, ap1, _), (c2, ap2, link2) = s.drones
    s.step()
    # drone 2's estimate jumps to 0.3 m from drone 1 (as after a bad GPS fix)
    ap2.pos[:] = [ap1.pos[0] + 0.3, ap1.pos[1], ap1.pos[2]]
    ap2.step(0.0)
    s.clock.t += DT
    sample = ap2.latest()
    out = c2.tick(s.clock.t, s.clock.t, sample, ap2.status(), link2)
    # the same tick without the guard's push
    plain = c2.ctl.step(sample.pos_ned_m, sample.vel_ned_m_s, out.row["lead_phase_rad"],
                        out.row["lag_phase_rad"])
    away = [a - b for a, b in zip(ap2.pos, ap1.pos, strict=True)]
    extra = [a - b for a, b in zip(out.setpoint.vel_ned_m_s, plain.vel_cmd_ned_m_s, strict=True)]
    along = sum(a * b for a, b in zip(away, extra, strict=True)) / math.hypot(*away)
    assert along > 0.1  # m/s more away from the intruder than the plain law would fly
    assert c2.nearest_m < 0.5
    assert any("separation guard" in n for n in out.notes)


def test_non_finite_position_fails_safe_without_crashing():
    s = Swarm(1)
    s.run(60.0, until=lambda: s.states() == [State.FORMATION])
    core, ap, link = s.drones[0]
    ap.pos[0] = math.nan  # an estimator reset reports NaN
    ap.step(0.0)
    s.clock.t += DT
    out = core.tick(s.clock.t, s.clock.t, ap.latest(), ap.status(), link)
    assert core.state is State.FAILSAFE and out.setpoint is None and out.state_msg is None


def test_leaving_the_geofence_is_a_failsafe_landing():
    s = Swarm(1, overrides={"limits": {"geofence_radius_m": 12.0}})
    s.run(60.0, until=lambda: s.states() == [State.FORMATION])
    core, ap, _ = s.drones[0]
    ap.pos[0] += 20.0  # the estimate jumps outside the fence
    s.run(0.5)
    assert core.state is State.FAILSAFE and ap.mode == "LAND"


def test_stop_on_the_ground_ends_the_companion_cleanly():
    s = Swarm(2, autostart=False)
    s.run(1.0)
    s.command("stop")
    s.run(0.5)
    assert s.states() == [State.DONE, State.DONE]
    assert [c.exit_code for c, _, _ in s.drones] == [0, 0]
    assert not any(ap.armed for _, ap, _ in s.drones)


def test_return_command_hands_over_to_the_autopilots_rtl():
    s = Swarm(1)
    s.run(60.0, until=lambda: s.states() == [State.FORMATION])
    s.command("return")
    s.run(30.0, until=lambda: s.states() == [State.DONE])
    core, ap, _ = s.drones[0]
    assert core.exit_code == 0 and not ap.armed
    assert math.dist(ap.pos[:2], ap.home_ned_m[:2]) < 0.1
