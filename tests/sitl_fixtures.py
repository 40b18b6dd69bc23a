"""Helpers for the SITL integration tests: a raw MAVLink peer and MAVSDK conveniences.

(The SITL process wrapper and free-port finder live in ``sitl.testing``, so that the
companion's tests can use them too.)
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
from collections.abc import AsyncIterator, Callable
from contextlib import aclosing, asynccontextmanager
from typing import Any, TypeVar

os.environ.setdefault("MAVLINK20", "1")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from pymavlink.dialects.v20 import common as mavlink

T = TypeVar("T")


class RawPeer:
    """A plain UDP MAVLink peer listening on 127.0.0.1:port (like ``udpin://``).

    Learns each vehicle's address from what it receives; records (monotonic time, message).
    """

    def __init__(self, port: int, sysid: int = 245) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.addr: dict[int, tuple[str, int]] = {}
        self.log: list[tuple[float, Any]] = []

    def close(self) -> None:
        self.sock.close()

    def poll(self) -> list[Any]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return out
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                self.addr[m.get_srcSystem()] = addr
                self.log.append((now, m))
                out.append(m)

    async def wait_for(self, pred: Callable[[Any], bool], timeout_s: float) -> Any:
        """Poll until a received message satisfies ``pred``; TimeoutError otherwise."""
        async def poll_until() -> Any:
            while True:
                for m in self.poll():
                    if pred(m):
                        return m
                await asyncio.sleep(0.01)

        return await asyncio.wait_for(poll_until(), timeout_s)  # not asyncio.timeout (3.11+)

    def send(self, sysid: int, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr[sysid])

    def command(self, sysid: int, command: int, *params: float) -> None:
        ps = [*params] + [float("nan")] * (7 - len(params))
        self.send(sysid, mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *ps))


@asynccontextmanager
async def mavsdk_system(url: str, timeout_s: float = 15.0) -> AsyncIterator[tuple[Mavsdk, Any,
                                                                                   Any]]:
    """Connect MAVSDK (as a ground station) to ``url``; yields (mavsdk, handle, system)."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        handle = await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=timeout_s)
        assert system is not None, f"no autopilot on {url}"
        yield m, handle, system


async def first(agen: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """First item of a MAVSDK subscription satisfying ``pred``, within ``timeout_s``."""
    async def scan() -> T:
        async with aclosing(agen) as it:  # type: ignore[type-var]
            async for x in it:
                if pred(x):
                    return x
        raise AssertionError("subscription ended")

    return await asyncio.wait_for(scan(), timeout_s)  # not asyncio.timeout (3.11+)
