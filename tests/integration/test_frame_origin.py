"""The swarm frame over real MAVSDK: the SITL's GPS_GLOBAL_ORIGIN, asked for as MAVSDK asks.

In-process fleet (``--local-origin spawn``: every vehicle at its own origin) and the
companion's own :class:`MavsdkAutopilot`, wrapped in :class:`FramedAutopilot`.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from companion.link.autopilot.framed import FramedAutopilot, origin_offset_ned_m
from companion.link.autopilot.mavsdk_autopilot import MavsdkAutopilot
from companion.link.autopilot.protocol import GlobalOrigin
from swarm_sitl import mav_commands as commands
from swarm_sitl.fleet import Fleet
from swarm_sitl.fleet_config import DEFAULT_HOME, FleetConfig
from tests.workers import free_udp_base


@pytest.mark.timeout(60)
def test_mavsdk_asks_with_request_message_49_and_positions_land_in_the_swarm_frame(
        monkeypatch) -> None:
    asked: list[float] = []
    request = commands.COMMANDS[512]

    def spy(v, ps, link):
        asked.append(ps[0])
        return request(v, ps, link)

    monkeypatch.setitem(commands.COMMANDS, 512, spy)
    base = free_udp_base(2)
    swarm = GlobalOrigin(*DEFAULT_HOME)

    async def main() -> None:
        async with Fleet(FleetConfig(count=2, base_port=base, gcs_port=0,
                                     local_origin="spawn")) as fleet:
            v = fleet.vehicle(2)
            ap = FramedAutopilot(MavsdkAutopilot(f"udpin://127.0.0.1:{base + 1}"), swarm)
            try:
                await ap.connect(10.0)
                origin = await ap.global_origin()
                assert origin is not None and 49.0 in asked
                assert math.dist(origin_offset_ned_m(origin, swarm), v.spawn) < 0.01
                for _ in range(100):
                    if ap.latest() is not None:
                        break
                    await asyncio.sleep(0.05)
                s = ap.latest()
                assert s is not None and ap.status().global_origin_ok
                raw = ap.inner.latest()
                assert raw is not None and math.dist(raw.pos_ned_m, (0.0, 0.0, 0.0)) < 0.01
                assert math.dist(s.pos_ned_m, v.body.pos) < 0.02  # the shared frame's truth
            finally:
                await ap.close()

    asyncio.run(main())
