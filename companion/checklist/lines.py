"""The preflight checklist's vocabulary: a verdict per line, and the facts the lines judge
(collected by :mod:`companion.checklist.facts`, judged by :mod:`companion.checklist.verdicts`)."""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from companion.config.schema import SwarmConfig
from companion.link.autopilot.protocol import AutopilotStatus, Geofence, LinkInfo, PositionSample


class Verdict(enum.Enum):
    PASS = "pass"
    WARN = "warn"
    FAIL = "fail"


@dataclass(frozen=True, slots=True)
class Line:
    name: str
    verdict: Verdict
    text: str

    def __str__(self) -> str:
        return f"{self.verdict.value} {self.name}: {self.text}"


@dataclass(frozen=True, slots=True)
class LogDirFacts:
    """The flight-log folder: ``error`` why it cannot be written (``None``: it can), free
    space on its disk (``None``: not on a disk, e.g. a test's in-memory sink)."""

    path: str
    error: str | None = None
    free_bytes: int | None = None


@dataclass(frozen=True, slots=True)
class SwarmFacts:
    """The swarm network: ``error`` why it could not be opened; the live ids; each roster
    entry's sender UNIX time minus the local UNIX time at its arrival (s)."""

    error: str | None = None
    live_ids: frozenset[int] = frozenset()
    clock_offsets_s: Mapping[int, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class FenceFacts:
    """What the geofence upload did: the fence PX4 took (``None``: refused, or the link
    failed) and what went wrong (with a fence: only part of it could be placed)."""

    uploaded: Geofence | None
    error: str | None = None


@dataclass(frozen=True)
class PreflightFacts:
    """Everything the checklist needs beyond the config, collected by
    :mod:`companion.checklist.facts` (``now_s`` on the clock of ``sample.arrival_s``)."""

    now_s: float
    sample: PositionSample | None
    status: AutopilotStatus
    link: LinkInfo
    health_reasons: tuple[str, ...] = ()
    params: Mapping[str, float] = field(default_factory=dict)
    swarm: SwarmFacts = SwarmFacts()
    log: LogDirFacts = LogDirFacts("")
    fence: FenceFacts | None = None  # None: not uploaded (``companion preflight`` only reads)


Check = Callable[[SwarmConfig, int, PreflightFacts], list[Line]]


def judged(name: str, problems: list[str], warnings: list[str], ok: str) -> Line:
    """Fail with the problems, else warn with the warnings, else pass with ``ok``."""
    if problems:
        return Line(name, Verdict.FAIL, "; ".join(problems))
    if warnings:
        return Line(name, Verdict.WARN, "; ".join(warnings))
    return Line(name, Verdict.PASS, ok)
