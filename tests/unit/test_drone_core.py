"""DroneCore and its policies as pure functions: observations in, decisions out."""

from __future__ import annotations

import math

import pytest

from companion.config import parse_config
from companion.drone import DroneCore, Observation
from companion.drone.leaving import LAYER_GAP_M, transit_altitude_m
from companion.drone.setpoints import CARROT_M, shape
from companion.drone.watch import JOIN_SETTLE_S, JoinSettle
from companion.flight.machine import Action, Input, State
from companion.link.autopilot import AutopilotStatus, PositionSample
from companion.link.store import LinkSnapshot, Received
from companion.link.wire import AgentState, OperatorCommand

FLYING = AutopilotStatus(connected=True, armed=True, in_air=True, flight_mode="OFFBOARD",
                         armable=True, local_position_ok=True)


def core_in(state_inputs: list[Input], cfg=None) -> DroneCore:
    core = DroneCore(cfg or parse_config({"curve": {"type": "circle", "radius_m": 2.0}}), 1)
    for inp in state_inputs:
        core.handle(inp, 0.0)
    return core


TO_FORMATION = [Input.CONNECTED, Input.PREFLIGHT_OK, Input.START, Input.ARMED,
                Input.TAKEOFF_DONE, Input.ON_CURVE]


def obs(t: float, pos, link: LinkSnapshot | None = None, vel=(0.0, 0.0, 0.0)) -> Observation:
    return Observation(t, 1.7e9 + t, PositionSample(pos, vel, t), FLYING,
                       link or LinkSnapshot(frozenset({1})))


def test_tick_is_a_function_of_the_observation():
    a, b = core_in(TO_FORMATION), core_in(TO_FORMATION)
    o = obs(1.0, (2.0, 0.0, -5.0))
    out_a, out_b = a.tick(o), b.tick(o)
    assert out_a.setpoint == out_b.setpoint and out_a.state_msg == out_b.state_msg
    assert out_a.row is not None and out_a.row.state == "formation"


def test_guard_pushes_away_from_an_intruder():
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": "velocity"}})
    pos = (2.0, 0.0, -5.0)
    intruder = AgentState(2, 1, 1.7e9 + 1.0, 0.0, 0.2, int(State.FORMATION), 2, 0.0,
                          (2.3, 0.0, -5.0))
    alone, guarded = core_in(TO_FORMATION, cfg), core_in(TO_FORMATION, cfg)
    plain = alone.tick(obs(1.0, pos)).setpoint
    out = guarded.tick(obs(1.0, pos, LinkSnapshot(frozenset({1, 2}), {2: Received(intruder, 1.0)})))
    away = out.setpoint.vel_ned_m_s[0] - plain.vel_ned_m_s[0]
    assert away < -0.1  # m/s more away (north is towards the intruder)
    assert guarded.nearest_m == pytest.approx(0.3)
    assert any("separation guard" in n for n in out.notes)


def test_non_finite_position_fails_safe_without_a_setpoint():
    core = core_in(TO_FORMATION)
    out = core.tick(obs(1.0, (math.nan, 0.0, -5.0)))
    assert core.state is State.FAILSAFE and Action.LAND in out.actions
    assert out.setpoint is None and out.state_msg is None


def test_operator_commands_come_in_the_snapshot():
    core = core_in(TO_FORMATION)
    cmd = OperatorCommand("land", None, 7, 1.7e9)
    out = core.tick(obs(1.0, (2.0, 0.0, -5.0), LinkSnapshot(frozenset({1}), commands=(cmd,))))
    assert core.state is State.LEAVING
    assert "operator: land" in out.notes


def test_transit_layers_follow_height_rank():
    others = [(2, (0.0, 0.0, -6.0)), (3, (0.0, 0.0, -4.0))]
    low = transit_altitude_m((0.0, 0.0, -3.0), 1, others, 6.0, 30.0)
    high = transit_altitude_m((0.0, 0.0, -7.0), 1, others, 6.0, 30.0)
    assert low == 6.0 + LAYER_GAP_M and high == 6.0 + 3 * LAYER_GAP_M


def test_join_settle_needs_the_settle_time_within_tolerance():
    s = JoinSettle()
    assert not s.on_curve(0.1, 0.0)
    assert not s.on_curve(0.5, 0.5)  # left the tolerance: start again
    assert not s.on_curve(0.1, 1.0)
    assert not s.on_curve(math.nan, 1.2)
    assert not s.on_curve(0.1, 1.3)
    assert s.on_curve(0.1, 1.3 + JOIN_SETTLE_S + 0.01)


def test_pva_far_from_the_reference_gets_a_carrot():
    sp = shape("pva", (0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0),
               (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sp.pos_ned_m == (CARROT_M, 0.0, 0.0) and sp.vel_ned_m_s == (2.0, 0.0, 0.0)


def test_guard_push_is_bounded_under_a_flood_of_fake_neighbours():
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": "velocity"}})
    pos = (2.0, 0.0, -5.0)
    fakes = {i: AgentState(i, 1, 1.7e9 + 1.0, 0.0, 0.2, int(State.FORMATION), 2, 0.0,
                           (pos[0] + 0.05, pos[1] + 0.001 * i, pos[2]))  # all on one side
             for i in range(2, 42)}
    core = core_in(TO_FORMATION, cfg)
    rx = {i: Received(f, 1.0) for i, f in fakes.items()}
    out = core.tick(obs(1.0, pos, LinkSnapshot(frozenset({1, *fakes}), rx)))
    speed = math.hypot(*out.setpoint.vel_ned_m_s)
    assert speed <= cfg.limits.speed_max_m_s + cfg.safety.avoid_speed_m_s + 1e-9



@pytest.mark.parametrize(("armed", "resent"), [(True, True), (False, False)])
def test_a_landing_drone_sends_land_again_only_while_armed(armed, resent):
    """Seen in the field-day rehearsal: touched down and disarmed (PX4's mode HOLD), the
    in-air flag still set for a moment; a LAND sent then is refused (COMMAND_DENIED), so
    it is not sent. Armed and in HOLD, it is sent again, as before."""
    from dataclasses import replace

    core = core_in([*TO_FORMATION, Input.LAND, Input.LEFT])
    assert core.state is State.LANDING
    st = replace(FLYING, armed=armed, in_air=True, flight_mode="HOLD")
    out = core.tick(Observation(10.0, 1.7e9 + 10.0, PositionSample((2.0, 0.0, -1.0),
                                (0.0, 0.0, 0.0), 10.0), st, LinkSnapshot(frozenset({1}))))
    assert (Action.LAND in out.actions) is resent
    assert any("land not confirmed" in n for n in out.notes) is resent
