"""DroneCore and its policies as pure functions: observations in, decisions out."""

from __future__ import annotations

import math

import pytest

from companion.config.load import parse_config
from companion.drone import DroneCore, Observation
from companion.drone.leaving import (
    LAYER_GAP_M,
    claims,
    free_layer,
    layer_altitude_m,
    layer_count,
    transit_layer,
)
from companion.drone.setpoints import CARROT_M, leg_kind, shape
from companion.drone.watch import JOIN_SETTLE_S, JoinSettle
from companion.flight.machine import Action, Input, State
from companion.link.autopilot.protocol import AutopilotStatus, PositionSample
from companion.link.swarm.store import LinkSnapshot, Received
from companion.link.swarm.wire import AgentState, OperatorCommand

FLYING = AutopilotStatus(connected=True, armed=True, in_air=True, flight_mode="OFFBOARD",
                         armable=True, local_position_ok=True)


def core_in(state_inputs: list[Input], cfg=None, drone_id: int = 1) -> DroneCore:
    core = DroneCore(cfg or parse_config({"curve": {"type": "circle", "radius_m": 2.0}}),
                     drone_id)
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


def test_the_core_performs_what_the_machine_says_a_move_does():
    """flight/machine.py's ON_ENTRY and ON_ACTION, carried out: the state clock, a new way down
    on leaving, the mode's retry clock, the exit code; an input taken in place changes none."""
    core = core_in(TO_FORMATION)
    old_plan = core.leave
    core.handle(Input.LAND, 5.0)  # formation → leaving
    assert core.state is State.LEAVING and core.entered_s == 5.0 and core.leave is not old_plan
    plan = core.leave
    core.handle(Input.LAND, 6.0)  # taken in place: already leaving
    assert core.entered_s == 5.0 and core.leave is plan
    assert core.handle(Input.LEFT, 7.0) == (Action.LAND,)
    assert core.entered_s == 7.0 and core.modes.commanded_s == 7.0 and core.exit_code is None
    core.handle(Input.LANDED, 9.0)
    assert core.state is State.DONE and core.exit_code == 0
    failed = core_in([Input.CONNECTED, Input.PREFLIGHT_FAILED])
    assert failed.exit_code == 1
    rejoin = core_in([*TO_FORMATION[:4], Input.HOLD])
    rejoin.on_offboard_started(3.0)
    rejoin.handle(Input.START, 4.0)  # holding → joining: offboard pending, the join decided anew
    assert rejoin.offboard_since_s is None and not rejoin.join.decided


@pytest.mark.parametrize("kind", ["velocity", "pva"])
def test_guard_pushes_away_from_an_intruder(kind):
    """pva too: pushed, it hands PX4 its own position and the pushed velocity."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": kind}})
    pos = (2.0, 0.0, -5.0)
    intruder = AgentState(agent_id=2, seq=1, time_s=1.7e9 + 1.0, phase_rad=0.0,
                          phase_rate_rad_s=0.2, flight_state=int(State.FORMATION), n_live=2,
                          pos_error_m=0.0, pos_ned_m=(2.3, 0.0, -5.0))
    alone, guarded = core_in(TO_FORMATION, cfg), core_in(TO_FORMATION, cfg)
    plain = alone.tick(obs(1.0, pos)).setpoint
    out = guarded.tick(obs(1.0, pos, LinkSnapshot(frozenset({1, 2}), {2: Received(intruder, 1.0)})))
    away = out.setpoint.vel_ned_m_s[0] - plain.vel_ned_m_s[0]
    assert away < -0.1  # m/s more away (north is towards the intruder)
    assert out.setpoint.kind == kind and (kind != "pva" or out.setpoint.pos_ned_m == pos)
    assert guarded.guard.nearest_m == pytest.approx(0.3)
    assert any("separation guard" in n for n in out.notes)


def test_in_formation_pva_slows_to_the_joining_edge_of_a_joining_drone_ahead():
    """A joining drone 1.3 m ahead along the formation's way: the law closes on it at 0.8 /s
    times the 0.1 m left to the joining guard's 1.2 m, and pva hands PX4 its own position (the
    reference would pull it on into the joiner)."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": "pva"}})
    pos = (2.0, 0.0, -5.0)
    plain = core_in(TO_FORMATION, cfg).tick(obs(1.0, pos)).setpoint
    speed = math.hypot(*plain.vel_ned_m_s)
    u = tuple(v / speed for v in plain.vel_ned_m_s)
    ahead = tuple(p + 1.3 * k for p, k in zip(pos, u, strict=True))
    joiner = AgentState(agent_id=2, seq=1, time_s=1.7e9 + 1.0, phase_rad=0.0,
                        phase_rate_rad_s=0.2, flight_state=int(State.JOINING), n_live=2,
                        pos_error_m=0.0, pos_ned_m=ahead)
    out = core_in(TO_FORMATION, cfg).tick(
        obs(1.0, pos, LinkSnapshot(frozenset({1, 2}), {2: Received(joiner, 1.0)}))).setpoint
    assert speed > 0.2 and out.kind == "pva" and out.pos_ned_m == pos
    closing = sum(v * k for v, k in zip(out.vel_ned_m_s, u, strict=True))
    assert closing == pytest.approx(0.8 * (1.3 - 1.2), abs=1e-6)


def test_in_formation_pva_feeds_the_laws_acceleration_forward_to_px4():
    """Off its point (a gust), the drone's pva setpoint carries the law's command back as
    PX4's feed-forward, so the law's PD adds to PX4's; the row logs that same command."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": "pva"}})
    core = core_in(TO_FORMATION, cfg)
    out = core.tick(obs(1.0, (2.0, 0.5, -5.0)))  # half a metre east of its point
    sp = out.setpoint
    assert sp.kind == "pva" and sp.pos_ned_m != (2.0, 0.5, -5.0)  # the reference, not itself
    assert sp.acc_ned_m_s2[1] < -1.0  # back west, k_x = 4 on the 0.5 m (less the damping)
    logged = (out.row.ax_cmd_m_s2, out.row.ay_cmd_m_s2, out.row.az_cmd_m_s2)
    assert sp.acc_ned_m_s2 == pytest.approx(logged)


def test_non_finite_position_fails_safe_with_a_stop_until_px4_takes_the_land():
    from companion.drone.mode_confirm import STOP, STOP_STREAM_S

    core = core_in(TO_FORMATION)
    out = core.tick(obs(1.0, (math.nan, 0.0, -5.0)))
    assert core.state is State.FAILSAFE and Action.LAND in out.actions
    assert out.setpoint == STOP and out.state_msg is None  # PX4 is still in offboard
    assert out.setpoint.vel_ned_m_s == (0.0, 0.0, 0.0) and out.setpoint.kind == "velocity"
    assert core.tick(obs(1.0 + STOP_STREAM_S + 0.1, (math.nan, 0.0, -5.0))).setpoint is None


def test_operator_commands_come_in_the_snapshot():
    core = core_in(TO_FORMATION)
    cmd = OperatorCommand("land", None, 7, 1.7e9)
    out = core.tick(obs(1.0, (2.0, 0.0, -5.0), LinkSnapshot(frozenset({1}), commands=(cmd,))))
    assert core.state is State.LEAVING
    assert "operator: land" in out.notes


def test_transit_layers_follow_height_rank():
    others = [(2, (0.0, 0.0, -6.0)), (3, (0.0, 0.0, -4.0))]
    layers = layer_count(6.0, 30.0)
    low = transit_layer((0.0, 0.0, -3.0), 1, others, {}, layers)
    high = transit_layer((0.0, 0.0, -7.0), 1, others, {}, layers)
    assert (low, high) == (1, 3)
    assert transit_layer((0.0, 0.0, -7.0), 1, others, {}, layers, own=2) == 2  # its own
    assert transit_layer((0.0, 0.0, -7.0), 1, others, {2: 3}, layers, own=2) == 3
    assert layer_altitude_m(low, 6.0) == 6.0 + LAYER_GAP_M
    assert layer_altitude_m(layers, 6.0) <= 30.0 - 1.0 < layer_altitude_m(layers + 1, 6.0)


def test_a_layer_another_leaving_drone_claimed_is_not_taken_again():
    others = [(2, (0.0, 0.0, -6.0)), (3, (0.0, 0.0, -4.0))]
    assert transit_layer((0.0, 0.0, -3.0), 1, others, {1: 5}, 4) == 2  # the next one up
    assert transit_layer((0.0, 0.0, -7.0), 1, others, {3: 5, 4: 6}, 4) == 2  # top: below it
    assert free_layer(2, {1, 2, 3}, 3) == 2  # all claimed: share (the guard covers it)
    assert claims({5: 2, 3: 2, 6: 0}) == {2: 3}


def test_a_climb_waits_under_another_drone_in_its_way():
    from companion.drone.leaving import CLIMB_KEEP_M, climb_target

    pos, target = (0.0, 0.0, -5.0), (0.0, 0.0, -12.0)
    crossing = (0.5, 0.0, -9.0)  # an earlier leaver crossing at its layer, above me
    assert climb_target(pos, target, [crossing], 1.2) == (0.0, 0.0, -9.0 + CLIMB_KEEP_M)
    assert climb_target(pos, target, [(2.0, 0.0, -9.0)], 1.2) == target  # beside the climb
    assert climb_target(pos, target, [(0.5, 0.0, -3.0)], 1.2) == target  # below me
    assert climb_target(pos, target, [(0.5, 0.0, -14.0)], 1.2) == target  # above my layer
    assert climb_target(pos, target, [(0.5, 0.0, math.nan)], 1.2) == target
    assert climb_target(pos, target, [(0.5, 0.0, -5.5)], 1.2) == pos  # just above: wait, not down
    assert climb_target(pos, target, [(0.5, 0.0, -5.002)], 1.2) == target  # level: it climbs
    level = (0.9, 0.0, -5.05)  # level with it, 0.9 m sideways: passing it there is 0.9 m
    assert climb_target(pos, target, [level], 1.2, level_first=[level]) == pos  # it goes first
    assert climb_target(pos, target, [level], 1.2, level_first=[(1.3, 0.0, -5.0)]) == target
    # begun at 3 m: it backs off to its distance under the one above, never below its start
    began = -3.0
    assert climb_target(pos, target, [(0.5, 0.0, -5.5)], 1.2, floor_m=began) == (
        0.0, 0.0, -5.5 + CLIMB_KEEP_M)
    assert climb_target(pos, target, [level], 1.2, [level], began)[2] == pytest.approx(
        -5.05 + CLIMB_KEEP_M)
    just_up = (0.0, 0.0, -3.5)  # 0.5 m into its climb, one 0.2 m above: down to its start
    assert climb_target(just_up, target, [(0.5, 0.0, -3.7)], 1.2, floor_m=began) == (
        0.0, 0.0, began)
    from companion.drone.leaving import LeavePlan

    plan = LeavePlan()
    plan.set_layer(3, 12.0, pos, (9.0, 9.0, 0.0))
    gains, limits = core_in(TO_FORMATION).ctl.gains, core_in(TO_FORMATION).join_ctl.limits
    waiting = (0.0, 0.0, -9.0 + CLIMB_KEEP_M)
    for _ in range(3):  # waiting under the other: not arrived, the climb stays the leg
        aim, _, _, done = plan.step(waiting, (0.0, 0.0, 0.0), gains, limits, (0.0, 0.0, 0.0),
                                    [crossing], [], 1.5)
        assert aim == waiting and not done and plan.climbing
    aim, _, _, _ = plan.step(waiting, (0.0, 0.0, 0.0), gains, limits, (0.0, 0.0, 0.0), [],
                             [], 1.5)
    assert aim == target and plan.climbing  # it has moved on: climb on
    # one unheard, that may still be flying (silent, lost in a partition): UNHEARD_DRIFT_M more
    from companion.drone.leaving import CLIMB_CLEAR_SHARE, UNHEARD_DRIFT_M

    pictured = (CLIMB_CLEAR_SHARE * 1.5 + 0.5 * UNHEARD_DRIFT_M, 0.0, -9.0)
    aim, _, _, _ = plan.step(pos, (0.0, 0.0, 0.0), gains, limits, (0.0, 0.0, 0.0),
                             [pictured], [], 1.5)
    assert aim == target  # heard where it is: beside the climb
    aim, _, _, _ = plan.step(pos, (0.0, 0.0, 0.0), gains, limits, (0.0, 0.0, 0.0),
                             [pictured], [], 1.5, unheard=[pictured])
    assert aim == waiting and plan.climbing


def test_a_crossing_waits_while_its_way_runs_under_a_descending_drone():
    from companion.drone.leaving import LeavePlan, path_clear

    gains, limits = core_in(TO_FORMATION).ctl.gains, core_in(TO_FORMATION).join_ctl.limits
    still = (0.0, 0.0, 0.0)
    plan = LeavePlan()
    plan.set_layer(1, 9.0, (0.0, 0.0, -9.0), (-6.0, 0.0, 0.0))
    plan.step((0.0, 0.0, -9.0), still, gains, limits, still, [], [], 1.5)  # at its layer
    assert not plan.climbing
    landing = (-4.8, 0.1, -9.5)  # landing from the layer above, over its home on my way
    assert not path_clear((-1.0, 0.0, -9.0), (-6.0, 0.0, -9.0), [landing], 1.5)
    assert path_clear((-1.0, 0.0, -9.0), (-6.0, 0.0, -9.0), [(-4.8, 3.0, -9.5)], 1.5)
    here = (-1.0, 0.0, -9.0)
    aim, _, _, _ = plan.step(here, still, gains, limits, still, [], [landing], 1.5)
    assert aim == here and plan.notes == ["leaving: waiting at its layer for a descending drone"]
    aim, _, _, _ = plan.step((-1.05, 0.0, -9.0), still, gains, limits, still, [], [landing], 1.5)
    assert aim == here  # the spot is kept
    aim, _, _, _ = plan.step((-1.05, 0.0, -9.0), still, gains, limits, still, [], [], 1.5)
    assert aim == (-6.0, 0.0, -9.0) and plan.notes[-1] == "leaving: crossing on"
    # the drone above began to land as this one came by: in its clearance, it moves out of it,
    # on the side away (not on through it, as before: 0.45 m)
    by = (-3.5, 0.3, -9.0)
    aim, _, _, _ = plan.step(by, still, gains, limits, still, [], [landing], 1.5)
    assert math.hypot(aim[0] - landing[0], aim[1] - landing[1]) == pytest.approx(1.5)
    assert aim[0] > by[0] - 1e-9 and aim[2] == by[2]  # away from the column, not towards home
    again, _, _, _ = plan.step((-3.4, 0.3, -9.0), still, gains, limits, still, [], [landing],
                               1.5)
    assert again == aim  # kept


def test_of_two_drones_climbing_to_one_layer_the_higher_id_moves():
    def leaving_core(drone_id: int):
        core = core_in(TO_FORMATION, drone_id=drone_id)
        core.handle(Input.LAND, 1.0)
        return core

    def other(i: int, layer: int) -> AgentState:
        return AgentState(agent_id=i, seq=1, time_s=1.7e9 + 1.0, phase_rad=0.0,
                          phase_rate_rad_s=0.0, flight_state=int(State.LEAVING), n_live=2,
                          pos_error_m=0.0, pos_ned_m=(5.0, 5.0, -5.0), layer=layer)

    pos = (2.0, 0.0, -5.0)
    for me, them, moves in ((2, 1, True), (1, 2, False)):
        core = leaving_core(me)
        out = core.tick(obs(1.0, pos, LinkSnapshot(frozenset({me}))))  # alone: by its rank
        first = out.state_msg.layer
        assert first >= 1 and core.leave.climbing
        rx = {them: Received(other(them, first), 1.1)}
        out = core.tick(obs(1.1, pos, LinkSnapshot(frozenset({1, 2}), roster=rx)))
        assert (out.state_msg.layer != first) is moves, (me, out.notes)
        target_alt = -core.leave.legs[0][2]
        assert target_alt == pytest.approx(layer_altitude_m(out.state_msg.layer,
                                                            core.curve_top_m))


def test_join_settle_needs_the_settle_time_within_tolerance():
    s = JoinSettle()
    assert not s.on_curve(0.1, 0.0)
    assert not s.on_curve(0.5, 0.5)  # left the tolerance: start again
    assert not s.on_curve(0.1, 1.0)
    assert not s.on_curve(math.nan, 1.2)
    assert not s.on_curve(0.1, 1.3)
    assert s.on_curve(0.1, 1.3 + JOIN_SETTLE_S + 0.01)


def test_pva_far_from_the_reference_gets_a_carrot():
    sp = shape("pva", (0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0),
               (0.0, 0.0, 0.0))
    assert sp.pos_ned_m == (CARROT_M, 0.0, 0.0) and sp.vel_ned_m_s == (2.0, 0.0, 0.0)


def test_pva_under_the_guards_push_flies_the_push_not_the_reference():
    """Near the reference, pva hands PX4 the reference's position and velocity with the law's
    command as feed-forward (a go-to leg's end without it); pushed, the drone's own position
    with the commanded velocity (push included), or PX4's position loop would fly it back."""
    near = shape("pva", (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.4, -0.9, 0.0),
                 (2.1, -0.3, 0.4))
    assert near.pos_ned_m == (0.5, 0.0, 0.0) and near.vel_ned_m_s == (1.0, 0.0, 0.0)
    assert near.acc_ned_m_s2 == (2.1, -0.3, 0.4)
    leg_end = shape("pva", (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), (1.4, -0.9, 0.0),
                    (2.1, -0.3, 0.4), leg=True)
    assert leg_end.pos_ned_m == (0.5, 0.0, 0.0) and leg_end.acc_ned_m_s2 == (0.0, 0.0, 0.0)
    pushed = shape("pva", (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.4, -0.9, 0.0),
                   (2.1, -0.3, 0.4), pushed=True)
    assert pushed.pos_ned_m == (0.0, 0.0, 0.0) and pushed.vel_ned_m_s == (1.4, -0.9, 0.0)
    assert pushed.acc_ned_m_s2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("kind", "leg"), [("acceleration", "velocity"),
                                           ("velocity", "velocity"), ("pva", "pva")])
def test_the_way_down_is_flown_with_feedback_in_px4(kind, leg):
    """An acceleration setpoint gets no feedback in PX4: a steady push keeps a leg short of
    its tolerance, so acceleration legs go as velocity setpoints."""
    assert leg_kind(kind) == leg


@pytest.mark.parametrize(("kind", "leg"), [("acceleration", "velocity"),
                                           ("velocity", "velocity"), ("pva", "pva")])
def test_the_join_legs_are_flown_with_feedback_in_px4(kind, leg):
    """The deconflicted join's legs are go-to legs as the way down is: on acceleration
    setpoints the PD's steady shortfall took two layers 1.5 m apart to 0.54 m in height as
    they crossed (0.75 m in all, SITL truth on the airframe), so they go as velocity ones."""
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "swarm": {"drones": [1, 2, 3]}, "control": {"setpoint": kind}})
    core = core_in(TO_FORMATION[:-1], cfg)
    assert core.state is State.JOINING
    out = core.tick(obs(1.0, (-5.0, 0.0, -2.0)))
    assert core.join.plan is not None and out.setpoint is not None
    assert out.setpoint.kind == leg


def test_guard_push_is_bounded_under_a_flood_of_fake_neighbours():
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"setpoint": "velocity"}})
    pos = (2.0, 0.0, -5.0)
    fakes = {i: AgentState(agent_id=i, seq=1, time_s=1.7e9 + 1.0, phase_rad=0.0,
                           phase_rate_rad_s=0.2, flight_state=int(State.FORMATION), n_live=2,
                           pos_error_m=0.0,  # all on one side:
                           pos_ned_m=(pos[0] + 0.05, pos[1] + 0.001 * i, pos[2]))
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


def test_the_side_stepped_aside_to_is_kept_while_the_column_drifts():
    """Under a failing drone the core steps its reference aside, and keeps that side while the
    column drifts across it (recomputed, the side would swap: straight through the column)."""
    core = core_in(TO_FORMATION)
    pos = (2.0, 0.0, -5.0)
    core.tick(obs(1.0, pos, LinkSnapshot(frozenset({1}))))
    ref = core.ref_ned_m

    def failing_above(dn_m: float, t: float):
        st = AgentState(agent_id=2, seq=1, time_s=1.7e9 + t, phase_rad=0.0, phase_rate_rad_s=0.0,
                        flight_state=int(State.FAILSAFE), n_live=2, pos_error_m=0.0,
                        pos_ned_m=(ref[0] + dn_m, ref[1], ref[2] - 2.0))
        rx = {2: Received(st, t)}
        return LinkSnapshot(frozenset({1, 2}), roster=rx)

    out = core.tick(obs(1.02, pos, failing_above(-0.05, 1.02)))  # just south of it: go north
    assert any("m aside from a descending or climbing drone's path" in n for n in out.notes)
    spot = core.aside.spot
    assert spot is not None and spot[0] > ref[0] + 1.0
    core.tick(obs(1.04, pos, failing_above(0.2, 1.04)))  # now north of it: away would be south
    assert core.aside.spot == spot
    out = core.tick(obs(1.06, pos, LinkSnapshot(frozenset({1}))))  # it has gone
    assert core.aside.spot is None and "back from stepping aside" in out.notes


def test_a_change_of_hold_goes_into_the_roster_on_three_ticks_in_a_row():
    from companion.drone.holding import CHANGE_REPEATS
    from companion.link.swarm.wire import FORMATION_HELD

    core = core_in(TO_FORMATION)
    pos = (2.0, 0.0, -5.0)
    for k in range(CHANGE_REPEATS + 1):  # the state change, then the period
        core.tick(obs(1.0 + 0.02 * k, pos, LinkSnapshot(frozenset({1}))))
    held = AgentState(agent_id=2, seq=1, time_s=1.7e9, phase_rad=0.0, phase_rate_rad_s=0.0,
                      flight_state=int(State.HOLDING), n_live=2, pos_error_m=0.0,
                      pos_ned_m=(9.0, 9.0, -5.0))
    link = LinkSnapshot(frozenset({1, 2}), roster={2: Received(held, 1.1)})
    outs = [core.tick(obs(1.1 + 0.02 * k, pos, link)) for k in range(CHANGE_REPEATS + 1)]
    assert all(o.state_msg.autopilot_flags & FORMATION_HELD for o in outs)
    assert [o.roster_due for o in outs] == [True] * CHANGE_REPEATS + [False]


def test_the_state_goes_to_the_neighbours_at_the_state_rate_and_a_change_at_once():
    """At 50 Hz with ``control.state_rate_hz`` 10 every fifth tick's state goes out; a change
    of state or hold goes out at once (with the roster)."""
    core = core_in(TO_FORMATION)
    assert core.announcer.state_every == 5
    pos = (2.0, 0.0, -5.0)
    outs = [core.tick(obs(1.0 + 0.02 * k, pos)) for k in range(20)]
    assert all(o.state_msg is not None for o in outs)  # the roster's, when it is due
    assert all(o.state_due for o in outs[:3])  # the change to formation: at once
    assert [k for k, o in enumerate(outs) if o.state_due][3:] == [4, 9, 14, 19]  # every fifth
    assert all(o.state_due for o in outs if o.roster_due)
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "control": {"state_rate_hz": 500.0}})
    assert core_in(TO_FORMATION, cfg).announcer.state_every == 1  # never more often than the ticks


def test_a_crossing_waits_beside_a_drone_still_climbing_to_its_layer():
    from companion.drone.leaving import climb_column, layer_altitude_m, path_clear

    top_m = 6.0
    climbing = (-0.5, -1.0, -7.0)  # on its way up to layer 6
    column = climb_column(climbing, 6, top_m)
    assert column == (-0.5, -1.0, -layer_altitude_m(6, top_m))
    assert climb_column((-0.5, -1.0, -layer_altitude_m(6, top_m) + 0.2), 6, top_m) is None
    assert climb_column(climbing, 0, top_m) is None  # no layer yet
    low = -layer_altitude_m(5, top_m)  # a crossing at layer 5 over that climb waits
    assert column is not None and not path_clear((2.0, -1.0, low), (-4.0, -1.0, low), [column],
                                                 1.5)


def test_the_last_failsafe_and_the_guard_go_out_in_the_state():
    from companion.flight.checks import FAILSAFE_CODES, failsafe_text
    from companion.link.swarm.wire import GUARD_ACTIVE

    core = core_in(TO_FORMATION)
    out = core.tick(obs(1.0, (0.0, 2.0, -5.0)))
    assert out.state_msg is not None and out.state_msg.failsafe == 0
    assert not out.state_msg.autopilot_flags & GUARD_ACTIVE
    assert (out.state_msg.eph_m, out.state_msg.epv_m) == (-1.0, -1.0)  # none reported
    near = AgentState(agent_id=2, seq=1, time_s=1.7e9 + 1.0, phase_rad=0.0,
                      phase_rate_rad_s=0.0, flight_state=int(State.FORMATION), n_live=2,
                      pos_error_m=0.0, pos_ned_m=(0.0, 2.3, -5.0))
    link = LinkSnapshot(frozenset({1, 2}), {2: Received(near, 1.1)})
    out = core.tick(obs(1.1, (0.0, 2.0, -5.0), link))
    assert out.state_msg is not None and out.state_msg.autopilot_flags & GUARD_ACTIVE
    out = core.tick(obs(1.2, (60.0, 0.0, -5.0)))  # outside the geofence: fails safe
    assert core.state is State.FAILSAFE and out.state_msg is not None
    assert out.state_msg.failsafe == FAILSAFE_CODES[Input.GEOFENCE]
    assert failsafe_text(out.state_msg.failsafe) == "geofence"


def test_of_two_level_climbs_the_one_bound_for_the_lower_layer_goes_first():
    """Drone 5 (layer 5) waits level beside drone 4 (layer 4) and a formation drone; drone 4
    does not wait for drone 5 (bound above it), so the two never wait for each other."""
    from companion.drone.transit import Transit
    from companion.law.control import Gains, Limits

    cfg = parse_config({"swarm": {"drones": [3, 4, 5]}})

    def rx(i: int, state: State, layer: int) -> Received:
        return Received(AgentState(agent_id=i, seq=1, time_s=1.0, phase_rad=0.0,
                                   phase_rate_rad_s=0.0, flight_state=int(state), n_live=3,
                                   pos_ned_m=(0.0, 0.0, -9.0), layer=layer), 1.0)

    p3, p4, p5 = (0.0, 2.0, -9.0), (0.9, 0.0, -9.0), (0.0, 0.0, -9.0)
    others5 = {3: rx(3, State.FORMATION, 0), 4: rx(4, State.LEAVING, 4)}
    five = Transit(cfg, 5, 8.0, Gains(), Limits(), "pva", ranked=True)
    assert five._level_first([(3, p3), (4, p4)], others5, 5) == [p3, p4]
    four = Transit(cfg, 4, 8.0, Gains(), Limits(), "pva", ranked=True)
    others4 = {3: rx(3, State.FORMATION, 0), 5: rx(5, State.LEAVING, 5)}
    assert four._level_first([(3, p3), (5, p5)], others4, 4) == [p3]
