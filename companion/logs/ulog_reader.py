"""PX4's own flight logs (ULog, ``.ulg``) read as a flight log, for ``companion analyze``.

A ULog (PX4's binary log; parsed with ``pyulog``) becomes the same :class:`FlightLog` the
companion's CSV gives, one agent per file:

* **id**: an explicit mapping (``--ulog-id NAME=ID``), else the file name ``vehicle-<id>.ulg``
  (the bundled SITL's; ``agent-``/``drone-`` too), else the PX4 parameter ``MAV_SYS_ID``.
* **position, velocity** (``x_m``…, ``vx_m_s``…): ``vehicle_local_position`` (``x, y, z,
  vx, vy, vz``, rows with ``xy_valid`` and ``z_valid``), the vehicle's local NED frame.
* **reference** (``xd_m``…, ``vxd_m_s``…): ``trajectory_setpoint`` (the last one at most
  0.5 s old) where it sets a position / velocity; where it leaves them NaN (the companion's
  acceleration and velocity setpoints) the curve reference the companion computes, the curve
  point at the agent's phase. ``ax_cmd_m_s2``…: the setpoint's ``acceleration``.
* **state**: from ``vehicle_status`` (``arming_state`` 2 = armed; ``nav_state`` 17
  ``taking_off``, 4 ``holding``, 18 ``landing``, 5 ``returning``, disarmed ``disarmed``).
  OFFBOARD (14) is split as the companion's own states: ``joining`` until the agent has been
  within ``JOIN_TOLERANCE_M`` of its curve reference for ``JOIN_SETTLE_S`` (the companion's
  rule), ``formation`` up to its last row as close to the curve as it flew in formation
  (4 × the median error, 2 cm at least), ``leaving`` after (the climb to a transit layer).
* **phase, ring**: ``phase_rad`` is the controller's phase of the position (the configured
  curve, per drone with its ``[drone.<id>]`` overrides); the ring is ordered by phase among the
  agents in ``joining``/``formation`` at each row (as ``RingIndex.by_phase``): ``lead``/``lag``
  the next agent ahead / behind, their phases interpolated to the row's time; ``n_live`` the
  agents in the ring. ``phase_rate_rad_s`` and ``saturated`` are what the controller commands
  for that state; ``latency_ms`` is not in a ULog (empty).
* **clock**: µs since boot. If every file has GPS time (``vehicle_gps_position`` or
  ``sensor_gps`` ``time_utc_usec``, as a real PX4 logs) the files are put on UTC (clock
  ``utc``); otherwise they are taken to share one boot clock (``boot``: the bundled SITL's
  vehicles boot together).

A file pyulog cannot read, that it reports corrupt, or that lacks ``vehicle_local_position``
is a :class:`FlightLogError` naming the file (one line, exit 2), never analysed in part.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config.load import load_config
from companion.config.schema import SwarmConfig
from companion.drone.watch import JOIN_SETTLE_S, JOIN_TOLERANCE_M
from companion.errors import FlightLogError
from companion.law.control import Controller
from companion.law.ops import ARRAY
from companion.logs.flight_log import COLUMNS, FlightLog, log_meta

SOURCES = ("auto", "csv", "ulog")
TOPICS = ("vehicle_local_position", "trajectory_setpoint", "vehicle_status",
          "vehicle_gps_position", "sensor_gps")
NAV_OFFBOARD = 14
ARMING_ARMED = 2
NAV_LABELS = {4: "holding", 5: "returning", 17: "taking_off", 18: "landing"}
SETPOINT_MAX_AGE_S = 0.5
#: A phase step from one row to the next larger than this is a jump (rad): no drone flies its
#: phase that fast (the law bounds its rate near 1 rad/s; rows come at 30-50 Hz).
PHASE_JUMP_RAD = 0.5
DEPART_FACTOR, DEPART_FLOOR_M = 4.0, 0.02
NEIGHBOUR_MAX_GAP_S = 0.5  # a neighbour's rows further apart than this: not known there
ID_NAME = re.compile(r"(?:vehicle|agent|drone)[-_]0*(\d+)")
TWO_PI = 2.0 * math.pi

F64 = NDArray[np.float64]


@dataclass
class Track:
    """One ULog's topics as arrays, times in seconds on the file's boot clock."""

    path: Path
    agent: int
    t_s: F64
    pos: F64  # (n, 3) local NED, m
    vel: F64  # (n, 3) m/s
    status_t_s: F64
    nav_state: NDArray[np.int64]
    arming_state: NDArray[np.int64]
    sp_t_s: F64
    sp: F64  # (m, 9): position, velocity, acceleration
    utc_offset_s: float | None  # UTC − boot time, from GPS time


def read_ulogs(path: str | Path, config: Path | None = None,
               ids: dict[str, int] | None = None) -> FlightLog:
    """Read one ``.ulg`` file or every ``*.ulg`` in a folder (the module docstring says how)."""
    p = Path(path)
    files = sorted(p.glob("*.ulg")) if p.is_dir() else [p]
    if not files or not all(f.is_file() for f in files):
        raise FlightLogError(str(p), "no ULog here (expected a .ulg file or a folder of them)")
    tracks = [load_track(f, ids or {}) for f in files]
    seen: dict[int, Path] = {}
    for tr in tracks:
        if tr.agent in seen:
            raise FlightLogError(str(tr.path), f"drone id {tr.agent} is also "
                                 f"{seen[tr.agent].name}'s (map them with --ulog-id NAME=ID)")
        seen[tr.agent] = tr.path
    clock = "utc" if all(tr.utc_offset_s is not None for tr in tracks) else "boot"
    if clock == "utc":
        for tr in tracks:
            off = tr.utc_offset_s or 0.0
            tr.t_s, tr.status_t_s, tr.sp_t_s = tr.t_s + off, tr.status_t_s + off, tr.sp_t_s + off
    cfgs = {tr.agent: load_config(config, drone_id=tr.agent) for tr in tracks}
    return to_flight_log(tracks, cfgs, clock)


def _parse(path: Path) -> Any:
    """pyulog's parse of ``path``; its printed warnings and any failure → FlightLogError."""
    from pyulog import ULog

    said = io.StringIO()
    try:
        with path.open("rb") as f, contextlib.redirect_stdout(said):
            ulog = ULog(f, list(TOPICS))
    except OSError as exc:
        raise FlightLogError(str(path), f"cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # pyulog raises many kinds on a malformed file
        raise FlightLogError(str(path), f"not a readable ULog: {exc}".strip()) from None
    if ulog.file_corruption:
        first = (said.getvalue().strip().splitlines() or ["damaged messages"])[0]
        raise FlightLogError(str(path), f"corrupt ULog ({first})")
    return ulog


def _topic(ulog: Any, name: str) -> dict[str, NDArray[Any]] | None:
    try:
        data: dict[str, NDArray[Any]] = ulog.get_dataset(name).data
    except (KeyError, IndexError, ValueError):
        return None
    return data


def _agent_id(path: Path, ulog: Any, ids: dict[str, int]) -> int:
    for key in (str(path), path.name, path.stem):
        if key in ids:
            return ids[key]
    m = ID_NAME.fullmatch(path.stem)
    if m:
        return int(m[1])
    sysid = ulog.initial_parameters.get("MAV_SYS_ID")
    if isinstance(sysid, int) and sysid > 0:
        return sysid
    raise FlightLogError(str(path), "which drone is this? name it vehicle-<id>.ulg or map it "
                         "with --ulog-id NAME=ID")


def _cols(data: dict[str, NDArray[Any]], names: list[str], path: Path) -> F64:
    try:
        return np.stack([np.asarray(data[n], np.float64) for n in names], axis=-1)
    except KeyError as exc:
        raise FlightLogError(str(path), f"ULog topic lacks the field {exc.args[0]}") from None


def load_track(path: Path, ids: dict[str, int]) -> Track:
    """Read one file's topics (see the module docstring)."""
    ulog = _parse(path)
    lp = _topic(ulog, "vehicle_local_position")
    if lp is None or len(lp["timestamp"]) == 0:
        raise FlightLogError(str(path), "no vehicle_local_position data in this ULog")
    ok = np.ones(len(lp["timestamp"]), bool)
    for flag in ("xy_valid", "z_valid"):
        if flag in lp:
            ok &= lp[flag] != 0
    xyz = _cols(lp, ["timestamp", "x", "y", "z", "vx", "vy", "vz"], path)[ok]
    st = _topic(ulog, "vehicle_status")
    stc = (_cols(st, ["timestamp", "nav_state", "arming_state"], path) if st is not None
           else np.zeros((0, 3)))
    ts = _topic(ulog, "trajectory_setpoint")
    names = [f"{g}[{k}]" for g in ("position", "velocity", "acceleration") for k in range(3)]
    spc = _cols(ts, ["timestamp", *names], path) if ts is not None else np.zeros((0, 10))
    return Track(path=path, agent=_agent_id(path, ulog, ids), t_s=xyz[:, 0] * 1e-6,
                 pos=xyz[:, 1:4], vel=xyz[:, 4:7],
                 status_t_s=stc[:, 0] * 1e-6, nav_state=stc[:, 1].astype(np.int64),
                 arming_state=stc[:, 2].astype(np.int64),
                 sp_t_s=spc[:, 0] * 1e-6, sp=spc[:, 1:], utc_offset_s=_utc_offset_s(ulog))


def _utc_offset_s(ulog: Any) -> float | None:
    for name in ("vehicle_gps_position", "sensor_gps"):
        gps = _topic(ulog, name)
        if gps is None or "time_utc_usec" not in gps:
            continue
        utc = np.asarray(gps["time_utc_usec"], np.float64)
        good = utc > 0
        if good.any():
            return float(np.median(utc[good] - gps["timestamp"][good].astype(np.float64))) * 1e-6
    return None


def _hold(t_s: F64, at_s: F64) -> NDArray[np.int64]:
    """Index of the last sample at or before each ``at_s`` (−1: none yet)."""
    return np.searchsorted(t_s, at_s, side="right").astype(np.int64) - 1


def setpoints_at_rows(tr: Track) -> F64:
    """The setpoint in force at each position row (``(n, 9)``: position, velocity,
    acceleration; NaN where none is fresh, or a group the setpoint does not use). A ``pva``
    setpoint's position is carried along its velocity to the row's time, as the companion's
    reference moved on meanwhile (a row up to a tick after its setpoint is not behind it)."""
    sp = np.full((len(tr.t_s), 9), np.nan)
    if len(tr.sp_t_s):
        k = _hold(tr.sp_t_s, tr.t_s)
        age_s = tr.t_s - tr.sp_t_s[np.maximum(k, 0)]
        fresh = (k >= 0) & (age_s <= SETPOINT_MAX_AGE_S)
        sp[fresh] = tr.sp[k[fresh]]
        sp[:, 0:3] += np.nan_to_num(sp[:, 3:6]) * age_s[:, None]  # rows not fresh stay NaN
    return sp


def off_curve_m(tr: Track, ref: F64, sp: F64) -> F64:
    """How far each row is from the curve reference ``ref``: the drone's own distance, or its
    setpoint's position's (``sp``: :func:`setpoints_at_rows`) where that is farther (a ``pva``
    setpoint's carrot towards a leg's end: a drone that starts to leave is off the curve by
    its setpoint before it has moved)."""
    err = np.linalg.norm(tr.pos - ref, axis=-1)
    sp_off = np.linalg.norm(sp[:, 0:3] - ref, axis=-1)
    return np.asarray(np.where(np.isfinite(sp_off), np.maximum(err, sp_off), err), np.float64)


def states(tr: Track, err_m: F64, phase_rad: F64 | None = None) -> NDArray[Any]:
    """Each row's flight-state label (module docstring), from vehicle_status, ``err_m``, the
    distance to the curve reference, and ``phase_rad``, the rows' phases."""
    n = len(tr.t_s)
    k = _hold(tr.status_t_s, tr.t_s)
    known = k >= 0
    nav = np.where(known, tr.nav_state[np.maximum(k, 0)], -1)
    armed = known & (tr.arming_state[np.maximum(k, 0)] == ARMING_ARMED)
    labels = np.full(n, "disarmed", dtype=object)
    labels[~known] = "unknown"
    for code in np.unique(nav[armed]):
        labels[armed & (nav == code)] = NAV_LABELS.get(int(code), f"nav_state_{code}")
    off = np.flatnonzero(armed & (nav == NAV_OFFBOARD))
    for run in np.split(off, np.flatnonzero(np.diff(off) > 1) + 1) if len(off) else []:
        labels[run] = "joining"
        near = err_m[run] <= JOIN_TOLERANCE_M
        start = _settled(tr.t_s[run], near)
        if start is None:
            continue
        phase = None if phase_rad is None else phase_rad[run]
        last = _departure(err_m[run], start, last_near(near, start, phase))
        labels[run[start : last + 1]] = "formation"
        labels[run[last + 1 :]] = "leaving"
    return labels


def last_near(near: NDArray[np.bool_], start: int, phase_rad: F64 | None) -> int:
    """The last row near the curve before the phase first jumps after ``start`` (more than
    :data:`PHASE_JUMP_RAD` from one row to the next): a drone leaving from the dumbbell's
    crossing climbs straight up through the curve's upper branch, near the curve again but at
    a phase π away; flown in formation, the phase never jumps."""
    rows = np.flatnonzero(near)
    if phase_rad is not None:
        jumps = np.flatnonzero(np.abs(_wrap(np.diff(phase_rad))) > PHASE_JUMP_RAD)
        jumps = jumps[jumps >= start]
        if len(jumps):
            rows = rows[rows <= jumps[0]]
    return int(rows[-1])


def _departure(err_m: F64, start: int, last: int) -> int:
    """The last formation row: the last one still as close to the curve as the formation flew
    (``DEPART_FACTOR`` × its median error, at least ``DEPART_FLOOR_M``, at most the join
    tolerance) — a drone leaving starts to climb well inside the join tolerance."""
    seg = err_m[start : last + 1]
    limit = min(JOIN_TOLERANCE_M, max(DEPART_FLOOR_M, DEPART_FACTOR * float(np.median(seg))))
    return start + int(np.flatnonzero(seg <= limit)[-1])


def _settled(t_s: F64, near: NDArray[np.bool_]) -> int | None:
    """First index at which ``near`` has held for ``JOIN_SETTLE_S`` (the companion's rule)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], near.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        done = np.flatnonzero(t_s[a:b] - t_s[a] >= JOIN_SETTLE_S)
        if len(done):
            return int(a + done[0])
    return None


def _wrap(phi: F64) -> F64:
    return np.asarray(-np.remainder(-phi + math.pi, TWO_PI) + math.pi, np.float64)


def ring(tracks: list[Track], phases: list[F64], in_ring: list[NDArray[np.bool_]]
         ) -> list[tuple[F64, F64, F64, F64, F64]]:
    """Per track: (lead_id, lead_phase, lag_id, lag_phase, n_live) at each of its rows."""
    out = []
    for i, tr in enumerate(tracks):
        n = len(tr.t_s)
        fwd = np.full((len(tracks), n), np.inf)
        ph = np.full((len(tracks), n), np.nan)
        for j, other in enumerate(tracks):
            if j == i or len(other.t_s) == 0:
                continue
            k = _hold(other.t_s, tr.t_s)
            kk = np.minimum(np.maximum(k, 0), len(other.t_s) - 1)
            nxt = np.minimum(kk + 1, len(other.t_s) - 1)
            live = (k >= 0) & in_ring[j][kk] & (other.t_s[nxt] - other.t_s[kk]
                                                 <= NEIGHBOUR_MAX_GAP_S)
            live &= tr.t_s <= other.t_s[-1]
            ph[j] = _wrap(np.interp(tr.t_s, other.t_s, np.unwrap(phases[j])))
            fwd[j] = np.where(live, np.remainder(ph[j] - phases[i], TWO_PI), np.inf)
        known = np.isfinite(fwd)
        back = np.where(known, np.remainder(-np.where(known, fwd, 0.0), TWO_PI), np.inf)
        has = known.any(axis=0) & in_ring[i]
        lead, lag = np.argmin(fwd, axis=0), np.argmin(back, axis=0)
        cols = np.arange(n)
        agent = np.array([t.agent for t in tracks], np.float64)
        out.append((np.where(has, agent[lead], -1.0), np.where(has, ph[lead, cols], np.nan),
                    np.where(has, agent[lag], -1.0), np.where(has, ph[lag, cols], np.nan),
                    np.maximum(1.0, known.sum(axis=0) + in_ring[i])))
    return out


def to_flight_log(tracks: list[Track], cfgs: dict[int, SwarmConfig], clock: str) -> FlightLog:
    """Build the flight-log columns of every track (see the module docstring)."""
    phases, refs, labels, sps = [], [], [], []
    ctls = {agent: cfg.controller() for agent, cfg in cfgs.items()}
    for tr in tracks:
        ctl = ctls[tr.agent]
        phi = np.asarray(ctl.phase(tr.pos[:, 0], tr.pos[:, 1], tr.pos[:, 2], ARRAY), np.float64)
        ref = ctl.frame.points_to_ned(ctl.curve.points(phi))  # the companion's x_d
        sp = setpoints_at_rows(tr)
        phases.append(phi)
        refs.append(ref)
        sps.append(sp)
        labels.append(states(tr, off_curve_m(tr, ref, sp), phi))
    in_ring = [np.isin(lab, ("joining", "formation")) for lab in labels]
    rings = ring(tracks, phases, in_ring)
    parts = [_columns(tr, ctls[tr.agent], phases[i], refs[i], labels[i], rings[i], sps[i])
             for i, tr in enumerate(tracks)]
    cols = {c: np.concatenate([p[c] for p in parts]) for c in COLUMNS}
    order = np.lexsort((cols["id"], cols["t_s"]))
    meta = {tr.agent: {**log_meta(cfgs[tr.agent], "ulog"), "agent_id": tr.agent, "clock": clock,
                       "file": tr.path.name} for tr in tracks}
    return FlightLog({k: v[order] for k, v in cols.items()}, meta)


def _columns(tr: Track, ctl: Controller, phase: F64, ref: F64, labels: NDArray[Any],
             rng: tuple[F64, F64, F64, F64, F64], sp: F64) -> dict[str, NDArray[Any]]:
    n = len(tr.t_s)
    lead_id, lead_ph, lag_id, lag_ph, n_live = rng
    out = ctl.step((tr.pos[:, 0], tr.pos[:, 1], tr.pos[:, 2]),
                                (tr.vel[:, 0], tr.vel[:, 1], tr.vel[:, 2]), lead_ph, lag_ph,
                                ARRAY)
    streaming = np.isin(labels, ("joining", "formation", "leaving"))
    vref = np.stack(out.vel_ref_ned_m_s, axis=-1) * np.ones((n, 1))
    xd = np.where(np.isfinite(sp[:, 0:3]), sp[:, 0:3], np.where(streaming[:, None], ref, np.nan))
    vd = np.where(np.isfinite(sp[:, 3:6]), sp[:, 3:6], np.where(streaming[:, None], vref, np.nan))
    ring_rows = np.isin(labels, ("joining", "formation"))
    cols: dict[str, NDArray[Any]] = {
        "t_s": tr.t_s, "id": np.full(n, float(tr.agent)), "state": labels, "phase_rad": phase,
        "phase_rate_rad_s": np.where(ring_rows, out.phase_rate_rad_s, np.nan),
        "lead_id": lead_id, "lead_phase_rad": lead_ph, "lag_id": lag_id,
        "lag_phase_rad": lag_ph, "n_live": n_live,
        "saturated": np.where(ring_rows, out.saturation, 0.0).astype(np.float64),
        "latency_ms": np.full(n, np.nan),
    }
    for j, ax in enumerate("xyz"):
        cols[f"{ax}_m"], cols[f"v{ax}_m_s"] = tr.pos[:, j], tr.vel[:, j]
        cols[f"{ax}d_m"], cols[f"v{ax}d_m_s"] = xd[:, j], vd[:, j]
        cols[f"a{ax}_cmd_m_s2"] = sp[:, 6 + j]
    return {c: np.asarray(cols[c], dtype=object if c == "state" else np.float64) for c in COLUMNS}
