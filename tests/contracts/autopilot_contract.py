"""The contract of the autopilot seam (:mod:`companion.link.autopilot.protocol`), written once.

Each ``check_*`` is a coroutine stating one thing every
:class:`~companion.link.autopilot.protocol.Autopilot` does, whatever is at the other end, and
takes an :class:`AutopilotRig`: one fresh vehicle on the ground behind a not yet connected
autopilot, and the rig's time. The unit tests run every check against
:class:`companion.testing.fake_autopilot.FakeAutopilot` stepped on simulated time
(``tests/unit/test_autopilot_contract_fake.py``), the integration tests against
:class:`companion.link.autopilot.mavsdk_autopilot.MavsdkAutopilot` on the bundled SITL over
loopback UDP, in real time (``tests/integration/test_autopilot_contract_mavsdk.py``), as trio
runs one ``check_two_way_stream`` against its memory and SSL streams. What only one of them
does (the fake's injected failures, MAVSDK's stuck commands, forwarding) stays in that one's own
tests.

The checks ask only what PX4 does too: the flight modes by MAVSDK's names, take-off to the
altitude asked for, OFFBOARD refused before a setpoint, land and return ending disarmed on the
ground, the parameters at PX4's defaults (:data:`~companion.testing.fake_autopilot.PX4_DEFAULTS`,
which the bundled SITL has as well).
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable, Iterator
from contextlib import AbstractAsyncContextManager
from typing import Protocol

import pytest

from companion.link.autopilot.protocol import (
    Autopilot,
    AutopilotRefused,
    Geofence,
    GlobalOrigin,
    SetpointKind,
    Vec3,
)
from companion.testing.fake_autopilot import PX4_DEFAULTS

#: How often the checks look at the autopilot while waiting (rig seconds).
TICK_S = 0.05
#: The altitude the checks take off to (m above home; not the default 2.5 m).
TAKEOFF_ALT_M = 3.0
ZERO: Vec3 = (0.0, 0.0, 0.0)


class AutopilotRig(Protocol):
    """One vehicle on the ground, at home, disarmed; its autopilot not connected yet."""

    autopilot: Autopilot
    #: The MAVLink system id the autopilot will report for it.
    system_id: int
    #: Its EKF origin (what :meth:`Autopilot.global_origin` should answer).
    origin: GlobalOrigin

    def now_s(self) -> float:
        """The clock ``PositionSample.arrival_s`` is on."""
        ...

    async def pause(self, seconds: float) -> None:
        """Let ``seconds`` of the rig's time pass (the vehicle flies on meanwhile)."""
        ...


#: A rig for one check: entered, a fresh vehicle; left, autopilot closed and vehicle gone.
RigFactory = Callable[[], AbstractAsyncContextManager[AutopilotRig]]
Check = Callable[[AutopilotRig], Awaitable[None]]


async def wait_for(rig: AutopilotRig, pred: Callable[[], bool], timeout_s: float,
                   every_tick: Callable[[], None] | None = None) -> None:
    """Pause until ``pred()`` holds (calling ``every_tick`` each tick, e.g. a setpoint
    stream); fails the check after ``timeout_s`` of the rig's time."""
    end = rig.now_s() + timeout_s
    while not pred():
        if rig.now_s() > end:
            pytest.fail(f"not within {timeout_s:g} s: {rig.autopilot.status()}, "
                        f"{rig.autopilot.latest()}")
        if every_tick is not None:
            every_tick()
        await rig.pause(TICK_S)


def stream(ap: Autopilot, kind: SetpointKind, pos_ned_m: Vec3 = ZERO, vel_ned_m_s: Vec3 = ZERO,
           acc_ned_m_s2: Vec3 = ZERO) -> Callable[[], None]:
    """A setpoint stream's one tick (pass it as ``every_tick``)."""
    return lambda: ap.send_setpoint(kind, pos_ned_m, vel_ned_m_s, acc_ned_m_s2)


def position(ap: Autopilot) -> Vec3:
    sample = ap.latest()
    assert sample is not None
    return sample.pos_ned_m


async def connected(rig: AutopilotRig) -> Vec3:
    """Connect and wait for the first position; where the vehicle is (its home)."""
    ap = rig.autopilot
    await ap.connect(15.0)
    await wait_for(rig, lambda: ap.latest() is not None and ap.status().connected, 5.0)
    return position(ap)


async def airborne(rig: AutopilotRig) -> Vec3:
    """Connected, armed, taken off and holding at :data:`TAKEOFF_ALT_M`; its home."""
    ap = rig.autopilot
    home = await connected(rig)
    await wait_for(rig, lambda: ap.status().armable, 10.0)
    await ap.arm()
    await wait_for(rig, lambda: ap.status().armed, 3.0)
    await ap.takeoff(TAKEOFF_ALT_M)
    await wait_for(rig, lambda: ap.status().flight_mode == "HOLD" and ap.status().in_air
                   and abs(position(ap)[2] - (home[2] - TAKEOFF_ALT_M)) < 0.2, 15.0)
    return home


async def offboard(rig: AutopilotRig, tick: Callable[[], None]) -> None:
    """Stream ``tick`` a while, then switch to OFFBOARD (as the companion does)."""
    ap = rig.autopilot
    for _ in range(10):
        tick()
        await rig.pause(TICK_S)
    await ap.start_offboard()
    await wait_for(rig, lambda: ap.status().flight_mode == "OFFBOARD", 3.0, tick)


async def check_connect_finds_the_vehicle_on_the_ground(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    assert ap.latest() is None  # nothing before connect
    home = await connected(rig)
    await wait_for(rig, lambda: ap.status().local_position_ok, 5.0)  # health follows
    s = ap.status()
    assert s.connected and not s.armed and not s.in_air
    assert abs(home[2]) < 0.1  # on the ground
    sample = ap.latest()
    assert sample is not None and math.dist(sample.vel_ned_m_s, ZERO) < 0.05
    info = ap.link_info()
    assert isinstance(info.url, str) and info.system_id == rig.system_id


async def check_samples_keep_arriving_each_announced_by_on_sample(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    calls: list[float] = []
    ap.on_sample = lambda: calls.append(rig.now_s())
    await connected(rig)
    await ap.set_position_rate(50.0)
    first = ap.latest()
    before = len(calls)
    await rig.pause(1.0)
    last = ap.latest()
    assert first is not None and last is not None
    assert len(calls) - before >= 10, len(calls) - before
    assert first.arrival_s < last.arrival_s <= rig.now_s()
    assert rig.now_s() - last.arrival_s < 0.5  # the latest sample, not a queued one


async def check_takeoff_before_arming_is_refused(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    with pytest.raises(AutopilotRefused):
        await ap.takeoff(TAKEOFF_ALT_M)
    await rig.pause(0.5)
    assert not ap.status().armed and not ap.status().in_air


async def check_takeoff_climbs_to_the_altitude_asked_for_and_holds(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    home = await airborne(rig)
    await rig.pause(1.0)
    p = position(ap)
    assert abs(p[2] - (home[2] - TAKEOFF_ALT_M)) < 0.2
    assert math.dist(p[:2], home[:2]) < 0.2
    s = ap.status()
    assert s.armed and s.in_air and s.flight_mode == "HOLD"


async def check_offboard_is_refused_before_a_setpoint(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await airborne(rig)
    with pytest.raises(AutopilotRefused):
        await ap.start_offboard()
    await rig.pause(0.5)
    assert ap.status().flight_mode == "HOLD"


async def check_velocity_setpoints_fly_and_hold_stops(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    home = await airborne(rig)
    north = stream(ap, "velocity", vel_ned_m_s=(1.0, 0.0, 0.0))
    await offboard(rig, north)
    await wait_for(rig, lambda: position(ap)[0] > home[0] + 1.0, 5.0, north)
    sample = ap.latest()
    assert sample is not None and abs(sample.vel_ned_m_s[0] - 1.0) < 0.15
    assert abs(sample.vel_ned_m_s[1]) < 0.15
    await ap.hold()
    await wait_for(rig, lambda: ap.status().flight_mode == "HOLD", 3.0)
    await wait_for(rig, lambda: math.dist(ap.latest().vel_ned_m_s, ZERO) < 0.1,  # type: ignore[union-attr]
                   5.0)
    assert ap.status().in_air


async def check_position_setpoints_reach_the_point(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    home = await airborne(rig)
    target = (home[0] + 2.0, home[1] + 1.0, home[2] - 3.5)
    go = stream(ap, "pva", pos_ned_m=target)
    await offboard(rig, go)
    await wait_for(rig, lambda: math.dist(position(ap), target) < 0.25, 15.0, go)


async def check_a_non_finite_setpoint_is_refused(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)):
        with pytest.raises(ValueError):
            ap.send_setpoint("velocity", ZERO, bad, ZERO)
    with pytest.raises(ValueError):
        ap.send_setpoint("pva", (0.0, 0.0, -math.inf), ZERO, ZERO)


async def check_land_descends_and_disarms_on_the_ground(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    home = await airborne(rig)
    await ap.land()
    await wait_for(rig, lambda: ap.status().flight_mode == "LAND", 3.0)
    await wait_for(rig, lambda: not ap.status().armed and not ap.status().in_air, 20.0)
    assert abs(position(ap)[2] - home[2]) < 0.1


async def check_return_to_launch_lands_at_home_and_disarms(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    home = await airborne(rig)
    away = (home[0] + 3.0, home[1] + 2.0, home[2] - TAKEOFF_ALT_M)
    go = stream(ap, "pva", pos_ned_m=away)
    await offboard(rig, go)
    await wait_for(rig, lambda: math.dist(position(ap), away) < 0.3, 10.0, go)
    await ap.return_to_launch()
    await wait_for(rig, lambda: not ap.status().armed and not ap.status().in_air, 40.0)
    p = position(ap)
    assert math.dist(p[:2], home[:2]) < 0.3 and abs(p[2] - home[2]) < 0.1


async def check_params_answer_px4s_defaults_and_leave_out_the_unknown(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    got = await ap.params([*PX4_DEFAULTS, "NO_SUCH_PARAM"])
    assert got == PX4_DEFAULTS
    assert all(isinstance(v, float) for v in got.values())


async def check_a_geofence_upload_sets_the_ceiling_and_a_clear_is_taken(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    await ap.upload_geofence(Geofence(centre=rig.origin, radius_m=60.0, max_above_home_m=25.0))
    assert await ap.params(["GF_MAX_VER_DIST"]) == {"GF_MAX_VER_DIST": 25.0}
    await ap.upload_geofence(Geofence(centre=None, radius_m=0.0, max_above_home_m=None))
    assert await ap.params(["GF_MAX_VER_DIST"]) == {"GF_MAX_VER_DIST": 25.0}  # untouched


async def check_the_global_origin_is_the_vehicles(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    origin = await ap.global_origin()
    assert origin is not None and origin.valid()
    assert origin.lat_deg == pytest.approx(rig.origin.lat_deg, abs=1e-6)
    assert origin.lon_deg == pytest.approx(rig.origin.lon_deg, abs=1e-6)
    assert origin.alt_m == pytest.approx(rig.origin.alt_m, abs=0.01)


async def check_an_armable_vehicle_reports_no_reasons(rig: AutopilotRig) -> None:
    ap = rig.autopilot
    await connected(rig)
    await wait_for(rig, lambda: ap.status().armable, 10.0)
    assert await ap.health_reasons() == []
    s = ap.status()
    assert 0.0 <= s.battery_pct <= 100.0 and s.gps_fix >= 3
    # the reported accuracy (GPS_RAW_INT h_acc/v_acc): the SITL without sensing, like the
    # fake, reports its truth at 1 mm
    await wait_for(rig, lambda: math.isfinite(ap.status().epv_m), 5.0)
    s = ap.status()
    assert s.eph_m == pytest.approx(0.001) and s.epv_m == pytest.approx(0.001)


#: Every check of the contract, in the order they are run.
CHECKS: list[Check] = [
    check_connect_finds_the_vehicle_on_the_ground,
    check_samples_keep_arriving_each_announced_by_on_sample,
    check_takeoff_before_arming_is_refused,
    check_takeoff_climbs_to_the_altitude_asked_for_and_holds,
    check_offboard_is_refused_before_a_setpoint,
    check_velocity_setpoints_fly_and_hold_stops,
    check_position_setpoints_reach_the_point,
    check_a_non_finite_setpoint_is_refused,
    check_land_descends_and_disarms_on_the_ground,
    check_return_to_launch_lands_at_home_and_disarms,
    check_params_answer_px4s_defaults_and_leave_out_the_unknown,
    check_a_geofence_upload_sets_the_ceiling_and_a_clear_is_taken,
    check_the_global_origin_is_the_vehicles,
    check_an_armable_vehicle_reports_no_reasons,
]


async def run(check: Check, rigs: RigFactory) -> None:
    """Run one check on a fresh rig."""
    async with rigs() as rig:
        await check(rig)


def ids(checks: list[Check]) -> Iterator[str]:
    """Test ids: the checks' names without ``check_``."""
    return (c.__name__.removeprefix("check_") for c in checks)
