"""The hot MAVLink 2 messages packed and parsed with ``struct``, byte for byte as pymavlink does.

Building a pymavlink message object to encode one LOCAL_POSITION_NED costs about 8 µs, parsing
one SET_POSITION_TARGET_LOCAL_NED through pymavlink's byte-by-byte parser 13 µs; a fleet of 30
sends 1 500 of the first a second (2 000 messages in all) and receives 1 500 of the second.
:class:`Packer` packs a message's payload with pymavlink's own ``struct`` (the message class's
``unpacker``, fields in wire order), trims trailing zeros as MAVLink 2 does, frames it with the
link's sequence number and system/component ids and appends the CRC-16/MCRF4XX with the
message's CRC extra; it keeps the encoder's counters (``seq``, ``total_packets_sent``,
``total_bytes_sent``) as pymavlink's ``send`` does, so fast and pymavlink-built messages share
one sequence on a link.
:func:`parse_setpoint` decodes a datagram that is exactly one unsigned MAVLink 2
SET_POSITION_TARGET_LOCAL_NED with a good CRC into a :class:`SetpointMsg`, which has the
attributes and getters of pymavlink's message that the SITL reads; anything else (another
message, several, signed, a bad CRC, bytes left in the parser) is left to pymavlink.
tests/unit/test_sitl_mavlink_wire.py checks both against pymavlink's own encoder and parser.

The SITL never signs its messages (pymavlink's ``signing.sign_outgoing`` stays off).
"""

from __future__ import annotations

import os
import struct
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

MAGIC_V2 = 0xFD
HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid
CRC_BYTES = struct.Struct("<H")
HEADER_LEN = HEADER.size  # 10
FRAME_OVERHEAD = HEADER_LEN + CRC_BYTES.size  # an unsigned MAVLink 2 frame: 12 bytes + payload


def _crc_slow(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25), as pymavlink's pure-Python fallback computes it."""
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
    return crc


#: CRC-16/MCRF4XX of bytes: pymavlink's own (fastcrc, one of its requirements) when present
crc16 = getattr(mavlink, "mcrf4xx", None) or _crc_slow


class Packer:
    """One message type packed directly: :meth:`pack` takes the fields in wire order
    (``cls.ordered_fieldnames``, arrays flattened) and returns the frame."""

    __slots__ = ("extra", "msgid_hi", "msgid_lo", "struct")

    def __init__(self, cls: Any) -> None:
        self.struct: struct.Struct = cls.unpacker
        self.extra = bytes([cls.crc_extra])
        self.msgid_lo, self.msgid_hi = cls.id & 0xFFFF, cls.id >> 16

    def pack(self, mav: Any, *wire: Any) -> bytes:
        """The frame of one message from ``mav`` (its next sequence number), counted as sent."""
        payload = self.struct.pack(*wire)
        trimmed = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2: no trailing zeros, ≥ 1 byte
        seq = mav.seq
        head = HEADER.pack(MAGIC_V2, len(trimmed), 0, 0, seq, mav.srcSystem, mav.srcComponent,
                           self.msgid_lo, self.msgid_hi)
        body = head + trimmed
        frame = body + CRC_BYTES.pack(crc16(body[1:] + self.extra, 0xFFFF))
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame

    def send(self, mav: Any, *wire: Any) -> None:
        """:meth:`pack` and write to the encoder's file (the link's outbox), as ``*_send``."""
        mav.file.write(self.pack(mav, *wire))


HEARTBEAT = Packer(mavlink.MAVLink_heartbeat_message)
LOCAL_POSITION_NED = Packer(mavlink.MAVLink_local_position_ned_message)
ATTITUDE = Packer(mavlink.MAVLink_attitude_message)
ODOMETRY = Packer(mavlink.MAVLink_odometry_message)
GLOBAL_POSITION_INT = Packer(mavlink.MAVLink_global_position_int_message)
SYS_STATUS = Packer(mavlink.MAVLink_sys_status_message)
EXTENDED_SYS_STATE = Packer(mavlink.MAVLink_extended_sys_state_message)

_SP = mavlink.MAVLink_set_position_target_local_ned_message
_SP_STRUCT: struct.Struct = _SP.unpacker
_SP_EXTRA = bytes([_SP.crc_extra])
_SP_ID = _SP.id.to_bytes(3, "little")
_SP_TYPE: str = _SP.msgname


class SetpointMsg:
    """A decoded SET_POSITION_TARGET_LOCAL_NED: the fields and getters of pymavlink's message
    that ``sitl.mavlink_io`` reads."""

    __slots__ = ("afx", "afy", "afz", "coordinate_frame", "src_component", "src_system",
                 "target_component", "target_system", "time_boot_ms", "type_mask", "vx", "vy",
                 "vz", "x", "y", "yaw", "yaw_rate", "z")

    def __init__(self, fields: tuple[Any, ...], src_system: int, src_component: int) -> None:
        (self.time_boot_ms, self.x, self.y, self.z, self.vx, self.vy, self.vz, self.afx,
         self.afy, self.afz, self.yaw, self.yaw_rate, self.type_mask, self.target_system,
         self.target_component, self.coordinate_frame) = fields
        self.src_system, self.src_component = src_system, src_component

    def get_type(self) -> str:
        return _SP_TYPE

    def get_srcSystem(self) -> int:  # pymavlink's name
        return self.src_system

    def get_srcComponent(self) -> int:  # pymavlink's name
        return self.src_component


def parse_setpoint(data: bytes, mav: Any) -> SetpointMsg | None:
    """``data`` decoded if it is exactly one unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED
    with a good CRC and ``mav``'s parser holds no bytes of an earlier datagram; else None (the
    datagram is then pymavlink's to parse)."""
    n = len(data)
    if n < FRAME_OVERHEAD or data[0] != MAGIC_V2 or data[2] != 0 or data[7:10] != _SP_ID:
        return None
    plen = data[1]
    if n != plen + FRAME_OVERHEAD or plen > _SP_STRUCT.size or mav.buf_len() != 0:
        return None
    end = HEADER_LEN + plen
    if crc16(data[1:end] + _SP_EXTRA, 0xFFFF) != CRC_BYTES.unpack_from(data, end)[0]:
        return None
    payload = data[HEADER_LEN:end].ljust(_SP_STRUCT.size, b"\0")
    return SetpointMsg(_SP_STRUCT.unpack(payload), data[5], data[6])
