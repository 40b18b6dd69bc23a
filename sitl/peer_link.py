"""One MAVLink peer of a vehicle: its encoder, parser, outbox and stream timers (sans-I/O).

A vehicle has one :class:`Link` per peer (the offboard/companion link, the ground-station
link). Each link encodes with its own sequence numbers into :class:`Outbox`, which the fleet
drains to its UDP socket; ``intervals`` holds the period of every telemetry stream on this
link (0 = off), changed by SET_MESSAGE_INTERVAL (see ``sitl.mavlink_io``) and read by the
stream scheduler (``sitl.telemetry``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the vehicle's only component


class Outbox:
    """File-like sink for pymavlink: every encoded packet becomes one datagram."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.packets.append(bytes(b))


def period_s(rate_hz: float) -> float:
    """Stream period for a rate; 0 (= off) for a rate of 0."""
    return 1.0 / rate_hz if rate_hz > 0 else 0.0


@dataclass
class Link:
    """One MAVLink peer of a vehicle: encoder (own sequence numbers), parser, stream timers."""

    name: str
    default_rates: dict[int, float]  # msgid -> Hz
    sysid: int
    mav: Any = None
    outbox: Outbox = field(default_factory=Outbox)
    intervals: dict[int, float] = field(default_factory=dict)  # msgid -> s (0 = off)
    next_due: dict[int, float] = field(default_factory=dict)  # msgid -> s on the fleet clock
    #: the earliest ``next_due`` of a stream that is on (0: not known, look at every stream)
    wake_s: float = 0.0

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(self.outbox, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        for mid, hz in self.default_rates.items():
            self.intervals[mid] = period_s(hz)

    def set_interval(self, msgid: int, interval_s: float, now: float) -> None:
        if self.intervals.get(msgid) == interval_s:
            return  # a repeated request (MAVSDK re-sends it) keeps the phase
        self.intervals[msgid] = interval_s
        self.next_due[msgid] = now
        self.wake_s = 0.0

    def reset_interval(self, msgid: int, now: float) -> None:
        self.set_interval(msgid, period_s(self.default_rates.get(msgid, 0.0)), now)
