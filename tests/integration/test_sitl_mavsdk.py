"""End to end over UDP on loopback: `python -m sitl` subprocess ↔ the real mavsdk package."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import (
    AccelerationNed,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.telemetry import FlightMode

from swarm_sitl.process import SitlProcess
from tests.sitl_fixtures import RawPeer, first, mavsdk_system
from tests.workers import sitl_process

pytestmark = pytest.mark.slow


def exit_summary(sitl: SitlProcess) -> dict:
    lines = [ln for ln in sitl.output if ln.startswith("sitl: exit ")]
    assert lines, "".join(sitl.output)
    return json.loads(lines[-1][len("sitl: exit "):])


async def take_off(system) -> tuple[TelemetryAsync, ActionAsync, OffboardAsync]:
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    await tel.set_rate_position_velocity_ned(50.0)
    await first(tel.subscribe_health(), lambda h: h.is_armable, 10)
    await act.arm()
    await act.takeoff()
    await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
    p = await first(tel.subscribe_position_velocity_ned(), lambda p: True, 2)
    assert p.position.down_m == pytest.approx(-2.5, abs=0.15)
    assert await first(tel.subscribe_in_air(), lambda x: True, 2)
    return tel, act, off


async def reach(tel, n: float, e: float, d: float, tol: float, timeout_s: float):
    return await first(
        tel.subscribe_position_velocity_ned(),
        lambda p: math.dist((p.position.north_m, p.position.east_m, p.position.down_m),
                            (n, e, d)) < tol,
        timeout_s,
    )


async def fly(url: str, sysid: int) -> None:
    async with mavsdk_system(url) as (_, _, system):
        assert await system.get_system_id() == sysid
        tel, act, off = await take_off(system)
        p0 = (await first(tel.subscribe_position_velocity_ned(), lambda p: True, 2)).position
        n0, e0 = p0.north_m, p0.east_m
        if sysid == 1:  # velocity, then acceleration (p̈ = a)
            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
            await off.start()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3)
            p = await first(tel.subscribe_position_velocity_ned(),
                            lambda p: p.position.north_m > n0 + 1.0, 5)
            assert p.velocity.north_m_s == pytest.approx(1.0, abs=0.1)
            await off.set_acceleration_ned(AccelerationNed(0.0, 1.0, 0.0))
            p = await first(tel.subscribe_position_velocity_ned(),
                            lambda p: p.velocity.east_m_s > 0.8, 3)
            assert p.position.down_m == pytest.approx(-2.5, abs=0.2)  # no gravity term
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await first(tel.subscribe_position_velocity_ned(),
                        lambda p: abs(p.velocity.east_m_s) + abs(p.velocity.north_m_s) < 0.1, 5)
        elif sysid == 2:  # position, then position + velocity
            await off.set_position_ned(PositionNedYaw(n0 + 2.0, e0, -3.0, 0.0))
            await off.start()
            await reach(tel, n0 + 2.0, e0, -3.0, 0.15, 8)
            await off.set_position_velocity_ned(PositionNedYaw(n0 + 2.0, e0 + 1.0, -3.0, 0.0),
                                                VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await reach(tel, n0 + 2.0, e0 + 1.0, -3.0, 0.15, 8)
        else:  # position + velocity + acceleration
            await off.set_position_velocity_acceleration_ned(
                PositionNedYaw(n0 + 1.5, e0, -3.0, 90.0), VelocityNedYaw(0.0, 0.0, 0.0, 90.0),
                AccelerationNed(0.0, 0.0, 0.0))
            await off.start()
            await reach(tel, n0 + 1.5, e0, -3.0, 0.15, 8)
            att = await first(tel.subscribe_attitude_euler(),
                              lambda a: abs(a.yaw_deg - 90.0) < 5.0, 5)
            assert abs(att.roll_deg) < 5 and abs(att.pitch_deg) < 5
        assert await off.is_active()
        await act.land()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 3)
        await first(tel.subscribe_armed(), lambda a: not a, 15)  # auto-disarm at touchdown
        p = await first(tel.subscribe_position_velocity_ned(), lambda p: True, 2)
        assert p.position.down_m == pytest.approx(0.0, abs=0.05)


def test_three_vehicles_fly_every_setpoint_kind_and_land() -> None:
    with sitl_process(count=3, gcs_port=0) as sitl:
        async def main() -> None:
            await asyncio.gather(*(fly(sitl.url(i), i) for i in (1, 2, 3)))

        asyncio.run(main())
        assert sitl.stop() == 0
    s = exit_summary(sitl)
    assert s["counters"]["malformed"] == 0 and s["counters"]["bad_setpoint"] == 0
    assert s["min_separation_flying_m"] > 1.0


def test_offboard_refused_without_stream_and_loss_failsafe() -> None:
    with sitl_process(count=1, gcs_port=None) as sitl:
        peer = RawPeer(sitl.gcs_port)  # watches the vehicle on the ground-station link

        async def main() -> None:
            async with mavsdk_system(sitl.url(1)) as (m, handle, system):
                _tel, _act, off = await take_off(system)
                with pytest.raises(OffboardError):
                    await off.start()  # MAVSDK's own check: no setpoint yet
                await peer.wait_for(lambda msg: msg.get_type() == "HEARTBEAT", 3)
                peer.command(1, 176, 1 + 128, 6, 0)  # the vehicle's check: no stream
                ack = await peer.wait_for(lambda msg: msg.get_type() == "COMMAND_ACK", 2)
                assert ack.command == 176 and ack.result == 1  # TEMPORARILY_REJECTED
                await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                await off.start()
                await peer.wait_for(lambda msg: msg.get_type() == "HEARTBEAT"
                                    and msg.custom_mode == 6 << 16, 3)
                await m.remove_connection(handle)  # the setpoint stream stops here
                t_cut = time.monotonic()
                await peer.wait_for(lambda msg: msg.get_type() == "HEARTBEAT"
                                    and msg.custom_mode == (4 << 16) | (3 << 24), 4)
                dt = time.monotonic() - t_cut
                assert 0.8 < dt < 2.0  # COM_OF_LOSS_T = 1 s
                texts = [msg.text for _, msg in peer.log if msg.get_type() == "STATUSTEXT"]
                assert any("offboard refused" in t for t in texts)
                assert any("Failsafe: offboard lost" in t for t in texts)

        try:
            asyncio.run(main())
        finally:
            peer.close()
        assert sitl.stop() == 0
    assert exit_summary(sitl)["counters"]["failsafes"] == 1


def test_setpoints_and_commands_for_another_system_are_ignored() -> None:
    # MAVSDK on the shared ground-station port sends everything to every vehicle it heard.
    with sitl_process(count=2, gcs_port=None) as sitl:
        async def main() -> None:
            async with mavsdk_system(sitl.gcs_url()) as (m, _, _):
                async def both_seen() -> None:
                    while len(await m.get_systems()) < 2:
                        await asyncio.sleep(0.1)

                await asyncio.wait_for(both_seen(), 10)
                systems = {await s.get_system_id(): s for s in await m.get_systems()}
                tel2, _, off2 = await take_off(systems[2])
                await off2.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
                await off2.start()
                await first(tel2.subscribe_position_velocity_ned(),
                            lambda p: p.velocity.north_m_s > 0.4, 5)
                tel1 = TelemetryAsync(systems[1])
                assert not await first(tel1.subscribe_armed(), lambda a: True, 3)
                p1 = await first(tel1.subscribe_position_velocity_ned(), lambda p: True, 3)
                assert p1.position.down_m == 0.0 and p1.velocity.north_m_s == 0.0
                assert await first(tel1.subscribe_flight_mode(), lambda f: True, 3) \
                    == FlightMode.HOLD

        asyncio.run(main())
        assert sitl.stop() == 0
    assert exit_summary(sitl)["counters"]["foreign_target"] > 20


def test_scheduled_faults_happen_when_scheduled() -> None:
    args = ["--fault", "vehicle=1 at=4 link=cut for=2",
            "--fault", "vehicle=2 at=4 telemetry=stop for=2"]
    with sitl_process(count=2, gcs_port=0, args=args) as sitl:
        t0 = sitl.ready_monotonic
        peer2 = RawPeer(sitl.base_port + 1)
        stamps: list[float] = []

        async def main() -> None:
            async with mavsdk_system(sitl.url(1)) as (_, _, system):
                tel = TelemetryAsync(system)
                await tel.set_rate_position_velocity_ned(50.0)

                async def record() -> None:
                    async for _ in tel.subscribe_position_velocity_ned():
                        stamps.append(time.monotonic() - t0)
                        if stamps[-1] > 7.0:
                            return

                async def watch2() -> None:
                    while time.monotonic() - t0 < 7.0:
                        peer2.poll()
                        await asyncio.sleep(0.02)

                await asyncio.wait_for(asyncio.gather(record(), watch2()), 15)

        try:
            asyncio.run(main())
        finally:
            peer2.close()
        assert sitl.stop() == 0
    gaps = [(a, b) for a, b in itertools.pairwise(stamps) if b - a > 0.5]
    assert len(gaps) == 1, gaps
    start, end = gaps[0]
    assert 3.9 < start < 4.2 and 5.9 < end < 6.3
    lpn = [t - t0 for t, m in peer2.log if m.get_type() == "LOCAL_POSITION_NED"]
    hb = [t - t0 for t, m in peer2.log if m.get_type() == "HEARTBEAT"]
    assert any(t < 4.0 for t in lpn) and any(t > 6.0 for t in lpn)
    assert not any(4.1 < t < 5.95 for t in lpn)
    assert any(4.1 < t < 5.95 for t in hb)  # the heartbeat continues during telemetry=stop


def test_return_to_launch_flies_home_lands_and_disarms() -> None:
    with sitl_process(count=1, gcs_port=0) as sitl:
        async def main() -> None:
            async with mavsdk_system(sitl.url(1)) as (_, _, system):
                tel, act, off = await take_off(system)
                p0 = (await first(tel.subscribe_position_velocity_ned(), lambda p: True,
                                  2)).position
                await off.set_position_ned(PositionNedYaw(p0.north_m + 3.0, p0.east_m + 2.0,
                                                          -3.0, 0.0))
                await off.start()
                await reach(tel, p0.north_m + 3.0, p0.east_m + 2.0, -3.0, 0.2, 10)
                await act.return_to_launch()
                await first(tel.subscribe_flight_mode(),
                            lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3)
                await first(tel.subscribe_armed(), lambda a: not a, 40)
                p = await first(tel.subscribe_position_velocity_ned(), lambda p: True, 2)
                assert math.hypot(p.position.north_m - p0.north_m,
                                  p.position.east_m - p0.east_m) < 0.3
                assert p.position.down_m == pytest.approx(0.0, abs=0.05)

        asyncio.run(main())
        assert sitl.stop() == 0
