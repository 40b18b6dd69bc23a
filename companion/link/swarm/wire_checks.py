"""The wire's checks, shared by its messages (:mod:`companion.link.swarm.wire`): the error it
raises and the range checks every field goes through. Pure: ``math`` only."""

from __future__ import annotations

import math

from companion.errors import ProtocolError


class WireError(ProtocolError, ValueError):
    """A message that cannot be encoded or decoded (the sender's fault, or a corrupt link).

    A :class:`~companion.errors.ProtocolError`, and a ``ValueError`` for callers of the pure API.
    """


def check_int(name: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise WireError(f"{name} must be an int in [{lo}, {hi}], got {value!r}")


def check_finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WireError(f"{name} must be a finite number, got {value!r}")


def check_within(name: str, value: float, lo: float, hi: float) -> None:
    check_finite(name, value)
    if not lo <= value <= hi:
        raise WireError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")


def as_bytes(data: bytes | bytearray | memoryview) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"expected bytes, got {type(data).__name__}")
    return bytes(data)


def check_header(raw: bytes, magic: int, size: int, what: str, version: int) -> None:
    if len(raw) != size:
        raise WireError(f"{what}: expected {size} bytes, got {len(raw)}")
    if raw[0] != magic:
        raise WireError(f"{what}: bad magic 0x{raw[0]:02x}")
    if raw[1] != version:
        raise WireError(f"{what}: unknown version {raw[1]}")
