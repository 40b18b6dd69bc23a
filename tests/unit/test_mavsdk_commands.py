"""A MAVSDK command that never answers is given up on, as a refusal the callers handle, so the
action worker (and every action queued behind it) is never stuck on it."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import pytest
from mavsdk.exceptions import MavsdkError

from companion.link.autopilot import mavsdk_autopilot
from companion.link.autopilot.mavsdk_autopilot import MavsdkAutopilot
from companion.link.autopilot.protocol import AutopilotRefused


async def _never() -> None:
    await asyncio.Event().wait()


async def _refused() -> None:
    raise MavsdkError("COMMAND_DENIED")


async def _answered() -> None:
    await asyncio.sleep(0.01)


def test_a_command_mavsdk_never_answers_is_given_up_on_as_refused(monkeypatch):
    monkeypatch.setattr(mavsdk_autopilot, "COMMAND_TIMEOUT_S", 0.2)
    ap = MavsdkAutopilot("udpin://127.0.0.1:14540")
    ap._action = SimpleNamespace(land=_never, hold=_refused, return_to_launch=_answered)
    t0 = time.monotonic()
    with pytest.raises(AutopilotRefused, match=r"^land: no answer from MAVSDK in 0.2 s$"):
        asyncio.run(ap.land())
    assert 0.2 <= time.monotonic() - t0 < 2.0
    with pytest.raises(AutopilotRefused, match="hold refused by the autopilot: COMMAND_DENIED"):
        asyncio.run(ap.hold())
    asyncio.run(ap.return_to_launch())  # an answer in time is no error


def test_the_default_leaves_mavsdk_its_own_retries():
    # MAVSDK gives a command a few tries of 0.5 s: the bound must not cut those short
    assert mavsdk_autopilot.COMMAND_TIMEOUT_S >= 5.0
