"""Pinning the autopilot on a UDP link: one sender is the autopilot, everyone else is dropped.

With ``udpin://HOST:PORT`` MAVSDK would take MAVLink from any sender on that port, so a second
sender (another vehicle's stream, a stranger) can inject telemetry and make the companion fail
safe in the air. Instead the companion owns the UDP socket: the first sender whose HEARTBEAT
comes from an autopilot (component 1, and ``mavlink.system_id`` if set) is **pinned** by its
address and system id; from then on only its datagrams are passed to MAVSDK (a ``raw://``
connection), MAVSDK's own bytes go only to it, and datagrams from anyone else are dropped,
counted (:attr:`PinnedUdp.foreign`) and reported once. Serial and other URLs are point to point
and go to MAVSDK as they are.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections.abc import Callable
from urllib.parse import urlsplit

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

AUTOPILOT_COMPONENT = 1


def udpin_address(url: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``udpin://HOST:PORT`` URL, else ``None``."""
    parts = urlsplit(url)
    if parts.scheme != "udpin" or parts.port is None:
        return None
    return parts.hostname or "0.0.0.0", parts.port


class PinnedUdp(asyncio.DatagramProtocol):
    """The UDP side of a ``raw://`` MAVSDK connection, pinned to one autopilot."""

    def __init__(self, sock: socket.socket, deliver: Callable[[bytes], None],
                 system_id: int | None, say: Callable[[str], None]) -> None:
        self.sock, self.deliver, self.system_id, self.say = sock, deliver, system_id, say
        self.pinned: tuple[str, int] | None = None
        self.pinned_sysid: int | None = None
        self.foreign = 0
        self.foreign_from: set[tuple[str, int]] = set()
        self._transport: asyncio.DatagramTransport | None = None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.pinned is None:
            self._try_pin(data, addr)
            if self.pinned is None:
                return  # nobody's heartbeat yet: nothing to pass on
        if addr == self.pinned:
            self.deliver(data)
            return
        self.foreign += 1
        self.foreign_from.add(addr)
        if self.foreign == 1:
            self.say(f"mavlink: ignoring a second sender {addr[0]}:{addr[1]} (pinned to the "
                     f"autopilot at {self.pinned[0]}:{self.pinned[1]}, system "
                     f"{self.pinned_sysid}); further ones counted")

    def _try_pin(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for m in msgs:
            hdr = m.get_header()
            if (m.get_type() == "HEARTBEAT" and hdr.srcComponent == AUTOPILOT_COMPONENT
                    and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                    and self.system_id in (None, hdr.srcSystem)):
                self.pinned, self.pinned_sysid = addr, hdr.srcSystem
                self.say(f"mavlink: autopilot system {hdr.srcSystem} at {addr[0]}:{addr[1]}")
                return

    def send(self, data: bytes) -> None:
        """MAVSDK's outgoing bytes (any thread): only to the pinned autopilot."""
        addr = self.pinned
        if addr is not None:
            with contextlib.suppress(OSError):  # closed, or a full buffer: MAVLink is lossy
                self.sock.sendto(data, addr)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


def bound_socket(address: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket on ``address`` (``OSError`` if the port is taken)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(address)
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock
