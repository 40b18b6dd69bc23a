"""The pin's own HEARTBEAT reader (:func:`companion.link.autopilot.pin.heartbeats`) against frames
that pymavlink packs: MAVLink 1 and 2, signed, several to a datagram, and damaged ones."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from companion.link.autopilot.pin import PinnedUdp, heartbeats, x25_crc


def packer(sysid: int, compid: int, v1: bool = False) -> mavlink.MAVLink:
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if v1:
        m.WIRE_PROTOCOL_VERSION = "1.0"  # what pymavlink's own v1 senders set
    return m


def heartbeat(sysid: int = 7, compid: int = 1, autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
              v1: bool = False, mode: int = 0) -> bytes:
    m = packer(sysid, compid, v1)
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, mode,
                                            mavlink.MAV_STATE_ACTIVE, 3)
    return msg.pack(m, force_mavlink1=v1)


def position(sysid: int = 7) -> bytes:
    return mavlink.MAVLink_local_position_ned_message(1, 1.0, 2.0, -3.0, 0, 0, 0).pack(
        packer(sysid, 1))


def test_checksum_is_mavlinks() -> None:
    assert x25_crc(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


@pytest.mark.parametrize("v1", [False, True])
def test_a_heartbeat_is_read_in_either_version(v1: bool) -> None:
    frame = heartbeat(sysid=42, compid=1, v1=v1)
    assert frame[0] == (0xFE if v1 else 0xFD)
    assert list(heartbeats(frame)) == [(42, 1, mavlink.MAV_AUTOPILOT_PX4)]


def test_trimmed_v2_payload_and_nonzero_custom_mode() -> None:
    # MAVLink 2 drops the payload's trailing zeros: mavlink_version 0 trims the frame
    m = packer(3, 1)
    short = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 0).pack(m)
    assert short[1] < 9
    assert list(heartbeats(short)) == [(3, 1, mavlink.MAV_AUTOPILOT_PX4)]
    assert list(heartbeats(heartbeat(mode=0x06040000))) == [(7, 1, mavlink.MAV_AUTOPILOT_PX4)]


def test_several_frames_to_a_datagram_and_garbage_between() -> None:
    gcs = heartbeat(sysid=255, compid=190, autopilot=mavlink.MAV_AUTOPILOT_INVALID)
    data = position() + b"\x00\xfd\x01" + gcs + heartbeat(sysid=9) + position()
    assert list(heartbeats(data)) == [(255, 190, mavlink.MAV_AUTOPILOT_INVALID),
                                      (9, 1, mavlink.MAV_AUTOPILOT_PX4)]


def test_signed_frame_is_read_and_the_next_one_too() -> None:
    m = packer(5, 1)
    m.signing.secret_key = b"k" * 32
    m.signing.sign_outgoing = True
    m.signing.link_id = 1
    m.signing.timestamp = 1
    signed = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(m)
    assert signed[2] & 0x01
    assert list(heartbeats(signed + heartbeat(sysid=6))) == [
        (5, 1, mavlink.MAV_AUTOPILOT_PX4), (6, 1, mavlink.MAV_AUTOPILOT_PX4)]


def test_damaged_frames_are_skipped() -> None:
    good = heartbeat()
    flipped = bytearray(good)
    flipped[12] ^= 0x40  # a payload bit: the checksum no longer matches
    assert list(heartbeats(bytes(flipped))) == []
    assert list(heartbeats(good[:-1])) == []  # truncated
    assert list(heartbeats(b"")) == []
    assert list(heartbeats(b"\xfd" * 40)) == []
    assert list(heartbeats(position())) == []  # no heartbeat in it


class FakeSock:
    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))


def test_the_pin_takes_the_first_autopilot_and_drops_everyone_else() -> None:
    delivered: list[bytes] = []
    said: list[str] = []
    sock = FakeSock()
    pin = PinnedUdp(sock, delivered.append, system_id=7, say=said.append)  # type: ignore[arg-type]
    gcs = heartbeat(sysid=255, compid=190, autopilot=mavlink.MAV_AUTOPILOT_INVALID)
    pin.datagram_received(gcs, ("127.0.0.1", 1000))  # a ground station: not an autopilot
    pin.datagram_received(heartbeat(sysid=8), ("127.0.0.1", 1001))  # another system id
    pin.datagram_received(heartbeat(sysid=7, compid=2), ("127.0.0.1", 1002))  # not component 1
    assert pin.pinned is None and delivered == []
    pin.send(b"x")  # nobody pinned: nothing goes out
    assert sock.sent == []
    hb = heartbeat(sysid=7)
    pin.datagram_received(hb, ("127.0.0.1", 1003))
    assert pin.pinned == ("127.0.0.1", 1003) and pin.pinned_sysid == 7
    assert delivered == [hb]
    pin.datagram_received(position(), ("127.0.0.1", 1003))
    pin.datagram_received(heartbeat(sysid=7), ("127.0.0.1", 1004))  # a second sender
    pin.datagram_received(position(), ("127.0.0.1", 1004))
    assert len(delivered) == 2 and pin.foreign == 2
    assert pin.foreign_from == {("127.0.0.1", 1004)}
    assert sum("ignoring a second sender 127.0.0.1:1004" in s for s in said) == 1
    pin.send(b"y")
    assert sock.sent == [(b"y", ("127.0.0.1", 1003))]
