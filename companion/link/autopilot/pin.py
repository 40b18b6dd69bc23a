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
import socket
import struct
from collections.abc import Callable, Iterator
from urllib.parse import urlsplit

AUTOPILOT_COMPONENT = 1
MAV_AUTOPILOT_INVALID = 8
HEARTBEAT_ID = 0
HEARTBEAT_CRC_EXTRA = 50
HEARTBEAT_LEN = 9  # custom_mode u32, type, autopilot, base_mode, system_status, version
V1_MAGIC, V2_MAGIC = 0xFE, 0xFD
V2_SIGNED = 0x01  # incompat_flags: a 13-byte signature follows the checksum
SIGNATURE_LEN = 13


def x25_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's checksum (CRC-16/MCRF4XX)."""
    for b in data:
        t = (b ^ crc) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return crc


def heartbeats(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(system id, component id, autopilot)`` of each well-formed HEARTBEAT frame (MAVLink 1
    or 2, checksum checked) in a datagram; anything else is skipped. Only the pin reads this,
    until it pins: MAVSDK parses everything else, so the companion needs no MAVLink dialect
    of its own (pymavlink's would be 11 MB of the companion's memory)."""
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == V2_MAGIC and i + 10 <= n:
            length, incompat = data[i + 1], data[i + 2]
            sysid, compid = data[i + 5], data[i + 6]
            msgid = int.from_bytes(data[i + 7:i + 10], "little")
            head, body = i + 1, i + 10
        elif magic == V1_MAGIC and i + 6 <= n:
            length, incompat = data[i + 1], 0
            sysid, compid, msgid = data[i + 3], data[i + 4], data[i + 5]
            head, body = i + 1, i + 6
        else:
            i += 1
            continue
        end = body + length + 2
        if msgid != HEARTBEAT_ID or end > n:  # (another message: MAVSDK's to check)
            i += 1
            continue
        crc = x25_crc(bytes([HEARTBEAT_CRC_EXTRA]), x25_crc(data[head:body + length]))
        if crc == int.from_bytes(data[body + length:end], "little"):
            payload = data[body:body + length].ljust(HEARTBEAT_LEN, b"\0")  # v2 trims zeros
            yield sysid, compid, struct.unpack_from("<IBBBBB", payload)[2]
            i = end + (SIGNATURE_LEN if incompat & V2_SIGNED else 0)
        else:
            i += 1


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
        for sysid, compid, autopilot in heartbeats(data):
            if (compid == AUTOPILOT_COMPONENT and autopilot != MAV_AUTOPILOT_INVALID
                    and self.system_id in (None, sysid)):
                self.pinned, self.pinned_sysid = addr, sysid
                self.say(f"mavlink: autopilot system {sysid} at {addr[0]}:{addr[1]}")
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
