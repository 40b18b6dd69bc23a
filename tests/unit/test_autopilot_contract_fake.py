"""The autopilot contract (``tests/contracts/autopilot_contract.py``) run against
:class:`~companion.testing.fake_autopilot.FakeAutopilot`, stepped on simulated time."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest

from companion.link.autopilot.protocol import GlobalOrigin
from companion.testing.fake_autopilot import FakeAutopilot
from tests.contracts import autopilot_contract as contract

#: The fake's physics step (s): the control rate.
STEP_S = 0.02
ORIGIN = GlobalOrigin(47.397742, 8.545594, 488.0)


class FakeRig:
    """:class:`~tests.contracts.autopilot_contract.AutopilotRig` on a :class:`FakeAutopilot`."""

    system_id = 1
    origin = ORIGIN

    def __init__(self) -> None:
        self.autopilot = FakeAutopilot(home_ned_m=(0.0, 0.0, 0.0), origin=ORIGIN, now_s=500.0)

    def now_s(self) -> float:
        return self.autopilot.now_s

    async def pause(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / STEP_S))):
            self.autopilot.step(STEP_S)
            await asyncio.sleep(0)


@asynccontextmanager
async def fake_rig() -> AsyncIterator[FakeRig]:
    rig = FakeRig()
    try:
        yield rig
    finally:
        await rig.autopilot.close()


@pytest.mark.parametrize("check", contract.CHECKS, ids=list(contract.ids(contract.CHECKS)))
def test_the_fake_autopilot_meets_the_contract(check: contract.Check) -> None:
    asyncio.run(contract.run(check, fake_rig))
