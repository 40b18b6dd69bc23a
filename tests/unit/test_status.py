import math

from companion.flight.machine import State
from companion.ground.status_table import swarm_rows
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AgentState


def st(i, phase, state=State.FORMATION, t=100.0, err=0.01):
    # arrived at local monotonic time t; the sender's wall clock is far off (it must not matter)
    return Received(AgentState(agent_id=i, seq=1, time_s=t + 3600.0, phase_rad=phase,
                               phase_rate_rad_s=0.0, flight_state=int(state), n_live=3,
                               pos_error_m=err, pos_ned_m=(0.0, 0.0, -5.0)), t)


def test_rows_gaps_and_spacing_error():
    roster = {1: st(1, 0.0), 2: st(2, 2.0), 3: st(3, 4.0), 4: st(4, 1.0, State.TAKING_OFF)}
    rows = {r.agent_id: r for r in swarm_rows(roster, frozenset({1, 2, 3, 4, 5}), 100.5)}
    assert set(rows) == {1, 2, 3, 4, 5}
    assert rows[1].gap_ahead_rad == 2.0 and math.isclose(rows[1].gap_behind_rad, 2 * math.pi - 4)
    target = 2 * math.pi / 3
    assert math.isclose(rows[1].spacing_error_pct, 100 * ((2 * math.pi - 4) - target) / target)
    assert rows[4].state == "taking_off" and rows[4].gap_ahead_rad is None  # not in the ring
    assert rows[5].state == "alive, no roster yet"
    assert math.isclose(rows[2].age_s, 0.5)


def test_dead_drones_are_not_listed():
    rows = swarm_rows({1: st(1, 0.0), 2: st(2, 3.0)}, frozenset({1}), 100.0)
    assert [r.agent_id for r in rows] == [1]
    assert rows[0].gap_ahead_rad is None  # alone in the ring


def test_command_counts_are_shown_per_drone():
    from companion.config.load import parse_config
    from companion.ground.status_table import render

    s = AgentState(agent_id=1, seq=1, time_s=100.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=int(State.READY), n_live=1, pos_error_m=math.nan,
                   pos_ned_m=(0.0, 0.0, 0.0), cmd_accepted=4, cmd_rejected=2)
    rows = swarm_rows({1: Received(s, 100.0)}, frozenset({1}), 100.0)
    assert (rows[0].cmd_accepted, rows[0].cmd_refused) == (4, 2)
    from rich.console import Console

    console = Console(width=160, record=True)
    console.print(render(parse_config({}), rows))
    assert "4/2" in console.export_text()


def test_expected_drones_that_are_not_live_are_listed_missing():
    rows = swarm_rows({1: st(1, 0.0)}, frozenset({1}), 100.0, expected=(1, 2, 3))
    assert [(r.agent_id, r.state) for r in rows] == [(1, "formation"), (2, "missing"),
                                                     (3, "missing")]


def test_the_autopilots_own_view_is_shown():
    from companion.ground.status_table import autopilot_view
    from companion.link.swarm.wire import AP_ARMED, AP_LOCAL_OK, FLIGHT_MODES

    s = AgentState(agent_id=1, seq=1, time_s=100.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=int(State.FORMATION), n_live=1, pos_error_m=0.0,
                   pos_ned_m=(0.0, 0.0, -5.0), autopilot_flags=AP_ARMED | AP_LOCAL_OK,
                   battery_pct=87, gps_fix=3, flight_mode=FLIGHT_MODES.index("OFFBOARD"))
    assert autopilot_view(s) == "OFFBOARD armed 87% 3D EKF ok"
    assert autopilot_view(AgentState(agent_id=2, seq=1, time_s=100.0, phase_rad=0.0,
                                     phase_rate_rad_s=0.0, flight_state=2,
                                     n_live=1)) == "UNKNOWN disarmed EKF not ok"


def test_a_drone_holding_in_the_air_shows_why_and_for_how_long():
    from companion.drone.air_hold import HoldWhy
    from companion.flight.machine import State
    from companion.ground.status_table import swarm_rows
    from companion.link.swarm.store import Received
    from companion.link.swarm.wire import AgentState

    s = AgentState(agent_id=2, seq=1, time_s=1.7e9, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=int(State.HOLDING), n_live=1, pos_ned_m=(0.0, 0.0, -3.0),
                   hold_why=int(HoldWhy.BLIND), state_age_s=34.4)
    (row,) = swarm_rows({2: Received(s, 10.0)}, frozenset({2}), 10.5)
    assert row.state == "holding 34 s: hears none of the drones in the air"
