"""The preflight checklist: pass / warn / fail per line, as one pure function of collected facts.

**One code path.** ``companion preflight`` (a check on the ground, nothing armed) and
``companion run`` (before it arms) collect the same :class:`PreflightFacts` — what the
autopilot, the swarm network and the disk said, read once by :mod:`companion.checklist.facts` — and
:func:`evaluate` turns config + facts into :class:`Line` s. A ``fail`` refuses to arm (``run``)
or exits 1 (``preflight``); a ``warn`` is said and flown with; nothing here does I/O.

**What each line asks** (thresholds are the constants below):

* ``config.*`` — the load-time checks again, with their figures: the gains' overdamped
  condition ``k_v² > 4·k_x``; the curve inside ``limits.geofence_radius_m`` and between
  ``limits.min_altitude_m`` and ``limits.geofence_max_altitude_m``; the curve's distance to
  itself and, by design, the closest two of ``swarm.drones`` evenly spaced on it come
  (``safety.min_separation_m``).
* ``mavlink.link`` — the autopilot answered, and which one (system id, address it is pinned to).
* ``px4.health`` — PX4 says it can arm; if not, in PX4's own words (its arming-check report).
* ``px4.battery`` — warn below :data:`BATTERY_WARN_PCT`, fail below :data:`BATTERY_FAIL_PCT`.
* ``px4.gps`` — a 3D fix; required (fail) with ``frame.mode = "geodetic"``, else informative.
* ``px4.positioning`` — the positioning rule (:mod:`companion.law.safety`): the closest two of
  ``swarm.drones`` evenly spaced on the curve must keep ``safety.min_separation_m`` with each
  off by up to :data:`~companion.law.safety.ACCURACY_SIGMAS` × its reported accuracy, so the
  accuracy needed is ``(spacing − min_separation) / 6``; fail when the autopilot reports worse
  (the larger of eph and epv), or when no positioning can do it; warn when it reports none.
  The line says which positioning the curve needs ("spacing 1.76 m needs eph, epv ≤ 0.127 m:
  RTK fixed").
* ``px4.ekf`` — a valid, fresh, finite local position inside the geofence; with
  ``geodetic`` also a valid GPS global origin.
* ``px4.COM_OF_LOSS_T`` / ``px4.COM_OBL_RC_ACT`` — what PX4 does when the companion dies: how
  long it flies the last setpoint (warn above :data:`OFFBOARD_LOSS_MAX_S`), then Land or Hold
  (anything else warns: a dead companion must end in a safe action without an RC pilot).
* ``px4.MPC_*`` — PX4 clips what it is asked to its own limits: fail when the nominal formation
  (the curve flown at φ̇_d) needs more, warn when only the companion's
  ``limits.speed_max_m_s`` / ``accel_max_m_s2`` (its corrections, joining) exceed them.
* ``px4.GF_ACTION`` / ``px4.geofence`` — PX4 enforces the fence itself: its breach action must
  do something (0 none, 1 warning only: warn; 4 terminate: warn, the drone falls), and
  (``run`` only) the fence upload must have been accepted.
* ``swarm.zenoh`` — the swarm network opened and which of ``swarm.drones`` are live.
* ``swarm.clock`` — this drone's wall clock against the roster's sender times (the median
  offset, as :mod:`companion.drone.swarm_clock`): warn beyond :data:`CLOCK_WARN_S`.
* ``log.dir`` — the flight-log folder can be written, warn below :data:`LOG_WARN_BYTES` free,
  fail below :data:`LOG_FAIL_BYTES`.
"""

from __future__ import annotations

import functools
import math
import statistics
from collections.abc import Mapping

from companion.checklist.lines import (
    Check,
    Line,
    PreflightFacts,
    Verdict,
    judged,
)
from companion.checklist.px4_lines import fence_lines, param_lines
from companion.config.load import curve_problems, formation_problems
from companion.config.schema import SwarmConfig
from companion.drone.joining import layers_fit, layers_top_m
from companion.drone.leaving import CEILING_MARGIN_M
from companion.drone.swarm_clock import WARN_OFFSET_S
from companion.flight.checks import outside_geofence, position_valid
from companion.law.control import validate_gains
from companion.law.curves import make_curve
from companion.law.safety import (
    accuracy_needed_m,
    formation_min_separation_m,
    highest_altitude_m,
    horizontal_extent_m,
    lowest_altitude_m,
    min_self_separation_m,
    positioning_for,
)
from companion.link.autopilot.protocol import (
    NO_GLOBAL_ORIGIN,
    AutopilotStatus,
    PositionSample,
)

BATTERY_WARN_PCT = 50.0
BATTERY_FAIL_PCT = 25.0
#: PX4 flies the last setpoint this long after the companion stops (its default): more warns.
CLOCK_WARN_S = WARN_OFFSET_S
LOG_WARN_BYTES = 1_000_000_000
LOG_FAIL_BYTES = 100_000_000
GPS_3D_FIX = 3
#: PX4's COM_OBL_RC_ACT values (PX4 ≥ 1.14); 4 and 5 are the safe ones for a swarm.
PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_LAND_SPEED", "MPC_XY_VEL_MAX", "MPC_ACC_HOR_MAX",
          "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "GF_ACTION")
#: Lines the shell waits for (up to 20 s) before it evaluates the rest: the autopilot's own.
WAIT_FOR = ("mavlink.link", "px4.health", "px4.gps", "px4.ekf")


# --- config ----------------------------------------------------------------------------------
def config_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    c, lim = cfg.control, cfg.limits
    try:
        validate_gains(c.k_x, c.k_v, c.k_phi)
        gains = []
    except ValueError as exc:
        gains = [str(exc)]
    of_curve = curve_problems(cfg)
    curve, frame = cfg.make_curve(), cfg.curve_frame()
    reach = horizontal_extent_m(curve, frame)
    fence = [f"curve reaches {reach:.1f} m from the origin, beyond limits.geofence_radius_m = "
             f"{lim.geofence_radius_m:g}"] if reach > lim.geofence_radius_m else []
    altitude = [text for key, text in of_curve if key == "curve.centre_ned_m"]
    low, top = lowest_altitude_m(curve, frame), highest_altitude_m(curve, frame)
    return [
        judged("config.gains", gains, [], f"k_v² = {c.k_v**2:g} > 4·k_x = {4 * c.k_x:g} "
              "(overdamped)"),
        judged("config.fence", fence, [], f"curve reaches {reach:.1f} m of "
              f"limits.geofence_radius_m = {lim.geofence_radius_m:g} m"),
        judged("config.altitude", altitude, [], f"curve flies {low:.1f}..{top:.1f} m up, within "
              f"limits.min_altitude_m = {lim.min_altitude_m:g} and geofence_max_altitude_m = "
              f"{lim.geofence_max_altitude_m:g}"),
        _separation_line(cfg, of_curve),
        _join_line(cfg, top),
    ]


def _join_line(cfg: SwarmConfig, curve_top_m: float) -> Line:
    """Whether the take-off join is deconflicted (joining.py): ``swarm.drones`` known and its
    layers under the ceiling; else every drone joins by the formation law, the guard alone
    keeping them apart (a warning: a crowded take-off)."""
    n, ceiling = len(cfg.swarm.drones), cfg.limits.geofence_max_altitude_m
    if n < 2:
        return Line("config.join", Verdict.PASS, "swarm.drones not listed: drones join by the "
                    "formation law, the separation guard keeping them apart")
    top = layers_top_m(n, curve_top_m)
    if layers_fit(n, curve_top_m, ceiling):
        return Line("config.join", Verdict.PASS, f"deconflicted: {n} join layers up to "
                    f"{top:.1f} m, under limits.geofence_max_altitude_m = {ceiling:g}")
    return Line("config.join", Verdict.WARN, f"not deconflicted: {n} join layers would reach "
                f"{top:.1f} m, above limits.geofence_max_altitude_m = {ceiling:g} less "
                f"{CEILING_MARGIN_M:g} m; drones join by the formation law, the separation "
                "guard alone keeping them apart (raise the ceiling, lower the curve, or take "
                "off in groups)")


@functools.lru_cache(maxsize=32)
def _separations_m(curve_type: str, radius_m: float, n: int) -> tuple[float, float]:
    """The curve's distance to itself, and that of ``n`` drones evenly spaced on it (m)."""
    curve = make_curve(curve_type, radius_m)
    return min_self_separation_m(curve), formation_min_separation_m(curve, n)


def _separation_line(cfg: SwarmConfig, curve_problems: list[tuple[str, str]]) -> Line:
    n = len(cfg.swarm.drones)
    problems = [text for key, text in curve_problems + formation_problems(cfg)
                if key == "curve.radius_m"]
    self_m, design_m = _separations_m(cfg.curve.type, cfg.curve.radius_m, n)
    design = (f"{n} drones evenly spaced keep ≥ {design_m:.2f} m apart "
              f"(safety.min_separation_m = {cfg.safety.min_separation_m:g} m)" if n >= 2
              else "swarm.drones lists fewer than 2 drones: no spacing to check")
    return judged("config.separation", problems, [], f"{design}; the curve keeps "
                 f"≥ {self_m:.2f} m from itself (safety.min_self_separation_m = "
                 f"{cfg.safety.min_self_separation_m:g} m)")


# --- the autopilot ---------------------------------------------------------------------------
def link_line(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    link = facts.link
    if not facts.status.connected:
        return [Line("mavlink.link", Verdict.FAIL, f"autopilot not connected ({link.url})")]
    where = f" at {link.address}" if link.address else ""
    ok = f"autopilot system {link.system_id}{where} ({link.url})"
    warn = [f"{ok}; {link.foreign_datagrams} datagrams from other senders dropped"
            ] if link.foreign_datagrams else []
    return [judged("mavlink.link", [], warn, ok)]


def health_problems(status: AutopilotStatus, reasons: tuple[str, ...] = ()) -> list[str]:
    if not status.connected:
        return ["autopilot not connected"]
    if status.armable or (status.armed and status.in_air):  # (in the air: rejoining)
        return []
    why = f": {'; '.join(reasons)}" if reasons else ""
    return [f"autopilot reports not armable (health checks){why}"]


def ekf_problems(cfg: SwarmConfig, sample: PositionSample | None, status: AutopilotStatus,
                 now_s: float) -> list[str]:
    """The estimate: valid and fresh, and (``geodetic``) placed in the swarm frame."""
    problems = []
    if not status.local_position_ok:
        problems.append("autopilot reports no valid local position")
    if cfg.frame.mode == "geodetic" and not status.global_origin_ok:
        problems.append(NO_GLOBAL_ORIGIN)
    if sample is None:
        problems.append("no position received")
    elif not position_valid(sample):
        problems.append("position is not finite")
    elif now_s - sample.arrival_s > cfg.flight.position_timeout_s:
        problems.append(f"position is stale ({now_s - sample.arrival_s:.1f} s old)")
    elif outside_geofence(cfg, sample.pos_ned_m):
        problems.append("drone is outside the geofence")
    return problems


def vehicle_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    st, sample = facts.status, facts.sample
    where = ("" if sample is None else "N {:.2f} E {:.2f} D {:.2f} m".format(*sample.pos_ned_m))
    origin = ", GPS global origin valid" if cfg.frame.mode == "geodetic" else ""
    return [
        judged("px4.health", health_problems(st, facts.health_reasons), [],
              "armed and in the air: rejoining (no arming, no take-off)"
              if st.armed and st.in_air else "armable"),
        _battery_line(st.battery_pct),
        _gps_line(cfg, st.gps_fix),
        positioning_line(cfg, st.eph_m, st.epv_m),
        judged("px4.ekf", ekf_problems(cfg, sample, st, facts.now_s), [],
              f"local position valid at {where} (swarm frame){origin}"),
    ]


def _battery_line(pct: float) -> Line:
    name = "px4.battery"
    if not math.isfinite(pct):
        return Line(name, Verdict.WARN, "battery not reported")
    if pct < BATTERY_FAIL_PCT:
        return Line(name, Verdict.FAIL, f"{pct:.0f} %, below {BATTERY_FAIL_PCT:g} %")
    if pct < BATTERY_WARN_PCT:
        return Line(name, Verdict.WARN, f"{pct:.0f} %, below {BATTERY_WARN_PCT:g} %")
    return Line(name, Verdict.PASS, f"{pct:.0f} %")


def _gps_line(cfg: SwarmConfig, fix: int) -> Line:
    text = {-1: "no GPS reported", 0: "no GPS", 1: "no fix", 2: "2D fix"}.get(fix, f"fix {fix}")
    if fix >= GPS_3D_FIX:
        return Line("px4.gps", Verdict.PASS, f"3D fix or better (GPS_FIX_TYPE {fix})")
    if cfg.frame.mode == "geodetic":
        return Line("px4.gps", Verdict.FAIL, f"{text}: frame.mode = geodetic needs a 3D fix")
    return Line("px4.gps", Verdict.PASS, f"{text} (not needed with frame.mode = local)")


def positioning_need(cfg: SwarmConfig) -> tuple[float, float]:
    """The design spacing of ``swarm.drones`` on the curve (m; ``inf``: fewer than two) and the
    accuracy it needs (m, 1 σ; ``inf``: any)."""
    spacing = _separations_m(cfg.curve.type, cfg.curve.radius_m, len(cfg.swarm.drones))[1]
    return spacing, accuracy_needed_m(spacing, cfg.safety.min_separation_m)


def positioning_line(cfg: SwarmConfig, eph_m: float, epv_m: float) -> Line:
    """The positioning rule against the accuracy the autopilot reports (NaN: none)."""
    name = "px4.positioning"
    spacing, need = positioning_need(cfg)
    if not math.isfinite(spacing):
        return Line(name, Verdict.PASS, "fewer than 2 drones in swarm.drones: no spacing to "
                    "hold")
    system = positioning_for(need)
    rule = (f"spacing {spacing:.2f} m needs eph, epv ≤ {need:.3f} m: {system}" if system
            else f"spacing {spacing:.2f} m needs eph, epv ≤ {need:.3f} m: no positioning "
            "does (spread the drones: curve.radius_m, fewer drones)")
    reported = [a for a in (eph_m, epv_m) if math.isfinite(a)]
    if not reported:
        return Line(name, Verdict.WARN if system else Verdict.FAIL,
                    f"{rule}; the autopilot reports no accuracy")
    says = f"the autopilot reports eph {eph_m:.3f} m, epv {epv_m:.3f} m"
    if system is None or max(reported) > need:
        return Line(name, Verdict.FAIL, f"{rule}; {says}")
    return Line(name, Verdict.PASS, f"{rule}; {says}")


# --- the swarm and the disk ------------------------------------------------------------------
def swarm_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    sw = facts.swarm
    if sw.error is not None:
        return [Line("swarm.zenoh", Verdict.FAIL, f"cannot open the swarm network: {sw.error}")]
    others = sorted(sw.live_ids - {drone_id})
    expected = [i for i in cfg.swarm.drones if i != drone_id]
    missing = [i for i in expected if i not in sw.live_ids]
    seen = ", ".join(map(str, others)) or "none"
    zenoh = judged("swarm.zenoh", [], [f"reachable; live: {seen}; not live: "
                                      f"{', '.join(map(str, missing))}"] if missing else [],
                  f"reachable; live: {seen}" + (" (all of swarm.drones)" if expected else ""))
    return [zenoh, _clock_line(sw.clock_offsets_s, drone_id)]


def _clock_line(offsets_s: Mapping[int, float], drone_id: int) -> Line:
    peers = {i: o for i, o in offsets_s.items() if i != drone_id}
    if not peers:
        return Line("swarm.clock", Verdict.PASS, "no other drone's roster heard: nothing to "
                    "compare")
    swarm_s = statistics.median([0.0, *peers.values()])
    off = {i: o - swarm_s for i, o in peers.items() if abs(o - swarm_s) > CLOCK_WARN_S}
    warn = []
    if abs(swarm_s) > CLOCK_WARN_S:
        warn.append(f"this clock is {-swarm_s:+.1f} s off the swarm's (median of "
                    f"{len(peers)} drones; > {CLOCK_WARN_S:g} s)")
    if off:
        warn.append("drones off the swarm's clock: " + ", ".join(
            f"{i} {o:+.1f} s" for i, o in sorted(off.items())))
    spread = max(abs(o - swarm_s) for o in [0.0, *peers.values()])
    return judged("swarm.clock", [], warn, f"within {spread:.2f} s of the swarm's "
                 f"({len(peers)} drones heard)")


def log_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    log = facts.log
    if log.error is not None:
        return [Line("log.dir", Verdict.FAIL, f"{log.path}: cannot write: {log.error}")]
    if log.free_bytes is None:
        return [Line("log.dir", Verdict.PASS, f"{log.path or 'flight log'}: not on a disk")]
    free = f"{log.path}: {log.free_bytes / 1e9:.2f} GB free"
    return [judged("log.dir", [f"{free}, below {LOG_FAIL_BYTES / 1e6:g} MB"]
                  if log.free_bytes < LOG_FAIL_BYTES else [],
                  [f"{free}, below {LOG_WARN_BYTES / 1e9:g} GB"]
                  if log.free_bytes < LOG_WARN_BYTES else [], f"{free}, writable")]


CHECKS: tuple[Check, ...] = (config_lines, link_line, vehicle_lines, param_lines, fence_lines,
                             swarm_lines, log_lines)


def evaluate(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    """The whole checklist, in order (see the module docstring)."""
    return [line for check in CHECKS for line in check(cfg, drone_id, facts)]


def failed(lines: list[Line]) -> list[Line]:
    return [ln for ln in lines if ln.verdict is Verdict.FAIL]


def exit_code(lines: list[Line]) -> int:
    """1 if any line failed, else 0."""
    return 1 if failed(lines) else 0


def summary(lines: list[Line]) -> str:
    count = {v: sum(ln.verdict is v for ln in lines) for v in Verdict}
    return (f"{count[Verdict.PASS]} pass, {count[Verdict.WARN]} warn, "
            f"{count[Verdict.FAIL]} fail")


def preflight_problems(cfg: SwarmConfig, sample: PositionSample | None,
                       status: AutopilotStatus, now_s: float) -> list[str]:
    """The autopilot's reasons not to arm, one string each (health and estimate; the config's
    curve is checked at load): empty when the drone may fly."""
    return health_problems(status) + ekf_problems(cfg, sample, status, now_s)
