"""A ULog writer: PX4's binary flight-log format (``.ulg``), pure (any binary sink, no clock).

The format (PX4 "ULog File Format"; pyulog's ``core.py`` reads it). Every number is
little-endian. A file is

1. **Header**, 16 bytes: magic ``ULog`` ``0x01 0x12 0x35``, version byte (1), ``uint64``
   timestamp of the log start (µs since boot).
2. **Definitions section**: messages ``uint16 msg_size | uint8 msg_type | payload`` (``msg_size``
   counts the payload only):

   * ``B`` FLAG_BITS, first and exactly once: ``uint8 compat[8] | uint8 incompat[8] |
     uint64 appended_offsets[3]`` (all zero: nothing appended, nothing incompatible);
   * ``F`` FORMAT: ``name:type field;type field;...`` (types ``int8_t`` … ``uint64_t``,
     ``float``, ``double``, ``bool``, ``char``, arrays as ``float[3]``); PX4 orders a topic's
     fields by type size (largest first) and pads the struct with ``uint8_t[n] _padding0``,
     which is *not* written in data messages (:func:`px4_layout` does the same);
   * ``I`` INFO: ``uint8 key_len | "type name" | value`` (``char[3] sys_name`` = ``PX4``,
     ``uint32_t ver_sw_release`` = ``0xMMmmpptt``);
   * ``P`` PARAMETER: like INFO, type ``int32_t`` or ``float``.
3. **Data section**:

   * ``A`` ADD_LOGGED_MSG: ``uint8 multi_id | uint16 msg_id | format name`` — a subscription;
   * ``D`` DATA: ``uint16 msg_id | the fields, packed in FORMAT order`` (the first field is
     ``uint64_t timestamp``, µs since boot);
   * ``L`` LOGGING: ``uint8 log_level ('0'..'7', syslog) | uint64 timestamp | text``;
   * ``S`` SYNC: the 8 magic bytes ``2F 73 13 20 25 0C BB 12`` (lets a reader re-synchronise);
   * ``P`` PARAMETER: a parameter changed in flight.

Every message is encoded with a precompiled :class:`struct.Struct` (a DATA message is one
``pack`` of header, id and fields), so logging costs the SITL little CPU.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import BinaryIO

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"
FLAG_BITS_SIZE = 8 + 8 + 3 * 8
MAX_MSG_SIZE = 0xFFFF

# ULog type → (struct code, size in bytes)
TYPES: dict[str, tuple[str, int]] = {
    "int8_t": ("b", 1), "uint8_t": ("B", 1), "int16_t": ("h", 2), "uint16_t": ("H", 2),
    "int32_t": ("i", 4), "uint32_t": ("I", 4), "int64_t": ("q", 8), "uint64_t": ("Q", 8),
    "float": ("f", 4), "double": ("d", 8), "bool": ("?", 1), "char": ("c", 1),
}
_HEADER = struct.Struct("<HB")
_LOGGING = struct.Struct("<HBBQ")
LOG_LEVELS = "01234567"  # EMERGENCY … DEBUG, as MAVLink severities


class ULogError(ValueError):
    """A format, info or write that the ULog format cannot express (a programming error)."""


@dataclass(frozen=True)
class Field:
    """One field of a FORMAT: ULog type, array length (0: scalar) and name."""

    type: str
    count: int
    name: str

    @staticmethod
    def parse(text: str) -> Field:
        """``"float[3] position"`` → Field("float", 3, "position")."""
        try:
            type_, name = text.split()
        except ValueError:
            raise ULogError(f"field {text!r}: expected 'TYPE NAME'") from None
        count = 0
        if "[" in type_:
            type_, _, rest = type_.partition("[")
            count = int(rest.rstrip("]"))
        if type_ not in TYPES or count < 0:
            raise ULogError(f"field {text!r}: unknown type {type_!r}")
        return Field(type_, count, name)

    @property
    def size(self) -> int:
        return TYPES[self.type][1] * max(1, self.count)

    @property
    def code(self) -> str:
        code = TYPES[self.type][0]
        if self.type == "char" and self.count:
            return f"{self.count}s"
        return f"{self.count}{code}" if self.count else code

    def text(self) -> str:
        type_ = f"{self.type}[{self.count}]" if self.count else self.type
        return f"{type_} {self.name}"


def px4_layout(fields: Sequence[str]) -> list[str]:
    """Fields in the order PX4's message generator lays them out: by element size, largest
    first (stable), then ``uint8_t[n] _padding0`` up to a multiple of 8 bytes."""
    parsed = [Field.parse(f) for f in fields]
    ordered = sorted(parsed, key=lambda f: -TYPES[f.type][1])
    size = sum(f.size for f in ordered)
    out = [f.text() for f in ordered]
    if size % 8:
        out.append(f"uint8_t[{8 - size % 8}] _padding0")
    return out


@dataclass(frozen=True)
class Format:
    """A FORMAT: its name, fields, and the struct of one DATA message (trailing padding not
    written, as PX4 does)."""

    name: str
    fields: tuple[Field, ...]
    payload: struct.Struct  # the fields without trailing padding

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields if not f.name.startswith("_padding"))


class ULogWriter:
    """Write one ULog to ``sink`` (a binary file-like object with ``write``/``flush``).

    Order of use: :meth:`add_format`, :meth:`add_info`, :meth:`add_parameter` (the definitions
    section), then :meth:`subscribe` (starts the data section), then :meth:`write`,
    :meth:`log`, :meth:`sync` and :meth:`add_parameter` (a change in flight), and
    :meth:`close`. I/O errors of the sink are raised (``OSError``); misuse raises
    :class:`ULogError`.
    """

    def __init__(self, sink: BinaryIO, start_us: int = 0) -> None:
        self.sink = sink
        self.formats: dict[str, Format] = {}
        self._subs: dict[int, tuple[struct.Struct, int]] = {}  # msg_id → (message, count)
        self._in_data = False
        sink.write(MAGIC + struct.pack("<BQ", VERSION, start_us))
        flags = struct.pack("<8B8B3Q", *([0] * 16), 0, 0, 0)
        sink.write(_HEADER.pack(FLAG_BITS_SIZE, ord("B")) + flags)

    def _message(self, kind: str, payload: bytes) -> None:
        if len(payload) > MAX_MSG_SIZE:
            raise ULogError(f"{kind!r} message of {len(payload)} bytes is too long")
        self.sink.write(_HEADER.pack(len(payload), ord(kind)) + payload)

    def add_format(self, name: str, fields: Sequence[str]) -> Format:
        """Define a topic format (fields as ``"TYPE NAME"``, laid out in this order)."""
        if self._in_data:
            raise ULogError("add_format after subscribe: formats belong to the definitions")
        if not name or ":" in name or ";" in name or name in self.formats:
            raise ULogError(f"bad or repeated format name {name!r}")
        parsed = tuple(Field.parse(f) for f in fields)
        written = list(parsed)
        while written and written[-1].name.startswith("_padding"):
            written.pop()
        fmt = Format(name, parsed, struct.Struct("<" + "".join(f.code for f in written)))
        self.formats[name] = fmt
        text = name + ":" + "".join(f.text() + ";" for f in parsed)
        self._message("F", text.encode("ascii"))
        return fmt

    def add_info(self, key: str, value: str | int | float, type_: str | None = None) -> None:
        """An INFO message: a string is ``char[N]``; a number needs ``type_`` (``uint32_t``…)."""
        if isinstance(value, str):
            raw = value.encode("utf-8")
            type_, data = f"char[{len(raw)}]", raw
        else:
            if type_ not in TYPES:
                raise ULogError(f"info {key!r}: give the ULog type of a number")
            data = struct.pack("<" + TYPES[type_][0], value)
        self._message("I", _key(f"{type_} {key}") + data)

    def add_parameter(self, name: str, value: int | float) -> None:
        """A PARAMETER: an ``int`` is ``int32_t``, a ``float`` is ``float`` (as PX4's)."""
        is_int = isinstance(value, int) and not isinstance(value, bool)
        type_, code = ("int32_t", "<i") if is_int else ("float", "<f")
        self._message("P", _key(f"{type_} {name}") + struct.pack(code, value))

    def subscribe(self, name: str, multi_id: int = 0) -> int:
        """Subscribe to a defined format (ADD_LOGGED_MSG); returns the ``msg_id`` for writes."""
        fmt = self.formats.get(name)
        if fmt is None:
            raise ULogError(f"subscribe to {name!r}: no such format")
        self._in_data = True
        msg_id = len(self._subs)
        payload = fmt.payload
        message = struct.Struct("<HBH" + payload.format[1:])
        self._subs[msg_id] = (message, 2 + payload.size)
        self._message("A", struct.pack("<BH", multi_id, msg_id) + name.encode("ascii"))
        return msg_id

    def write(self, msg_id: int, *values: object) -> None:
        """A DATA message: the field values in format order (arrays flattened)."""
        message, size = self._subs[msg_id]
        self.sink.write(message.pack(size, 68, msg_id, *values))  # 68 = ord("D")

    def log(self, level: int, timestamp_us: int, text: str) -> None:
        """A LOGGING message; ``level`` 0 (emergency) … 7 (debug), as MAVLink severities."""
        raw = text.encode("utf-8", "replace")[: MAX_MSG_SIZE - 9]
        lvl = ord(LOG_LEVELS[min(max(level, 0), 7)])
        self.sink.write(_LOGGING.pack(9 + len(raw), ord("L"), lvl, timestamp_us) + raw)

    def sync(self) -> None:
        """A SYNC message (readers re-synchronise on it after a corrupt stretch)."""
        self._message("S", SYNC_MAGIC)

    def flush(self) -> None:
        self.sink.flush()

    def close(self) -> None:
        self.sink.flush()
        self.sink.close()


def _key(text: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > 255:
        raise ULogError(f"key {text!r} is longer than 255 bytes")
    return bytes((len(raw),)) + raw
