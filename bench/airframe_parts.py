"""The airframe's proof (docs/airframe.md): ``python -m bench fidelity``, ``setpoints`` and
``safety``, each flying :func:`bench.airframe_flights.fly` on ``--model multirotor``.

* ``fidelity``: the paper's experiment — 3 drones, the dumbbell (r_d = 1.5 m, φ̇_d = 0.2 rad/s,
  k_φ = 2), motion capture, light turbulence (σ_w = 0.3 m/s, no steady wind) and downwash,
  acceleration setpoints (the QDrones' low-level input), 40 s of formation — once with
  ``control.feedforward = "paper"`` and once with ``"exact"``; beside the paper's Table I.
* ``setpoints``: field conditions — 5 drones on the dumbbell, RTK, 5 m/s wind with its
  turbulence (σ_w = 0.5 m/s), hover-thrust estimates off by σ = 5 %, 30 s of formation — once
  per ``control.setpoint`` kind.
* ``safety``: 10 drones (a circle, 2.5 m apart) in the same field conditions on ``pva``
  setpoints, the kind for a real airframe (docs/airframe.md; on acceleration ones the SIH
  quad cannot hold its place in this wind: its drag is more than ``limits.accel_max_m_s2``):
  the join, a MAVLink cut (3 s), a telemetry stop (3 s), a killed companion, the landing;
  the closest approach from the SITL's truth, against 1 m.

``--case NAME`` (repeatable) flies only those cases of a part (one run of a few minutes each).
"""

from __future__ import annotations

from typing import Any

from bench.airframe_flights import fly, kill_companion
from bench.measure import Row, fmt

#: Table I of the paper: RMSE (m) between desired and real x, y, z of its three drones
PAPER_RMSE_M = {"1": (0.093, 0.110, 0.101), "2": (0.120, 0.109, 0.096),
                "3": (0.110, 0.120, 0.113)}
DUMBBELL = '[curve]\ntype = "dumbbell"\nradius_m = 1.5\ncentre_ned_m = [0.0, 0.0, -5.0]\n'
SEED = "26"
FIDELITY = {"paper": "paper", "exact": "exact"}
SETPOINT_KINDS = ("acceleration", "velocity", "pva")
FIELD_ARGS = ["--sensing", "rtk", "--wind", "5", "--seed", SEED]
FIELD_AIRFRAME: dict[str, float | bool] = {"hover_thrust_error": 0.05}
MIN_SEPARATION_M = 1.0
SAFETY_DRONES = 10
#: SITL faults of the safety flight, s after the fleet is ready (the join takes 40-60 s)
SAFETY_FAULTS = ("vehicle=7 at=90 link=cut for=3", "vehicle=5 at=105 telemetry=stop for=3")
SAFETY_KILL_S = 60.0  # drone 3's companion killed, s after everyone is in formation
SAFETY_FORMATION_S = 70.0  # then the land command


def fly_fidelity(feedforward: str) -> dict[str, Any]:
    return fly(f"fidelity-{feedforward}", 3,
               {"feedforward": feedforward, "setpoint": "acceleration"},
               ["--sensing", "mocap", "--seed", SEED], {"gust_m_s": 0.3, "downwash": True},
               40.0, DUMBBELL)


def fly_setpoint(kind: str) -> dict[str, Any]:
    return fly(f"setpoints-{kind}", 5, {"setpoint": kind}, FIELD_ARGS, FIELD_AIRFRAME, 30.0,
               DUMBBELL)


def fly_safety() -> dict[str, Any]:
    r = 2.5 * SAFETY_DRONES / 6.283185307179586
    curve = f'[curve]\ntype = "circle"\nradius_m = {r:.3f}\ncentre_ned_m = [0.0, 0.0, -5.0]\n'
    args = [*FIELD_ARGS, *(a for f in SAFETY_FAULTS for a in ("--fault", f))]
    return fly("safety", SAFETY_DRONES, {"setpoint": "pva"}, args, FIELD_AIRFRAME,
               SAFETY_FORMATION_S, curve,
               actions=((SAFETY_KILL_S, kill_companion(3)),))


def _rmse_cells(f: dict[str, Any], drone: str) -> str:
    r = (f.get("rmse_truth_m") or {}).get(drone)
    return "—" if r is None else " ".join(fmt(r[a], 3) for a in "xyz")


def flight_rows(part: str, tag: str, f: dict[str, Any]) -> list[Row]:
    """Rows of one flight: per-drone RMSE (x y z, m, truth), gaps, spacing, leaving, closest."""
    if "error" in f:
        return [Row(part, f"{tag}: FAILED", str(f["error"])[:100])]
    rows = [Row(part, f"{tag}: formed (all in formation)", f"after {fmt(f.get('join_s'), 0, ' s')}"
                if f.get("formed") else "NOT within 150 s (the figures: drones that reached it)",
                "formed", bool(f.get("formed")))]
    rows += [Row(part, f"{tag}: RMSE x y z, drone {d} (truth)", _rmse_cells(f, d))
             for d in sorted(f.get("rmse_truth_m", {}), key=int)]
    under = [u for u in (f.get("under_another") or {}).values() if u["rms_under_m"]]
    if under:
        rows.append(Row(part, f"{tag}: 3D error with a drone overhead / clear", ", ".join(
            f"{fmt(u['rms_under_m'], 3)} / {fmt(u['rms_clear_m'], 3)} m "
            f"({100 * u['share']:.0f} %)" for u in under)))
    gaps = f.get("phase_gap_rad") or {}
    if gaps:
        lo, hi = min(g["min"] for g in gaps.values()), max(g["max"] for g in gaps.values())
        sd = max(g["std"] for g in gaps.values())
        rows.append(Row(part, f"{tag}: phase gaps", f"{fmt(lo, 3)}..{fmt(hi, 3)} rad, "
                        f"σ ≤ {fmt(sd, 3)} (2π/N = {6.283185307179586 / f['drones']:.3f})"))
    rows.append(Row(part, f"{tag}: spacing error (median in formation)",
                    fmt(f.get("spacing_error_median_pct"), 1, " %")))
    lv = f.get("leaving_s") or {}
    rows.append(Row(part, f"{tag}: leaving, longest (timeouts)",
                    f"{fmt(max(lv.values(), default=None), 1, ' s')} "
                    f"({f.get('leave_timeouts')})", "no timeout", f.get("leave_timeouts") == 0))
    ph = f.get("closest_m") or {}
    rows.append(Row(part, f"{tag}: closest approach by phase (truth)", ", ".join(
        f"{k} {fmt(v, 2, ' m')}" for k, v in ph.items())))
    sep = f.get("min_separation_flying_m")
    rows.append(Row(part, f"{tag}: closest approach (truth, whole flight)", fmt(sep, 2, " m"),
                    f"≥ {MIN_SEPARATION_M:g} m", None if sep is None else
                    sep >= MIN_SEPARATION_M))
    return rows


def _cases(names: tuple[str, ...], only: list[str] | None) -> tuple[str, ...]:
    return tuple(n for n in names if not only or n in only)


def run_fidelity(quick: bool, only: list[str] | None = None) -> tuple[dict[str, Any], list[Row]]:
    data: dict[str, Any] = {"paper_rmse_m": PAPER_RMSE_M}
    rows = [Row("fidelity", f"paper Table I: RMSE x y z, drone {d}",
                " ".join(f"{v:.3f}" for v in r)) for d, r in PAPER_RMSE_M.items()]
    for name in _cases(tuple(FIDELITY), only):
        f = fake_flight(3) if quick else fly_fidelity(FIDELITY[name])
        data[name] = f
        rows += flight_rows("fidelity", f'feedforward "{name}"', f)
    return data, rows


def run_setpoints(quick: bool, only: list[str] | None = None
                  ) -> tuple[dict[str, Any], list[Row]]:
    data: dict[str, Any] = {}
    rows: list[Row] = []
    for kind in _cases(SETPOINT_KINDS, only):
        f = fake_flight(5) if quick else fly_setpoint(kind)
        data[kind] = f
        rows += flight_rows("setpoints", kind, f)
    return data, rows


def run_safety(quick: bool, only: list[str] | None = None) -> tuple[dict[str, Any], list[Row]]:
    f = fake_flight(SAFETY_DRONES) if quick else fly_safety()
    return {"flight": f, "faults": list(SAFETY_FAULTS), "kill_after_formed_s": SAFETY_KILL_S
            }, flight_rows("safety", f"{SAFETY_DRONES} drones, faults", f)


def fake_flight(drones: int) -> dict[str, Any]:
    """A made-up flight with every key :func:`fly` fills (``--quick``)."""
    ids = [str(i) for i in range(1, drones + 1)]
    g = 6.283185307179586 / drones
    return {"drones": drones, "formed": True, "join_s": 30.0, "land_s": 40.0,
            "min_separation_flying_m": 1.5,
            "rmse_truth_m": {i: {"x": 0.1, "y": 0.1, "z": 0.1} for i in ids},
            "rmse_estimate_m": {i: {"x": 0.1, "y": 0.1, "z": 0.1} for i in ids},
            "under_another": {i: {"share": 0.1, "rms_under_m": 0.2, "rms_clear_m": 0.1}
                              for i in ids},
            "phase_gap_rad": {i: {"mean": g, "std": 0.01, "min": g - 0.02, "max": g + 0.02}
                              for i in ids},
            "spacing_error_median_pct": 1.0, "leaving_s": dict.fromkeys(ids, 20.0),
            "leave_timeouts": 0, "closest_m": {"join": 1.5, "formation": 1.6, "landing": 1.5}}
