"""``companion analyze`` on PX4 ULogs: a simulated flight written as real ``.ulg`` files (the
SITL's PX4 topic definitions, :mod:`sitl.ulog`) analyses like its own CSV flight log; ids,
clocks, sources and malformed files."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.analysis.batch_sim import simulate, write_sim_log
from companion.analysis.summary import summarize
from companion.cli import main
from companion.config.load import load_config
from companion.errors import FlightLogError
from companion.logs.flight_log import FlightLog
from companion.logs.reading import read_flight
from companion.logs.ulog_reader import read_ulogs
from swarm_sitl.px4_ulog import TOPICS
from swarm_sitl.ulog import ULogWriter, px4_layout

BOOT_S = 20.0  # offboard starts this long after boot
GPS = ("uint64_t timestamp", "uint64_t time_utc_usec")


@pytest.fixture(scope="module")
def sim_log() -> FlightLog:
    cfg = load_config(None, overrides={"sim": {"agents": 3, "duration_s": 30.0}})
    log = simulate(cfg)
    assert log is not None
    return log


def _flat(fields: list[str], values: dict[str, Any]) -> list[Any]:
    out: list[Any] = []
    for text in fields:
        type_, name = text.split()
        if name.startswith("_padding"):
            continue
        n = int(type_.partition("[")[2].rstrip("]") or 0)
        v = values.get(name, (0,) * n if n else 0)
        out += list(v) if n else [v]
    return out


def write_ulog(path: Path, log: FlightLog, agent: int, boot_shift_s: float = 0.0,
               sysid: int | None = None, utc_s: float | None = None,
               carrot_s: float | None = None) -> None:
    """Agent ``agent`` of a simulated flight as a PX4 ULog: disarmed, takeoff, offboard for
    the flight, land. Its boot clock starts ``boot_shift_s`` after the others'. With
    ``carrot_s``, ``pva`` setpoints (position: the reference) whose position is a carrot 1 m
    above the reference for the last ``carrot_s`` seconds (the start of a leave's climb)."""
    c = log.columns
    m = c["id"] == agent
    t = c["t_s"][m] + BOOT_S - boot_shift_s
    w = ULogWriter(path.open("wb"))
    topics = dict(TOPICS, vehicle_gps_position=GPS)
    layout = {name: px4_layout(list(f)) for name, f in topics.items()}
    for name, fields in layout.items():
        w.add_format(name, fields)
    w.add_info("sys_name", "PX4")
    w.add_parameter("MAV_SYS_ID", sysid if sysid is not None else agent)
    ids = {name: w.subscribe(name) for name in layout}

    def put(name: str, t_s: float, **values: Any) -> None:
        w.write(ids[name], *_flat(layout[name], {"timestamp": round(t_s * 1e6), **values}))

    for t_s, nav, arming in ((BOOT_S - 10, 4, 1), (BOOT_S - 5, 17, 2), (BOOT_S, 14, 2)):
        put("vehicle_status", t_s - boot_shift_s, nav_state=nav, arming_state=arming)
    nan3 = (np.nan,) * 3
    for k in np.flatnonzero(m):
        ts = c["t_s"][k] + BOOT_S - boot_shift_s
        put("vehicle_local_position", ts, xy_valid=True, z_valid=True,
            **{f: c[col][k] for f, col in zip(("x", "y", "z", "vx", "vy", "vz"),
               ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s"), strict=True)})
        acc = (c["ax_cmd_m_s2"][k], c["ay_cmd_m_s2"][k], c["az_cmd_m_s2"][k])
        pos = nan3
        if carrot_s is not None:
            up = 1.0 if c["t_s"][k] > c["t_s"][m][-1] - carrot_s else 0.0
            pos = (c["xd_m"][k], c["yd_m"][k], c["zd_m"][k] - up)
        put("trajectory_setpoint", ts, position=pos, velocity=nan3, acceleration=acc,
            jerk=nan3, yaw=np.nan, yawspeed=np.nan)
        if utc_s is not None and round(ts * 50) % 50 == 0:
            put("vehicle_gps_position", ts, time_utc_usec=round((utc_s + ts) * 1e6))
    put("vehicle_status", t[-1] + 0.01, nav_state=18, arming_state=2)
    w.close()


def test_a_flight_as_ulogs_analyses_like_its_csv(tmp_path: Path, sim_log: FlightLog) -> None:
    for agent in (1, 2, 3):
        write_ulog(tmp_path / f"vehicle-{agent}.ulg", sim_log, agent)
    log = read_ulogs(tmp_path)
    c = log.columns
    assert log.agent_ids() == [1, 2, 3] and log.meta[1]["clock"] == "boot"
    assert set(np.unique(c["state"])) == {"joining", "formation"}  # positions: offboard only
    ring = c["state"] == "formation"
    assert set(c["n_live"][ring]) == {3} and set(c["lead_id"][ring]) == {1.0, 2.0, 3.0}
    assert np.all(c["lead_id"][ring] != c["id"][ring])
    a, b = summarize(sim_log), summarize(log)
    assert b.time_to_spacing_5pct_s == pytest.approx(a.time_to_spacing_5pct_s, abs=0.2)
    assert b.time_to_spacing_1pct_s == pytest.approx(a.time_to_spacing_1pct_s, abs=0.2)
    assert b.final_spacing_error_pct == pytest.approx(a.final_spacing_error_pct, abs=0.5)
    assert b.min_separation_m == pytest.approx(a.min_separation_m, abs=1e-3)
    assert b.decay_rate_theory_per_s == a.decay_rate_theory_per_s
    for agent, r in a.rmse_m.items():  # the same order: the ULog's formation starts after the
        for ax in "xyz":                # companion's 1 s settle rule, the simulation's at once
            assert b.rmse_m[agent][ax] == pytest.approx(r[ax], rel=0.5, abs=1e-4)


def test_a_pva_setpoints_carrot_ends_the_formation_before_the_drone_moves(
        tmp_path: Path, sim_log: FlightLog) -> None:
    """A ``pva`` ULog's setpoint position is the reference in formation and a carrot towards
    the leg's end as the drone starts to leave: those rows are the leave's, not formation
    rows measured against a reference a metre off."""
    for agent in (1, 2, 3):
        write_ulog(tmp_path / f"vehicle-{agent}.ulg", sim_log, agent, carrot_s=2.0)
    c = read_ulogs(tmp_path).columns
    last = c["t_s"] > c["t_s"].max() - 1.9
    assert set(np.unique(c["state"][last])) == {"leaving"}
    assert "formation" in set(c["state"])
    rmse = summarize(sim_log).rmse_m
    for agent, r in summarize(read_ulogs(tmp_path)).rmse_m.items():
        assert r["z"] == pytest.approx(rmse[agent]["z"], rel=0.5, abs=1e-3)


def test_gps_time_aligns_vehicles_that_booted_apart(tmp_path: Path, sim_log: FlightLog) -> None:
    for agent, shift in ((1, 0.0), (2, 7.3), (3, -2.1)):  # real vehicles boot when powered
        write_ulog(tmp_path / f"vehicle-{agent}.ulg", sim_log, agent, shift, utc_s=1.7e9 + shift)
    log = read_ulogs(tmp_path)
    assert log.meta[2]["clock"] == "utc" and log.columns["t_s"].min() > 1.7e9
    a, b = summarize(sim_log), summarize(log)
    assert b.time_to_spacing_5pct_s == pytest.approx(a.time_to_spacing_5pct_s, abs=0.2)
    assert b.final_spacing_error_pct == pytest.approx(a.final_spacing_error_pct, abs=0.5)


def test_ids_from_name_parameter_or_mapping(tmp_path: Path, sim_log: FlightLog) -> None:
    write_ulog(tmp_path / "log_0_2024-5-1.ulg", sim_log, 1, sysid=7)  # PX4's own file name
    write_ulog(tmp_path / "vehicle-2.ulg", sim_log, 2, sysid=1)
    assert read_ulogs(tmp_path).agent_ids() == [2, 7]
    assert read_ulogs(tmp_path, ids={"log_0_2024-5-1.ulg": 4}).agent_ids() == [2, 4]
    with pytest.raises(FlightLogError, match="also"):
        read_ulogs(tmp_path, ids={"log_0_2024-5-1.ulg": 2})
    write_ulog(tmp_path / "log_1.ulg", sim_log, 3, sysid=0)
    with pytest.raises(FlightLogError, match="--ulog-id"):
        read_ulogs(tmp_path / "log_1.ulg")


def test_source_auto_prefers_csv_and_cli_reads_ulogs(tmp_path: Path, sim_log: FlightLog,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    for agent in (1, 2, 3):
        write_ulog(tmp_path / f"vehicle-{agent}.ulg", sim_log, agent)
    assert read_flight(tmp_path).meta[1]["source"] == "ulog"
    write_sim_log(sim_log, tmp_path)
    assert read_flight(tmp_path).meta[1]["source"] == "sim"
    assert read_flight(tmp_path, "ulog").meta[1]["source"] == "ulog"
    assert read_flight(tmp_path / "vehicle-1.ulg").agent_ids() == [1]
    cfg = tmp_path / "swarm.toml"
    cfg.write_text('[curve]\ntype = "dumbbell"\n')
    assert main(["analyze", "--json", "--source", "ulog", "--config", str(cfg), str(tmp_path),
                 "--plots", "--plots-dir", str(tmp_path / "fig")]) == 0
    out = capsys.readouterr().out
    assert json.loads(out[: out.rindex("}") + 1])["agents"] == 3
    assert (tmp_path / "fig" / "phase_separation.png").is_file()
    assert main(["analyze", "--ulog-id", "nonsense", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("config error: --ulog-id:")


@pytest.mark.parametrize("damage", ["random", "header", "no_position", "zeroed"])
def test_a_malformed_ulog_is_one_error_line_exit_2(tmp_path: Path, sim_log: FlightLog,
                                                    capsys: pytest.CaptureFixture[str],
                                                    damage: str) -> None:
    good = tmp_path / "good.ulg"
    write_ulog(good, sim_log, 1)
    data = bytearray(good.read_bytes())
    bad = tmp_path / "vehicle-1.ulg"
    if damage == "random":
        data = bytearray(os.urandom(4000))
    elif damage == "header":
        data = data[:10]
    elif damage == "no_position":
        w = ULogWriter(bad.open("wb"))
        w.add_format("vehicle_status", px4_layout(list(TOPICS["vehicle_status"])))
        w.subscribe("vehicle_status")
        w.close()
        data = bytearray(bad.read_bytes())
    else:
        data[len(data) // 2 : len(data) // 2 + 200] = bytes(200)
    bad.write_bytes(bytes(data))
    with pytest.raises(FlightLogError):
        read_ulogs(bad)
    assert main(["analyze", str(bad)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"flight log error: {bad}"), captured
    assert captured.out == ""


def test_a_log_cut_short_by_a_crash_is_read_up_to_the_cut(tmp_path: Path,
                                                         sim_log: FlightLog) -> None:
    path = tmp_path / "vehicle-1.ulg"
    write_ulog(path, sim_log, 1)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 5])  # a torn last message
    log = read_ulogs(path)
    assert 0 < len(log) < np.count_nonzero(sim_log.columns["id"] == 1)


def test_the_console_replays_ulogs_like_csvs(tmp_path: Path, sim_log: FlightLog) -> None:
    from companion.console.replay import load_replay

    for agent in (1, 2, 3):
        write_ulog(tmp_path / f"vehicle-{agent}.ulg", sim_log, agent)
    r = load_replay(tmp_path)  # what companion console --replay DIR reads
    last = r["frames"][-1]
    assert [d["id"] for d in last["drones"]] == [1, 2, 3] and last["figures"]["n_ring"] == 3
    assert r["duration"] == pytest.approx(30.0, abs=0.5)


def test_a_climb_through_the_curves_upper_branch_is_not_formation() -> None:
    """Leaving from the dumbbell's crossing, a drone climbs through the upper branch: near the
    curve again, but at a phase π away; the formation ended where the phase jumped."""
    from companion.logs.ulog_reader import last_near

    near = np.array([False, True, True, True, False, False, True, True, False])
    phase = np.array([0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 3.1, 3.1, 3.1])
    assert last_near(near, 1, phase) == 3
    assert last_near(near, 1, None) == 7  # without the phases: the upper branch's row
    steady = np.linspace(0.0, 0.08, 9)
    assert last_near(near, 1, steady) == 7  # no jump: formation to the last near row


def test_a_pva_setpoint_is_carried_along_its_velocity_to_each_row() -> None:
    """Rows logged between two setpoints are compared with where the setpoint's reference had
    moved by then, not with where it was when it was sent; a stale one is no setpoint."""
    from companion.logs.ulog_reader import SETPOINT_MAX_AGE_S, Track, setpoints_at_rows

    sp = np.array([[1.0, 2.0, -3.0, 2.0, 0.0, -1.0, np.nan, np.nan, np.nan]])
    rows = np.array([0.05, 0.1, 0.12, 0.1 + SETPOINT_MAX_AGE_S + 0.01])
    z3 = np.zeros((len(rows), 3))
    tr = Track(path=Path("v1.ulg"), agent=1, t_s=rows, pos=z3, vel=z3,
               status_t_s=np.zeros(0), nav_state=np.zeros(0, np.int64),
               arming_state=np.zeros(0, np.int64), sp_t_s=np.array([0.1]), sp=sp,
               utc_offset_s=None)
    at = setpoints_at_rows(tr)
    assert np.isnan(at[0]).all() and np.isnan(at[3]).all()  # before the first; stale
    assert at[1, 0:3] == pytest.approx([1.0, 2.0, -3.0])
    assert at[2, 0:3] == pytest.approx([1.04, 2.0, -3.02])  # 20 ms along (2, 0, -1) m/s
    assert np.isnan(at[2, 6:9]).all()
