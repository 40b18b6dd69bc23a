"""Collecting the preflight facts, and PX4's geofence.

The checklist itself is pure (:mod:`companion.checklist.verdicts`); this module reads what it
judges, the same way for both callers:

* :func:`checklist` waits (on the injected clock) until the autopilot's own lines —
  link, health, GPS, estimate (``WAIT_FOR``) — stop failing or ``wait_s`` has passed, then
  uploads the geofence (``companion run`` only), reads PX4's parameters, PX4's reasons if it
  is not armable, the swarm and the disk, and evaluates everything once.
  ``companion run``'s shell calls it before it arms (20 s, as before); ``companion
  preflight`` calls it on a fresh MAVSDK link and a read-only Zenoh watcher.
* **PX4 enforces the fence** (:func:`plan_fence`, :func:`upload_fence`): the companion's fence
  is a circle of ``limits.geofence_radius_m`` around the swarm frame's origin and a ceiling
  of ``limits.geofence_max_altitude_m`` above it; PX4 takes fences in WGS-84 and its ceiling
  as ``GF_MAX_VER_DIST`` above *home*. The circle's centre is the swarm origin in latitude
  and longitude: ``frame.origin`` with ``frame.mode = "geodetic"`` (each drone's offset
  ``t_i`` maps its own local frame onto exactly that point), the vehicle's own GPS global
  origin with ``"local"`` (there the swarm frame *is* the vehicle's local frame). Home is
  where the drone stands before arming (PX4 sets it at arming), so the ceiling above home is
  ``ceiling − (its height in the swarm frame)``. PX4's fence is the companion's plus
  :data:`PX4_FENCE_MARGIN_M`: a live companion fails safe first, at its own fence (land);
  PX4's ``GF_ACTION`` is the backstop for a dead one.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path

from companion.checklist.lines import (
    FenceFacts,
    Line,
    LogDirFacts,
    PreflightFacts,
    SwarmFacts,
    Verdict,
)
from companion.checklist.verdicts import PARAMS, WAIT_FOR, evaluate, link_line, vehicle_lines
from companion.config.schema import SwarmConfig
from companion.errors import LinkError
from companion.flight.checks import position_valid
from companion.link.autopilot.protocol import (
    Autopilot,
    Geofence,
    GlobalOrigin,
    PositionSample,
)
from companion.link.swarm.neighbours import RosterView
from companion.link.swarm.store import Received
from companion.shell.clock import Clock, wait_for

#: PX4's fence lies this far outside the companion's (radius and ceiling), m.
PX4_FENCE_MARGIN_M = 1.0
#: ``companion preflight`` listens to the roster at least this long (it comes at 2 Hz).
ROSTER_LISTEN_S = 2.0
RETRY_S = 0.2
#: How long the fence upload, and reading PX4's parameters and reasons, may take (each).
READ_TIMEOUT_S = 10.0


def log_dir_facts(path: Path | None) -> LogDirFacts:
    """Can ``path`` be written (it, or the nearest folder above it that exists, since it will
    be created), and how much space is left there. ``None``: the log is not on a disk."""
    if path is None:
        return LogDirFacts("")
    existing = path
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        return LogDirFacts(str(path), f"{existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        return LogDirFacts(str(path), f"{existing} is not writable")
    return LogDirFacts(str(path), None, shutil.disk_usage(existing).free)


def clock_offsets_s(roster: Mapping[int, Received], unix_minus_mono_s: float
                    ) -> dict[int, float]:
    """Each roster entry's sender UNIX time minus the local UNIX time of its arrival (s)."""
    return {i: rx.state.time_s - (rx.rx_mono_s + unix_minus_mono_s) for i, rx in roster.items()}


def swarm_facts(view: RosterView, clock: Clock) -> SwarmFacts:
    return SwarmFacts(None, view.live_ids(),
                      clock_offsets_s(view.roster_received(), clock.unix() - clock.monotonic()))


def plan_fence(cfg: SwarmConfig, centre: GlobalOrigin | None,
               sample: PositionSample | None) -> Geofence:
    """The fence PX4 gets (see the module docstring)."""
    lim = cfg.limits
    home_up_m = -sample.pos_ned_m[2] if sample is not None and position_valid(sample) else 0.0
    ceiling_m = lim.geofence_max_altitude_m + PX4_FENCE_MARGIN_M - home_up_m
    return Geofence(centre, lim.geofence_radius_m + PX4_FENCE_MARGIN_M,
                    ceiling_m if ceiling_m > 0.0 else None)


#: The geofence upload is tried this often before preflight fails it: over a lossy link
#: MAVSDK's mission transfer gives up after its own retries (2 % loss, 10 ms, a busy machine:
#: "geofence upload refused by the autopilot: TIMEOUT").
FENCE_UPLOAD_ATTEMPTS = 3


async def upload_fence(cfg: SwarmConfig, ap: Autopilot) -> FenceFacts:
    """Place the fence, upload it; what happened, for the ``px4.geofence`` line."""
    note = None
    if cfg.frame.mode == "geodetic" and cfg.frame.origin is not None:
        centre: GlobalOrigin | None = GlobalOrigin(*cfg.frame.origin)
    else:
        try:
            centre = await ap.global_origin()
        except LinkError as exc:
            centre = None
            note = f"GPS global origin not answered ({exc})"
        if centre is None:
            note = note or "no GPS global origin"
    fence = plan_fence(cfg, centre, ap.latest())
    for attempt in range(1, FENCE_UPLOAD_ATTEMPTS + 1):
        try:
            await ap.upload_geofence(fence)
            break
        except LinkError as exc:  # AutopilotRefused, or the link went away
            if attempt == FENCE_UPLOAD_ATTEMPTS:
                return FenceFacts(None, f"{exc} ({attempt} attempts)")
    if note is not None:
        return FenceFacts(fence, f"{note}: PX4 can enforce only the ceiling, not the circle")
    return FenceFacts(fence)


def _waiting(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    """The autopilot's lines that still fail (what the shell waits for)."""
    lines = link_line(cfg, drone_id, facts) + vehicle_lines(cfg, drone_id, facts)
    return [ln for ln in lines if ln.name in WAIT_FOR and ln.verdict is Verdict.FAIL]


async def _read_px4(ap: Autopilot, armable: bool) -> tuple[dict[str, float], tuple[str, ...]]:
    try:
        params = await ap.params(PARAMS)
        reasons = () if armable else tuple(await ap.health_reasons())
    except LinkError:
        return {}, ()
    return params, reasons


async def checklist(cfg: SwarmConfig, drone_id: int, ap: Autopilot, clock: Clock,
                    swarm: Callable[[], SwarmFacts], log: LogDirFacts, *, wait_s: float,
                    upload: bool, min_wait_s: float = 0.0
                    ) -> tuple[list[Line], dict[str, float]]:
    """Wait up to ``wait_s`` for the autopilot's lines to pass (at least ``min_wait_s``), then
    the whole checklist, and the PX4 parameters it read; ``upload``: hand PX4 its geofence
    first."""
    start = clock.monotonic()
    while True:
        now = clock.monotonic()
        facts = PreflightFacts(now, ap.latest(), ap.status(), ap.link_info())
        ready = not _waiting(cfg, drone_id, facts) and now - start >= min_wait_s
        if ready or now - start >= wait_s:
            break
        await clock.sleep(RETRY_S)
    fence = None
    # in the air (a restarted companion) the fence uploaded before take-off stays: a new one
    # would take its ceiling from the height the drone is at now
    if upload and facts.status.connected and not (facts.status.armed and facts.status.in_air):
        try:
            fence = await wait_for(clock, upload_fence(cfg, ap), READ_TIMEOUT_S)
        except TimeoutError:
            fence = FenceFacts(None, f"no answer within {READ_TIMEOUT_S:g} s")
    params: dict[str, float] = {}
    reasons: tuple[str, ...] = ()
    if facts.status.connected:  # (no autopilot: nothing to read; mavlink.link says why)
        with contextlib.suppress(TimeoutError):
            params, reasons = await wait_for(clock, _read_px4(ap, facts.status.armable),
                                             READ_TIMEOUT_S)
    facts = PreflightFacts(now_s=clock.monotonic(), sample=ap.latest(), status=ap.status(),
                           link=ap.link_info(),
                           health_reasons=reasons, params=params, swarm=swarm(), log=log,
                           fence=fence)
    return evaluate(cfg, drone_id, facts), params
