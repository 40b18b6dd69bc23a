"""The console's frames (companion/console/feed.py, replay.py): which buttons the flight
machine allows, what the events say, the figures, the loss estimate, a replay of logs, and the
verb's flag errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.cli import main
from companion.console.feed import FrameBuilder, enabled_actions, takes
from companion.console.replay import replay_frames
from companion.flight.machine import TRANSITIONS, Input, State
from companion.link.swarm.store import Received
from companion.link.swarm.wire import FORMATION_HELD, AgentState
from companion.logs.flight_log import COLUMNS, FlightLog


def st(i: int, phase: float, state: State = State.FORMATION, t: float = 100.0, *,
       pos=(0.0, 0.0, -5.0), seq: int = 1, flags: int = 0, refused: int = 0, layer: int = 0):
    return Received(AgentState(agent_id=i, seq=seq, time_s=t, phase_rad=phase,
                               phase_rate_rad_s=0.0, flight_state=int(state), n_live=3,
                               pos_ned_m=pos, autopilot_flags=flags, cmd_rejected=refused,
                               layer=layer), t)


def test_every_button_follows_the_flight_machines_table():
    for state in State:
        assert takes("start", state) == ((state, Input.START) in TRANSITIONS
                                         and state is State.READY)
        assert takes("resume", state) == ((state, Input.START) in TRANSITIONS
                                          and state is State.HOLDING)
        for action, inp in (("hold", Input.HOLD), ("land", Input.LAND),
                            ("return", Input.RETURN)):
            assert takes(action, state) == ((state, inp) in TRANSITIONS)
    on = enabled_actions({1: State.READY, 2: State.HOLDING, 3: State.CONNECTING})
    # a hold while holding is taken in place (the table says so): the button stays enabled
    assert on == {"start": [1], "resume": [2], "hold": [2], "return": [2], "land": [2]}


def test_a_frame_has_rows_neighbours_gaps_and_figures():
    b = FrameBuilder(expected=(1, 2, 3, 4))
    live = frozenset({1, 2, 3})
    roster = {1: st(1, 0.0, pos=(0.0, 0.0, -5.0)), 2: st(2, 2.0, pos=(3.0, 0.0, -5.0)),
              3: st(3, 4.0, pos=(0.0, 4.0, -5.0))}
    f = b.frame(100.5, live, roster, {})
    d = {x["id"]: x for x in f["drones"]}
    assert {k: d[4][k] for k in ("state", "live", "code", "lead")} == {
        "state": "missing", "live": False, "code": None, "lead": None}
    assert d[1]["lead"] == 2 and d[1]["lag"] == 3 and d[1]["gap_ahead"] == 2.0
    assert math.isclose(d[1]["age_s"], 0.5)
    assert f["figures"]["n_live"] == 3 and f["figures"]["n_ring"] == 3
    assert math.isclose(f["figures"]["closest_m"], 3.0)
    assert math.isclose(f["figures"]["target_gap"], 2 * math.pi / 3)
    assert f["enabled"]["land"] == [1, 2, 3] and f["enabled"]["start"] == []
    f2 = b.frame(101.5, live, roster, {})
    assert math.isclose(f2["figures"]["formation_s"], 1.0)


def test_the_newest_of_roster_and_full_rate_state_is_shown():
    b = FrameBuilder()
    f = b.frame(101.0, frozenset({1}), {1: st(1, 0.0, State.JOINING, t=100.0)},
                {1: st(1, 0.1, State.FORMATION, t=100.9)})
    assert f["drones"][0]["state"] == "formation" and math.isclose(f["drones"][0]["age_s"], 0.1)


def test_events_say_who_holds_leaves_fails_refuses_and_goes_silent():
    b = FrameBuilder()
    b.frame(100.0, frozenset({1, 2}), {1: st(1, 0.0), 2: st(2, 3.0)}, {})
    f = b.frame(101.0, frozenset({1, 2}), {
        1: st(1, 0.0, State.LEAVING, t=101.0, layer=2),
        2: st(2, 3.0, t=101.0, flags=FORMATION_HELD, refused=2)}, {})
    texts = [e["text"] for e in f["events"]]
    assert "drone 1 is leaving on transit layer 2" in texts
    assert "drone 2 holds the formation for a reason of its own" in texts
    assert "drone 2 refused 2 command(s) (2 in all)" in texts
    f = b.frame(102.0, frozenset({1}), {1: st(1, 0.0, State.FAILSAFE, t=102.0)}, {})
    assert [e["kind"] for e in f["events"]] == ["failsafe", "silent"]
    silent = {x["id"]: x for x in f["drones"]}[2]
    assert silent["live"] is False and math.isclose(silent["age_s"], 1.0)  # greyed, its age
    assert f["figures"]["n_live"] == 1


def test_link_loss_is_estimated_from_the_sequence_numbers():
    b = FrameBuilder(state_every=5)
    for k in range(11):  # 10 ticks a second; a state every 5 ticks, half of them received
        b.frame(100.0 + k, frozenset({1}), {}, {1: st(1, 0.0, t=100.0 + k, seq=50 * k)},
                {1: 5 * k})
    assert b.frame(111.0, frozenset({1}), {}, {1: st(1, 0.0, t=111.0, seq=550)},
                   {1: 55})["drones"][0]["loss_pct"] == 50.0


def _log(rows: list[dict]) -> FlightLog:
    cols = {c: np.array([r.get(c, math.nan) for r in rows],
                        dtype=object if c == "state" else np.float64) for c in COLUMNS}
    return FlightLog(cols, {})


def test_a_replay_has_frames_on_a_10_hz_grid_and_the_events_between_them():
    rows = [{"t_s": 1000.0 + k * 0.02, "id": float(i), "state": "joining" if k < 50 else
             "formation", "phase_rad": 2.0 * i, "x_m": float(i), "y_m": 0.0, "z_m": -5.0,
             "xd_m": float(i), "yd_m": 0.0, "zd_m": -5.0, "n_live": 2.0}
            for k in range(150) for i in (1, 2)]
    r = replay_frames(_log(rows))
    assert r["duration"] == pytest.approx(2.98) and len(r["frames"]) == 30
    assert [d["id"] for d in r["frames"][0]["drones"]] == [1, 2]
    assert r["frames"][10]["t"] == pytest.approx(1.0)
    kinds = [(e["id"], e["text"]) for e in r["events"]]
    assert (1, "drone 1 is in formation") in kinds and r["frames"][-1]["figures"]["n_ring"] == 2


@pytest.mark.parametrize(("argv", "flag"), [
    (["--listen", "0.0.0.0:8080"], "--listen"),
    (["--listen", "nowhere"], "--listen"),
    (["--listen", "127.0.0.1:70000"], "--listen"),
    ([], "--config"),
    (["--replay", "runs/x", "--operator", "me"], "--operator"),
    (["--tls-cert", "a.pem", "--config", "configs/sitl.toml"], "--tls-cert"),
    (["--tls-client-ca", "ca.pem", "--config", "configs/sitl.toml"], "--tls-client-ca"),
])
def test_console_flag_errors_are_one_line_exit_2(capsys, argv, flag):
    assert main(["console", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"config error: {flag}: "), err


def test_an_operator_without_a_key_is_refused_under_mtls(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(f'[security]\nprofile = "mtls"\nkeys_dir = "{tmp_path}"\n'
                   'operators = ["operator", "ann"]\n')
    assert main(["console", "--config", str(cfg), "--operator", "bob"]) == 2
    assert "not one of security.operators" in capsys.readouterr().err
    assert main(["console", "--config", str(cfg), "--operator", "ann"]) == 2
    assert "no operator key" in capsys.readouterr().err


def test_a_drone_holding_in_the_air_shows_why_and_how_long_in_its_row():
    from companion.console.feed import drone_cells
    from companion.drone.air_hold import HoldWhy
    from companion.flight.machine import State
    from companion.link.swarm.wire import AgentState

    s = AgentState(agent_id=3, seq=1, time_s=1.7e9, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=int(State.HOLDING), n_live=1, hold_why=int(HoldWhy.CANNOT_FLY),
                   state_age_s=12.0)
    assert drone_cells(s)["hold_why"] == "12 s: offboard refused: cannot fly its way down"


def test_a_row_shows_the_gnss_accuracy_the_guard_and_the_last_failsafe_and_an_event_says_it():
    from companion.console.feed import drone_cells
    from companion.drone.air_hold import HoldWhy
    from companion.flight.checks import ACCURACY_FAILSAFE, FAILSAFE_CODES
    from companion.link.swarm.wire import GUARD_ACTIVE, decode_state, encode_state

    s = AgentState(agent_id=2, seq=1, time_s=1.7e9, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=int(State.HOLDING), n_live=3, gps_fix=3, eph_m=1.0, epv_m=1.5,
                   autopilot_flags=GUARD_ACTIVE, failsafe=ACCURACY_FAILSAFE,
                   hold_why=int(HoldWhy.ACCURACY), state_age_s=2.0)
    cells = drone_cells(decode_state(encode_state(s)))  # as it comes over the wire
    assert (cells["gps"], cells["eph"], cells["epv"]) == ("3D", 1.0, 1.5)
    assert cells["guard"] is True and cells["failsafe"] == "position accuracy degraded"
    assert cells["hold_why"] == "2 s: position accuracy degraded: leaving to land"
    quiet = drone_cells(AgentState(agent_id=1, seq=1, time_s=1.0, phase_rad=0.0,
                                   phase_rate_rad_s=0.0, flight_state=6, n_live=3))
    assert (quiet["eph"], quiet["epv"], quiet["guard"], quiet["failsafe"]) == (
        None, None, False, None)  # not reported: nothing shown
    b = FrameBuilder()
    b.frame(100.0, frozenset({1}), {1: st(1, 0.0)}, {})
    lost = Received(AgentState(agent_id=1, seq=2, time_s=101.0, phase_rad=0.0,
                               phase_rate_rad_s=0.0, flight_state=int(State.FAILSAFE), n_live=1,
                               failsafe=FAILSAFE_CODES[Input.GEOFENCE]), 101.0)
    f = b.frame(101.0, frozenset({1}), {1: lost}, {})
    assert "drone 1 failed safe: geofence" in [e["text"] for e in f["events"]]
    assert f["drones"][0]["failsafe"] == "geofence"


def test_status_shows_the_gnss_accuracy_and_the_alerts():
    from companion.ground.status_table import alerts_text, autopilot_view
    from companion.link.swarm.wire import AP_ARMED, AP_LOCAL_OK, GUARD_ACTIVE

    s = AgentState(agent_id=2, seq=1, time_s=1.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                   flight_state=6, n_live=3, gps_fix=6, eph_m=0.018, epv_m=0.022,
                   flight_mode=7, battery_pct=90,
                   autopilot_flags=AP_ARMED | AP_LOCAL_OK | GUARD_ACTIVE, failsafe=4)
    assert autopilot_view(s) == "OFFBOARD armed 90% RTK fixed ±0.018/0.022 m EKF ok"
    assert alerts_text(s) == "guard, failsafe: geofence"
