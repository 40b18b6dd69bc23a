"""Sensing profiles, Dryden wind, the rotor wake, the config keys and a vehicle flown on them."""

from __future__ import annotations

import math
import os
import statistics

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from swarm_sitl import fleet_config as config
from swarm_sitl.airframe.sensing import PROFILES, Sensing
from swarm_sitl.airframe.wake import wake_velocity
from swarm_sitl.airframe.wind import Wind, dryden_sigma_length
from swarm_sitl.fleet_config import ConfigError, FleetConfig
from swarm_sitl.modes import Input, State
from swarm_sitl.multirotor import Multirotors
from swarm_sitl.navigator import Setpoint
from swarm_sitl.peer_link import Outbox
from swarm_sitl.telemetry import attitude, estimator_status, gps_raw
from swarm_sitl.vehicle import Vehicle


@pytest.mark.parametrize(("name", "lo_m", "hi_m"), [("mocap", 1e-4, 5e-3), ("rtk", 5e-3, 5e-2),
                                                    ("gps", 0.3, 3.0)])
def test_each_profile_errs_by_its_order_of_magnitude_and_is_seeded(name, lo_m, hi_m) -> None:
    errs = []
    for seed in range(40):
        s = Sensing(PROFILES[name], seed)
        for _ in range(50):
            e, _ = s.step(0.02)
        errs.append(math.hypot(e[0], e[1]))
    rms = math.sqrt(statistics.fmean(x * x for x in errs))
    assert lo_m < rms < hi_m
    a, b = Sensing(PROFILES[name], 7), Sensing(PROFILES[name], 7)
    assert [a.step(0.02) for _ in range(5)] == [b.step(0.02) for _ in range(5)]


def test_dryden_follows_mil_f_8785c_and_the_mean_wind_blows_from_where_it_says() -> None:
    s_uv, s_w, l_uv, l_w = dryden_sigma_length(np.array([10.0]), 5.0)
    assert s_w[0] == pytest.approx(0.5)
    h_ft = 10.0 * 3.28084
    assert s_uv[0] == pytest.approx(0.5 / (0.177 + 0.000823 * h_ft) ** 0.4)
    assert l_w[0] == pytest.approx(10.0) and l_uv[0] > l_w[0]
    w = Wind(200, 5.0, from_deg=90.0, seed=3)  # from the East: blows West
    apart = np.zeros((200, 3))
    apart[:, 0], apart[:, 2] = np.arange(200) * 1000.0, -10.0  # a kilometre apart: independent
    samples = np.array([w.step(apart, 0.02) for _ in range(500)])
    mean = samples.reshape(-1, 3).mean(axis=0)
    assert mean[1] == pytest.approx(-5.0, abs=0.3) and abs(mean[0]) < 0.3
    assert samples[:, :, 2].std() == pytest.approx(0.5, rel=0.3)


def test_the_gusts_are_one_field_neighbours_feel_nearly_the_same_gust() -> None:
    pos = np.array([[0.0, 0.0, -3.0], [2.5, 0.0, -3.0], [500.0, 0.0, -3.0]])
    w = Wind(3, 5.0, from_deg=0.0, seed=4)
    gusts = np.array([w.step(pos, 0.01) for _ in range(20000)])  # 200 s, ~40 eddies
    gusts -= gusts.mean(axis=0)
    horizontal = np.corrcoef(gusts[:, :, 0].T)
    s_uv, _, l_uv, l_w = dryden_sigma_length(np.array([3.0]), 5.0)
    assert horizontal[0, 1] == pytest.approx(math.exp(-2.5 / l_uv[0]), abs=0.08)  # ≈ 0.9
    assert abs(horizontal[0, 2]) < 0.2  # 500 m away: its own air
    vertical = np.corrcoef(gusts[:, :, 2].T)[0, 1]
    assert vertical == pytest.approx(math.exp(-2.5 / l_w[0]), abs=0.15)  # small eddies: ≈ 0.45
    assert gusts[:, 0, 0].std() == pytest.approx(s_uv[0], rel=0.3)  # each still its σ
    same = Wind(2, 5.0, 0.0, seed=4).step(np.zeros((2, 3)), 0.01)
    assert same[0] == pytest.approx(same[1], abs=1e-3)  # one place, one air: no NaN, no error


def test_the_wake_pushes_down_below_a_vehicle_only() -> None:
    pos = np.array([[0.0, 0.0, -4.0], [0.0, 0.0, -3.0], [2.0, 0.0, -3.0], [0.0, 0.0, -5.0]])
    air = np.array([True, True, True, True])
    w = wake_velocity(pos, np.full(4, 9.81), air, 4 * math.pi * 0.1**2)
    assert 2.0 < w[1, 2] < 15.0  # 1 m under a hovering 1 kg quad: metres per second, down
    assert w[2, 2] < 0.05 * w[1, 2]  # 2 m to the side
    assert w[0, 2] > 0.0 and w[3, 2] == 0.0  # the topmost one (D = -5) feels nobody
    assert not wake_velocity(pos, np.full(4, 9.81), ~air, 0.13).any()


def test_the_flags_and_the_airframe_table_parse_and_name_their_keys(tmp_path) -> None:
    cfg = config.from_args(["--model", "multirotor", "--wind", "3", "--sensing", "rtk",
                            "--airframe", "qdrone"])
    assert (cfg.model, cfg.wind_m_s, cfg.sensing, cfg.airframe.preset) == \
        ("multirotor", 3.0, "rtk", "qdrone")
    assert cfg.physics_hz == 250.0 and config.from_args([]).physics_hz == 200.0
    toml = tmp_path / "f.toml"
    toml.write_text('model = "multirotor"\n[airframe]\nhover_thrust_error = 0.5\ncolour = 1\n'
                    'downwash = "yes"\n')
    with pytest.raises(ConfigError) as info:
        config.from_args(["--config", str(toml)])
    assert sorted(k for k, _ in info.value.problems) == ["airframe.colour", "airframe.downwash"]
    toml.write_text('model = "multirotor"\n[airframe]\nhover_thrust_error = 0.5\n')
    with pytest.raises(ConfigError) as info:
        config.from_args(["--config", str(toml)])
    assert [k for k, _ in info.value.problems] == ["airframe.hover_thrust_error"]
    with pytest.raises(ConfigError) as info:
        config.from_args(["--wind", "2"])  # the point model has no drag
    assert [k for k, _ in info.value.problems] == ["wind_m_s"]


class _Mav:
    def __init__(self) -> None:
        self.sent: dict[str, tuple] = {}

    def gps_raw_int_send(self, *a) -> None:
        self.sent["gps"] = a

    def estimator_status_send(self, *a) -> None:
        self.sent["est"] = a


def _vehicles(cfg: FleetConfig) -> list[Vehicle]:
    return [Vehicle(sysid=i + 1, spawn_ne=p, rigid_body=True, sensing=cfg.sensing, seed=cfg.seed)
            for i, p in enumerate(cfg.spawn_points())]


def test_a_vehicle_takes_off_flies_offboard_and_lands_on_the_airframe() -> None:
    cfg = FleetConfig(count=2, model="multirotor", physics_hz=250.0, sensing="rtk")
    vs = _vehicles(cfg)
    mr = Multirotors(vs, cfg)
    t, dt = 0.0, 1.0 / cfg.physics_hz

    def run(seconds: float) -> None:
        nonlocal t
        for _ in range(round(seconds / dt)):
            t += dt
            for v in vs:
                if v.state is State.OFFBOARD:
                    v.autopilot.offboard_setpoint(v.autopilot.setpoint)
            mr.tick(t, dt)

    for v in vs:
        v.apply(Input.ARM)
        v.apply(Input.TAKEOFF)
    run(4.0)
    assert all(v.state is State.HOLD and v.body.pos[2] < -2.2 for v in vs)
    truth, est = vs[0].body.pos, vs[0].est_pos
    assert 0.0 < math.dist(truth, est) < 0.1  # rtk: the estimate is not the truth
    for v in vs:
        v.autopilot.offboard_setpoint(Setpoint(vel=(1.0, 0.0, 0.0)))
        assert v.apply(Input.OFFBOARD).accepted
    run(2.0)
    assert vs[0].body.vel[0] > 0.5 and vs[0].body.att is not None
    assert vs[0].body.att[2] < -0.02  # nose down to fly North
    m = _Mav()
    gps_raw(vs[0].vs, m)
    estimator_status(vs[0].vs, m)
    enc = mavlink.MAVLink(Outbox(), srcSystem=1, srcComponent=1)
    attitude(vs[0].vs, enc)  # packed directly (sitl.mavlink_wire): decoded by pymavlink here
    (att,) = mavlink.MAVLink(None).parse_buffer(enc.file.packets[0])
    assert att.pitch < -0.04  # ATTITUDE: the body's own pitch, nose down
    assert m.sent["gps"][1] == mavlink.GPS_FIX_TYPE_RTK_FIXED and 5 < m.sent["gps"][11] < 100
    assert m.sent["est"][8] == pytest.approx(PROFILES["rtk"].eph_m)
    for v in vs:
        v.apply(Input.LAND)
    run(6.0)
    assert all(v.state is State.DISARMED and v.body.on_ground for v in vs)
