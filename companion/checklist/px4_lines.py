"""The checklist's PX4 parameter lines: what PX4 does when the companion dies
(``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``), the limits it clips setpoints to (``MPC_*``) against
what the formation needs, its own fence breach action (``GF_ACTION``) and the fence upload."""

from __future__ import annotations

from collections.abc import Mapping

from companion.checklist.lines import Line, PreflightFacts, Verdict, judged
from companion.config.schema import SwarmConfig
from companion.law.safety import formation_speeds_m_s
from companion.link.autopilot.protocol import Geofence

#: PX4 flies a dead companion's last setpoint this long at most without a warning, s.
OFFBOARD_LOSS_MAX_S = 1.0
OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land",
               5: "Hold", 6: "Terminate", 7: "Disarm"}
OBL_SAFE = frozenset({4, 5})
#: PX4's GF_ACTION values; 2, 3 and 5 stop a fly-away.
GF_ACTIONS = {0: "none", 1: "warning only", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
GF_SAFE = frozenset({2, 3, 5})
#: The PX4 parameters the checklist reads.

def param_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    p, lim = facts.params, cfg.limits
    loss_s, act = p.get("COM_OF_LOSS_T"), p.get("COM_OBL_RC_ACT")
    drift = ("" if loss_s is None else
             f"{lim.speed_max_m_s * loss_s:.1f} m at limits.speed_max_m_s, more if it "
             "accelerates")
    lines = [
        _missing("COM_OF_LOSS_T") if loss_s is None else judged(
            "px4.COM_OF_LOSS_T", [], [] if loss_s <= OFFBOARD_LOSS_MAX_S else [
                f"{loss_s:g} s (> {OFFBOARD_LOSS_MAX_S:g} s): a dead companion's last setpoint "
                f"is flown that long: {drift}"],
            f"{loss_s:g} s: a dead companion's last setpoint is flown that long ({drift})"),
        _missing("COM_OBL_RC_ACT") if act is None else judged(
            "px4.COM_OBL_RC_ACT", _obl_bound(cfg, int(act)), [] if int(act) in OBL_SAFE else [
                f"{int(act)} ({OBL_ACTIONS.get(int(act), '?')}): after offboard loss PX4 "
                "should Land (4) or Hold (5)"],
            f"{int(act)} ({OBL_ACTIONS.get(int(act), '?')}): "
            "a dead companion ends in a safe action (announced: the others plan by it)"),
    ]
    return lines + _limit_lines(cfg, p) + [_gf_action_line(p.get("GF_ACTION"))]


def _obl_bound(cfg: SwarmConfig, act: int) -> list[str]:
    """A contradiction of ``safety.orphan_action`` (a bound, when set) by the vehicle."""
    want = cfg.safety.orphan_action
    wanted = {"land": 4, "hold": 5}.get(want or "")
    if wanted is None or act == wanted:
        return []
    return [f"{act} ({OBL_ACTIONS.get(act, '?')}) contradicts safety.orphan_action = "
            f"\"{want}\": set COM_OBL_RC_ACT = {wanted} ({OBL_ACTIONS[wanted]}) on this "
            "vehicle, or remove safety.orphan_action (each drone's orphan is planned by its "
            "own PX4)"]


def _missing(name: str) -> Line:
    return Line(f"px4.{name}", Verdict.WARN, "not read (PX4 did not answer for it)")


def _limit_lines(cfg: SwarmConfig, p: Mapping[str, float]) -> list[Line]:
    lim = cfg.limits
    hor, up, down, acc = formation_speeds_m_s(cfg.make_curve(), cfg.curve_frame(),
                                              cfg.control.phase_rate_rad_s)
    speed = max(lim.speed_max_m_s, lim.join_speed_m_s)
    wants = (("MPC_XY_VEL_MAX", hor, speed, "speed_max_m_s", "m/s"),
             ("MPC_Z_VEL_MAX_UP", up, speed, "speed_max_m_s", "m/s"),
             ("MPC_Z_VEL_MAX_DN", down, speed, "speed_max_m_s", "m/s"),
             ("MPC_ACC_HOR_MAX", acc, lim.accel_max_m_s2, "accel_max_m_s2", "m/s²"))
    lines = []
    for name, needed, asked, key, unit in wants:
        have = p.get(name)
        if have is None:
            lines.append(_missing(name))
            continue
        fail = [f"{have:g} {unit} < {needed:.2f} {unit} the formation needs: PX4 would clip "
                "it"] if have < needed else []
        warn = [f"{have:g} {unit} < limits.{key} = {asked:g} {unit}: PX4 may clip the "
                "companion's corrections"] if have < asked else []
        lines.append(judged(f"px4.{name}", fail, warn,
                           f"{have:g} {unit} ≥ limits.{key} = {asked:g} {unit}"))
    return lines


def _gf_action_line(action: float | None) -> Line:
    if action is None:
        return _missing("GF_ACTION")
    a = int(action)
    words = f"{a} ({GF_ACTIONS.get(a, '?')})"
    if a in GF_SAFE:
        return Line("px4.GF_ACTION", Verdict.PASS, f"{words}: PX4 stops a fence breach itself")
    return Line("px4.GF_ACTION", Verdict.WARN, f"{words}: a breach with a dead companion "
                "would not be stopped safely (use 2 hold, 3 return or 5 land)")


def fence_lines(cfg: SwarmConfig, drone_id: int, facts: PreflightFacts) -> list[Line]:
    f = facts.fence
    if f is None:
        return []
    if f.uploaded is None:
        return [Line("px4.geofence", Verdict.FAIL, f"not uploaded, PX4 cannot enforce it: "
                     f"{f.error}")]
    text = "uploaded: " + describe_fence(f.uploaded)
    return [judged("px4.geofence", [], [f"{text}; {f.error}"] if f.error else [], text)]


def describe_fence(g: Geofence) -> str:
    circle = ("no circle (no GPS global origin)" if g.centre is None else
              f"circle {g.radius_m:g} m around {g.centre.lat_deg:.7f}, {g.centre.lon_deg:.7f}")
    ceiling = ("" if g.max_above_home_m is None
               else f", ceiling {g.max_above_home_m:.1f} m above home (GF_MAX_VER_DIST)")
    return circle + ceiling
