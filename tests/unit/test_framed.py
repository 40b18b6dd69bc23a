"""The swarm frame (``frame.mode = "geodetic"``): the conversion, the wrapper, its safety.

All on fakes: :class:`FakeAutopilot` answers ``global_origin()`` with what the test sets, and
:class:`FramedAutopilot` is driven by calling it (no poll task is needed to decide).
"""

from __future__ import annotations

import asyncio
import math

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.analysis.summary import summarize
from companion.checklist.verdicts import preflight_problems
from companion.config.load import parse_config
from companion.flight.machine import State
from companion.link.autopilot.framed import (
    ORIGIN_SHIFT_MAX_M,
    FramedAutopilot,
    origin_of,
    origin_offset_ned_m,
    shifted,
)
from companion.link.autopilot.protocol import NO_GLOBAL_ORIGIN, AutopilotRefused, GlobalOrigin
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm, grid_homes

SWARM = GlobalOrigin(47.397742, 8.545594, 488.0)  # the SITL's default home
WGS84_A_M, WGS84_E2 = 6_378_137.0, 6.69437999014e-3


def geodetic_cfg(**extra: dict) -> object:
    return parse_config({"frame": {"mode": "geodetic", "origin": [47.397742, 8.545594, 488.0]},
                         **extra})


def run(coro):
    return asyncio.run(coro)


# --- the conversion ---------------------------------------------------------------------
def test_a_known_offset_matches_the_ellipsoids_radii_of_curvature():
    # 0.001° of latitude and of longitude from the origin, against the textbook radii of
    # curvature of WGS-84 (meridian M, prime vertical N) at the origin's latitude
    phi = math.radians(SWARM.lat_deg)
    w = 1.0 - WGS84_E2 * math.sin(phi) ** 2
    m_m, n_m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5, WGS84_A_M / math.sqrt(w)
    north = origin_offset_ned_m(GlobalOrigin(SWARM.lat_deg + 1e-3, SWARM.lon_deg, 488.0), SWARM)
    east = origin_offset_ned_m(GlobalOrigin(SWARM.lat_deg, SWARM.lon_deg + 1e-3, 488.0), SWARM)
    assert north[0] == pytest.approx(m_m * math.radians(1e-3), abs=0.01)  # ≈ 111.19 m
    assert east[1] == pytest.approx(n_m * math.cos(phi) * math.radians(1e-3), abs=0.01)  # 75.5
    assert abs(north[1]) < 1e-6 and abs(east[0]) < 1e-2
    up = origin_offset_ned_m(GlobalOrigin(SWARM.lat_deg, SWARM.lon_deg, 498.0), SWARM)
    assert up == pytest.approx((0.0, 0.0, -10.0), abs=1e-6)  # down is positive


@settings(max_examples=50, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-50, 50))
def test_offset_and_origin_are_each_others_inverse(n, e, d):
    back = origin_offset_ned_m(origin_of((n, e, d), SWARM), SWARM)
    assert math.dist(back, (n, e, d)) < 1e-6


def test_translation_error_is_the_documented_millimetres():
    # origins 100 m apart, the drone 100 m from its own origin: within 2.4 mm of the exact map
    worst_m = 0.0
    for k in range(8):
        a = k * math.pi / 4
        local = origin_of((100 * math.cos(a), 100 * math.sin(a), 0.0), SWARM)
        offset = origin_offset_ned_m(local, SWARM)
        for j in range(8):
            p = (100 * math.cos(j * math.pi / 4), 100 * math.sin(j * math.pi / 4), -10.0)
            exact = pymap3d.geodetic2ned(*pymap3d.ned2geodetic(*p, local.lat_deg, local.lon_deg,
                                                               local.alt_m),
                                         SWARM.lat_deg, SWARM.lon_deg, SWARM.alt_m)
            worst_m = max(worst_m, math.dist(shifted(p, offset), exact))
    assert 1e-4 < worst_m < 2.4e-3


# --- the wrapper ---------------------------------------------------------------------------
def framed(offset_ned_m=(10.0, -20.0, 0.5), pos=(1.0, 2.0, -3.0)):
    lines: list[str] = []
    fake = FakeAutopilot(origin=origin_of(offset_ned_m, SWARM))
    fake.pos[:] = pos
    return FramedAutopilot(fake, SWARM, say=lines.append), fake, lines


def test_positions_go_out_in_the_swarm_frame_and_setpoints_come_back_local():
    fw, fake, lines = framed()

    async def go() -> None:
        await fw.connect(1.0)
        try:
            s = fw.latest()
            assert s is not None
            assert s.pos_ned_m == pytest.approx((11.0, -18.0, -2.5), abs=1e-6)
            assert s.vel_ned_m_s == tuple(fake.vel)  # velocities are the same in both frames
            fw.send_setpoint("pva", (11.0, -18.0, -4.5), (0.5, 0.0, 0.0), (0.0, 0.1, 0.0))
            kind, p, v, a = fake._sp  # type: ignore[misc]
            assert kind == "pva" and p == pytest.approx((1.0, 2.0, -5.0), abs=1e-6)
            assert v == (0.5, 0.0, 0.0) and a == (0.0, 0.1, 0.0)
            assert fw.status().global_origin_ok
        finally:
            await fw.close()

    run(go())
    assert len(lines) == 1 and lines[0].startswith("frame: GPS global origin 47.39")


def test_without_an_origin_preflight_refuses_and_arming_is_refused():
    fw, fake, lines = framed()
    fake.origin = None
    cfg = geodetic_cfg()

    async def go() -> None:
        await fw.connect(1.0)
        try:
            assert fw.latest() is None  # no swarm frame, no position
            problems = preflight_problems(cfg, fw.latest(), fw.status(), fake.now_s)
            assert NO_GLOBAL_ORIGIN in problems
            with pytest.raises(AutopilotRefused, match="no GPS global origin"):
                await fw.arm()
            assert not fake.armed
            fake.origin = origin_of((1.0, 2.0, 0.0), SWARM)  # the GPS fix came
            await fw.refresh()
            problems = preflight_problems(cfg, fw.latest(), fw.status(), fake.now_s)
            assert problems == [], problems
            await fw.arm()
            assert fake.armed
        finally:
            await fw.close()

    run(go())
    assert lines[0] == f"frame: {NO_GLOBAL_ORIGIN}"


def test_local_mode_needs_no_origin():
    fake = FakeAutopilot()
    run(fake.connect(1.0))
    assert NO_GLOBAL_ORIGIN not in preflight_problems(parse_config({}), fake.latest(),
                                                      fake.status(), fake.now_s)


def flying(fw: FramedAutopilot, fake: FakeAutopilot) -> None:
    run(fw.refresh())
    fake.armed = fake.in_air = True
    fake.step(0.02)


def test_a_new_origin_on_the_ground_is_taken():
    fw, fake, lines = framed()
    run(fw.refresh())
    fake.origin = origin_of((13.0, -20.0, 0.5), SWARM)
    run(fw.refresh())
    assert fw.lost is None and fw.offset_ned_m == pytest.approx((13.0, -20.0, 0.5), abs=1e-6)
    assert "moved 3.00 m; swarm offset re-derived" in lines[-1]


def test_a_small_origin_reset_in_flight_keeps_swarm_positions_continuous():
    fw, fake, lines = framed()
    flying(fw, fake)
    before = fw.latest()
    assert before is not None
    # EKF reset: the origin moves 0.4 m north, the local coordinates 0.4 m south
    fake.move_origin(origin_of((10.4, -20.0, 0.5), SWARM), (-0.4, 0.0, 0.0))
    fake.step(0.02)
    held = fw.latest()  # a reset-sized step: the old sample is held until the origin is known
    assert held is before
    run(fw.refresh())
    after = fw.latest()
    assert after is not None and after is not before
    assert math.dist(after.pos_ned_m, before.pos_ned_m) < 0.01
    assert fw.lost is None and "moved 0.40 m; swarm offset re-derived" in lines[-1]


def test_a_step_without_a_new_origin_is_let_through_once_asked():
    fw, fake, _ = framed()
    flying(fw, fake)
    before = fw.latest()
    fake.pos[0] += 2.0  # an estimate jump (the SITL's jump fault): no new origin
    fake.step(0.02)
    assert fw.latest() is before
    run(fw.refresh())
    after = fw.latest()
    assert after is not None and after.pos_ned_m[0] == pytest.approx(before.pos_ned_m[0] + 2.0)


@pytest.mark.parametrize("new_origin", ["far", "invalid", "none"])
def test_a_large_or_invalid_origin_change_in_flight_is_a_position_loss(new_origin):
    fw, fake, lines = framed()
    flying(fw, fake)
    before = fw.latest()
    fake.origin = {"far": origin_of((10.0, -20.0 + ORIGIN_SHIFT_MAX_M + 2.0, 0.5), SWARM),
                   "invalid": GlobalOrigin(math.nan, 8.5, 488.0), "none": None}[new_origin]
    run(fw.refresh())
    fake.step(0.5)
    assert fw.lost is not None and fw.latest() is before  # held: it goes stale → failsafe
    st = fw.status()
    assert not st.local_position_ok and not st.global_origin_ok
    assert lines[-1].startswith("frame: GPS global origin") and lines[-1].endswith(
        ": position treated as lost")
    fake.origin = origin_of((10.0, -20.0, 0.5), SWARM)
    run(fw.refresh())
    assert fw.lost is not None  # latched


def test_an_unanswered_request_keeps_the_last_origin_and_says_so_once():
    fw, fake, lines = framed()
    flying(fw, fake)
    fake.origin_answers = False
    for _ in range(3):
        run(fw.refresh())
    assert fw.lost is None and fw.offset_ned_m is not None and fw.unanswered == 3
    assert sum("not answered" in line for line in lines) == 1


# --- the shell on fakes: per-vehicle origins fly like one shared origin -------------------------
def fly_swarm(geodetic: bool, n: int = 5):
    over = {"curve": {"type": "circle", "radius_m": 2.0}, "limits": {"join_speed_m_s": 2.0}}
    homes = grid_homes(n)
    if not geodetic:
        s = FakeSwarm(parse_config(over), n, homes=homes)
    else:  # every vehicle starts at its own EKF origin, which is its take-off spot
        s = FakeSwarm(geodetic_cfg(**over), n, homes=[(0.0, 0.0, 0.0)] * n,
                      autopilot=lambda i, home: FakeAutopilot(
                          home_ned_m=home, origin=origin_of(homes[i - 1], SWARM)))
        for d in s.drones.values():
            d.app.autopilot = FramedAutopilot(d.autopilot, SWARM, say=d.lines.append,
                                              clock=s.clock)

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        await s.wait(20.0)
        for i, d in s.drones.items():  # where the vehicles really are: on the one circle
            true = [d.autopilot.pos[k] + (homes[i - 1][k] if geodetic else 0.0)
                    for k in range(3)]
            assert math.hypot(true[0], true[1]) == pytest.approx(2.0, abs=0.05), (i, true)
            assert true[2] == pytest.approx(-5.0, abs=0.05)
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0] * n
    form = s.log()
    return summarize(form.select(form.columns["state"] == "formation")), s


def test_per_vehicle_origins_in_geodetic_mode_fly_like_one_shared_origin():
    shared, _ = fly_swarm(False)
    geo, s = fly_swarm(True)
    assert geo.final_spacing_error_pct < 5.0 and shared.final_spacing_error_pct < 5.0
    assert geo.min_separation_m == pytest.approx(shared.min_separation_m, abs=0.05)
    for d in s.drones.values():  # each came down on its own take-off spot (local 0, 0)
        assert math.hypot(d.autopilot.pos[0], d.autopilot.pos[1]) < 0.6
