"""``mavlink.forward_url``: the autopilot's MAVLink forwarded through the companion to a ground
station (QGroundControl, MAVProxy) and back, on the pinned ``raw://`` link of ``udpin://``."""

from __future__ import annotations

import asyncio

from companion.link.autopilot.mavsdk_autopilot import MavsdkAutopilot
from tests.sitl_fixtures import RawPeer, mavlink
from tests.workers import free_udp_base, sitl_process


def from_autopilot(kind: str):
    return lambda m: (m.get_type() == kind and m.get_srcSystem() == 1
                      and m.get_srcComponent() == 1)


def test_a_ground_station_sees_the_vehicle_and_reaches_it_through_the_companion():
    port = free_udp_base(1)
    ground = RawPeer(port)  # a ground station listening on its UDP port, as QGroundControl
    said: list[str] = []
    with sitl_process(count=1, gcs_port=0) as sitl:  # no direct ground link: only the companion's

        async def main() -> None:
            ap = MavsdkAutopilot(sitl.url(1), forward_url=f"udpout://127.0.0.1:{port}",
                                 say=said.append)
            try:
                await ap.connect(10.0)
                hb = await ground.wait_for(from_autopilot("HEARTBEAT"), 5.0)
                assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
                await ground.wait_for(from_autopilot("LOCAL_POSITION_NED"), 5.0)
                # and back: a parameter read from the ground is answered by the autopilot
                ground.send(1, mavlink.MAVLink_param_request_read_message(
                    1, 1, b"MAV_SYS_ID", -1))
                value = await ground.wait_for(from_autopilot("PARAM_VALUE"), 5.0)
                assert value.param_id == "MAV_SYS_ID"
                assert ap.status().connected and ap.latest() is not None
                assert ap.pin is not None and ap.pin.foreign == 0
            finally:
                await ap.close()

        try:
            asyncio.run(main())
        finally:
            ground.close()
        assert sitl.stop() == 0
    assert f"mavlink: forwarding the autopilot to udpout://127.0.0.1:{port} (both ways)" in said
