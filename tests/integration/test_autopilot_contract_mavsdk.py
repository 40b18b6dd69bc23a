"""The autopilot contract (``tests/contracts/autopilot_contract.py``) run against
:class:`~companion.link.autopilot.mavsdk_autopilot.MavsdkAutopilot` on the bundled SITL (one
vehicle of its own per check, on this test worker's ports) over loopback UDP, in real time."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest

from companion.link.autopilot.mavsdk_autopilot import MavsdkAutopilot
from companion.link.autopilot.protocol import GlobalOrigin
from swarm_sitl.fleet_config import DEFAULT_HOME
from swarm_sitl.process import SitlProcess
from tests.contracts import autopilot_contract as contract
from tests.workers import sitl_process

pytestmark = pytest.mark.slow


class SitlRig:
    """:class:`~tests.contracts.autopilot_contract.AutopilotRig` on vehicle 1 of a SITL."""

    system_id = 1
    origin = GlobalOrigin(*DEFAULT_HOME)  # the fleet's shared origin

    def __init__(self, sitl: SitlProcess) -> None:
        self.said: list[str] = []
        self.autopilot = MavsdkAutopilot(sitl.url(1), say=self.said.append)

    def now_s(self) -> float:
        return time.monotonic()  # what MavsdkAutopilot stamps its samples with

    async def pause(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


@asynccontextmanager
async def sitl_rig() -> AsyncIterator[SitlRig]:
    with sitl_process(count=1, gcs_port=0) as sitl:
        rig = SitlRig(sitl)
        try:
            yield rig
        finally:
            await rig.autopilot.close()


@pytest.mark.timeout(90)
@pytest.mark.parametrize("check", contract.CHECKS, ids=list(contract.ids(contract.CHECKS)))
def test_the_mavsdk_autopilot_on_the_sitl_meets_the_contract(check: contract.Check) -> None:
    asyncio.run(contract.run(check, sitl_rig))
