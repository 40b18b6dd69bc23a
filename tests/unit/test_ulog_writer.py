"""The ULog writer (``sitl.ulog``) and the SITL vehicles' ULogs, read back with pyulog.

Real files, parsed by pyulog (the reference reader): every value round-trips, and pyulog
prints no warning and finds no corruption.
"""

from __future__ import annotations

import io
import math
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from swarm_sitl.fleet_config import ConfigError, from_args, from_toml
from swarm_sitl.modes import Input, State
from swarm_sitl.navigator import Setpoint
from swarm_sitl.px4_ulog import TOPICS, FleetULog
from swarm_sitl.ulog import MAGIC, ULogError, ULogWriter, px4_layout
from swarm_sitl.vehicle import Vehicle

DT = 0.005


def parse(path: Path) -> ULog:
    """pyulog's parse; fails the test on any warning it prints or corruption it finds."""
    said = io.StringIO()
    with redirect_stdout(said):
        ulog = ULog(str(path))
    assert said.getvalue() == "", said.getvalue()
    assert not ulog.file_corruption
    return ulog


def test_every_message_type_round_trips_through_pyulog(tmp_path: Path) -> None:
    path = tmp_path / "t.ulg"
    w = ULogWriter(path.open("wb"), start_us=1234)
    w.add_format("sample", ["uint64_t timestamp", "double d", "float[3] v", "int32_t i",
                            "uint16_t u", "int8_t s", "bool b", "char[4] tag"])
    w.add_format("tick", px4_layout(["uint64_t timestamp", "uint8_t n"]))
    w.add_info("sys_name", "PX4")
    w.add_info("ver_sw_release", 0x010F00FF, "uint32_t")
    w.add_parameter("MAV_SYS_ID", 3)
    w.add_parameter("MPC_XY_VEL_MAX", 12.5)
    sample, tick, tick2 = w.subscribe("sample"), w.subscribe("tick"), w.subscribe("tick", 1)
    for k in range(5):
        w.write(sample, 1000 * k, k / 3, 1.5, -2.0, math.nan, -k, 65535, -128, k % 2 == 1, b"ab")
        w.write(tick, 1000 * k, k)
        w.write(tick2, 1000 * k + 1, 2 * k)
    w.log(4, 2500, "Failsafe: offboard lost, holding")
    w.sync()
    w.add_parameter("MPC_XY_VEL_MAX", 8.0)
    w.write(tick, 9000, 99)
    w.close()

    assert path.read_bytes()[:7] == MAGIC
    u = parse(path)
    assert u.start_timestamp == 1234
    assert u.msg_info_dict == {"sys_name": "PX4", "ver_sw_release": 0x010F00FF}
    assert u.get_version_info_str() == "v1.15.0"
    assert u.initial_parameters["MAV_SYS_ID"] == 3
    assert u.initial_parameters["MPC_XY_VEL_MAX"] == pytest.approx(12.5)
    assert [(n, v) for _, n, v in u.changed_parameters] == [("MPC_XY_VEL_MAX", 8.0)]
    s = u.get_dataset("sample").data
    assert list(s["timestamp"]) == [0, 1000, 2000, 3000, 4000]
    assert np.allclose(s["d"], np.arange(5) / 3) and np.isnan(s["v[2]"]).all()
    assert list(s["i"]) == [0, -1, -2, -3, -4] and set(s["u"]) == {65535}
    assert set(s["s"]) == {-128} and list(s["b"]) == [0, 1, 0, 1, 0]
    assert bytes(s["tag[0]"][:1].astype(np.uint8)) == b"a"
    assert list(u.get_dataset("tick").data["n"]) == [0, 1, 2, 3, 4, 99]
    assert list(u.get_dataset("tick", 1).data["n"]) == [0, 2, 4, 6, 8]
    [msg] = u.logged_messages
    assert (msg.log_level_str(), msg.timestamp) == ("WARNING", 2500)
    assert msg.message == "Failsafe: offboard lost, holding"


def test_px4_layout_sorts_by_size_and_pads_to_eight_bytes() -> None:
    assert px4_layout(["uint64_t timestamp", "bool ok", "float[3] v", "double d"]) == [
        "uint64_t timestamp", "double d", "float[3] v", "bool ok", "uint8_t[3] _padding0"]
    assert px4_layout(["uint64_t timestamp", "double d"]) == ["uint64_t timestamp", "double d"]


def test_misuse_is_refused(tmp_path: Path) -> None:
    w = ULogWriter(io.BytesIO())
    with pytest.raises(ULogError):
        w.add_format("bad", ["quaternion q"])
    w.add_format("ok", ["uint64_t timestamp"])
    with pytest.raises(ULogError):
        w.add_format("ok", ["uint64_t timestamp"])
    with pytest.raises(ULogError):
        w.subscribe("missing")
    w.subscribe("ok")
    with pytest.raises(ULogError):
        w.add_format("late", ["uint64_t timestamp"])
    with pytest.raises(ULogError):
        w.add_info("n", 3)  # a number needs its type


def fly(vehicles: list[Vehicle], log: FleetULog, t_s: float, until_s: float) -> float:
    while t_s < until_s - 1e-9:
        t_s += DT
        for v in vehicles:
            v.tick(t_s, DT)
        log.tick(t_s)
    return t_s


def test_sitl_vehicle_ulog_has_px4_topics_modes_and_values(tmp_path: Path) -> None:
    vs = [Vehicle(sysid=1, spawn_ne=(0.0, 0.0)),
          Vehicle(sysid=2, spawn_ne=(0.0, 2.5), origin_ned=(0.0, 2.5, 0.0))]
    log = FleetULog(tmp_path, vs, physics_hz=200.0)
    v = vs[0]
    t = fly(vs, log, 0.0, 1.0)
    v.apply(Input.ARM)
    v.apply(Input.TAKEOFF)
    t = fly(vs, log, t, 6.0)
    sp = Setpoint(acc=(0.5, 0.0, 0.0))
    v.autopilot.offboard_setpoint(sp)
    assert v.apply(Input.OFFBOARD).accepted
    while t < 8.0:  # a 50 Hz setpoint stream, then silence: offboard-loss failsafe → hold
        v.autopilot.offboard_setpoint(sp)
        t = fly(vs, log, t, t + 0.02)
    t = fly(vs, log, t, 10.0)
    assert v.state is State.HOLD
    v.apply(Input.LAND)
    t = fly(vs, log, t, 25.0)
    assert v.state is State.DISARMED
    log.close()

    u = parse(tmp_path / "vehicle-1.ulg")
    assert {d.name for d in u.data_list} == set(TOPICS)
    for name, fields in TOPICS.items():  # PX4's field names, all of them, types as PX4's
        got = {(f[0], f[1], f[2]) for f in u.message_formats[name].fields}
        for text in fields:
            type_, field = text.split()
            count = int(type_.partition("[")[2].rstrip("]") or 0)
            assert (type_.partition("[")[0], count, field) in got, (name, text)
    st = u.get_dataset("vehicle_status")
    assert [int(x) for _, x in st.list_value_changes("nav_state")] == [4, 17, 4, 14, 4, 18, 4]
    assert [int(x) for _, x in st.list_value_changes("arming_state")] == [1, 2, 1]
    fs = st.data["failsafe"][st.data["nav_state"] == 4]
    assert fs.any()  # the hold after offboard loss is a failsafe
    assert set(st.data["system_id"]) == {1}
    gaps = np.diff(st.data["timestamp"][:10]) / 1e6
    assert np.all(gaps <= 1.0 + 1e-6)  # status at 1 Hz while nothing changes

    lp = u.get_dataset("vehicle_local_position").data
    dt = np.diff(lp["timestamp"]) / 1e6
    assert np.allclose(dt, 0.02) and len(lp["timestamp"]) == pytest.approx(25.0 / 0.02, abs=2)
    assert lp["z"].min() == pytest.approx(-2.5, abs=0.05) and lp["z"][-1] == pytest.approx(0.0,
                                                                                        abs=0.01)
    assert lp["ref_lat"][0] == pytest.approx(47.397742) and bool(lp["xy_valid"].all())
    ts = u.get_dataset("trajectory_setpoint").data
    off = (ts["timestamp"] > 6.05e6) & (ts["timestamp"] < 7.9e6)
    assert np.allclose(ts["acceleration[0]"][off], 0.5) and np.isnan(ts["position[0]"][off]).all()
    assert np.isnan(ts["velocity[1]"][off]).all() and np.isnan(ts["jerk[2]"]).all()
    assert "Failsafe: offboard lost, holding" in [m.message for m in u.logged_messages]
    assert u.initial_parameters["MAV_SYS_ID"] == 1 and u.get_version_info_str() == "v1.15.0"
    other = parse(tmp_path / "vehicle-2.ulg").get_dataset("vehicle_local_position").data
    assert other["y"][0] == pytest.approx(0.0)  # its own local frame: origin at its spawn


def test_ulog_dir_option_and_toml_key(tmp_path: Path) -> None:
    assert from_args(["--ulog-dir", str(tmp_path / "u")]).ulog_dir == str(tmp_path / "u")
    toml = tmp_path / "fleet.toml"
    toml.write_text('ulog_dir = "logs"\n')
    assert from_toml(toml).ulog_dir == "logs"
    with pytest.raises(ConfigError, match="ulog_dir"):
        from_args(["--ulog-dir", str(toml)])  # a file, not a folder
