"""One swarm flight on the multirotor model, measured from the SITL's ground truth, for
``python -m bench fidelity|setpoints|safety`` (:mod:`bench.airframe_parts`).

A flight: the bundled SITL (``--model multirotor``, the sensing, wind and ``[airframe]`` table
asked for, truth logged at 50 Hz) and one ``companion run`` per vehicle on ports in 29000-29999;
take off, join, ``formation_s`` of formation (``faults`` happen during it), land. Measured:

* **tracking RMSE per drone and axis** of the *true* position (the truth log, interpolated to
  each flight-log row) against the companion's reference ``x_d`` over the ``formation_s``
  window after the last drone reached formation (formation rows only);
* **phase gaps** to the leading neighbour over that window (mean, σ, min, max);
* **spacing error**: the median over the window of the worst relative gap error;
* **closest approach**: the SITL's ``min_separation_flying_m`` (a flying vehicle to any
  other, the whole flight, truth);
* **leaving**: each drone's time in ``leaving`` after the land command, and how many timed out
  (:data:`companion.drone.leaving.LEAVE_TIMEOUT_S`).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

UDP_BASE, ZENOH_BASE = 29000, 29500  # this bench's ports (29000-29999)
JOIN_TIMEOUT_S, LAND_TIMEOUT_S = 150.0, 150.0
TRUTH_HZ = 50.0
RUNS = Path("runs/bench/airframe")
OVERHEAD_M = 1.0  # another vehicle this close sideways and above: this one is in its wake
TWO_PI = 2.0 * math.pi

Action = tuple[float, Callable[[Any], None]]  # (s after all in formation, what to do to the run)


def swarm_toml(drones: int, control: dict[str, str], curve: str, extra: str = "") -> str:
    ctl = "".join(f'{k} = "{v}"\n' for k, v in control.items())
    return (f'[swarm]\nname = "af{uuid.uuid4().hex[:8]}"\ndrones = {list(range(1, drones + 1))}\n'
            f"{curve}[control]\n{ctl}[zenoh]\nport_base = {ZENOH_BASE}\n"
            f"[flight]\nshutdown_timeout_s = 60.0\n{extra}")


def sitl_toml(airframe: dict[str, float | bool]) -> str:
    return "[airframe]\n" + "".join(
        f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v)}\n"
        for k, v in airframe.items())


def kill_companion(drone: int) -> Callable[[Any], None]:
    def act(run: Any) -> None:
        run.procs[drone].send_signal(signal.SIGKILL)
    return act


def fly(tag: str, drones: int, control: dict[str, str], sitl_args: list[str],
        airframe: dict[str, float | bool], formation_s: float, curve: str,
        actions: tuple[Action, ...] = (), extra: str = "") -> dict[str, Any]:
    """One flight (module docstring); the figures, or ``error`` and what was measured. Its
    configs, logs and truth stay in ``runs/bench/airframe/<tag>/`` (:func:`measure` again)."""
    from companion.flight.machine import State
    from companion.ground.rehearsal import SwarmRun

    out: dict[str, Any] = {"drones": drones, "control": control, "sitl_args": sitl_args,
                           "airframe": airframe, "formation_s": formation_s}
    truth_t0_unix = t_form = t_end = 0.0
    work = RUNS / tag
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    cfg = work / "swarm.toml"
    cfg.write_text(swarm_toml(drones, control, curve, extra), encoding="utf-8")
    (work / "sitl.toml").write_text(sitl_toml(airframe), encoding="utf-8")
    run = SwarmRun(cfg, drones, work / "run", base_port=UDP_BASE, sitl_args=[
        "--config", str(work / "sitl.toml"), "--model", "multirotor", "--truth-hz",
        f"{TRUTH_HZ:g}", *sitl_args])
    t0 = time.monotonic()
    try:
        run.start()
        assert run.sitl is not None
        # the truth log's clock (s since the SITL's ready line) on the flight logs' (unix)
        truth_t0_unix = run.sitl.ready_monotonic + time.time() - time.monotonic()
        out["formed"] = run.wait_until(lambda: run.all_in(State.FORMATION), JOIN_TIMEOUT_S)
        out["join_s"] = round(time.monotonic() - t0, 1)
        t_form = time.time()
        _act(run, actions, formation_s)
        t_end = time.time()
        t_land = time.monotonic()
        run.command("land")
        codes = run.wait_exit(LAND_TIMEOUT_S)
        out["land_s"] = round(time.monotonic() - t_land, 1)
        out["exit_codes"] = {str(k): v for k, v in codes.items()}
    finally:
        run.stop()
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["min_separation_flying_m"] = run.sitl_exit.get("min_separation_flying_m")
    times = {"truth_t0_unix": truth_t0_unix, "t_form": t_form, "t_end": t_end}
    (work / "times.json").write_text(json.dumps(times), encoding="utf-8")
    try:
        out.update(measure(run.log_dir, work / "run" / "truth.csv", **times))
    except Exception as exc:  # a flight that did not form has little to measure
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


def _act(run: Any, actions: tuple[Action, ...], formation_s: float) -> None:
    t0 = time.monotonic()
    for at_s, act in sorted(actions, key=lambda a: a[0]):
        time.sleep(max(0.0, t0 + at_s - time.monotonic()))
        act(run)
    time.sleep(max(0.0, t0 + formation_s - time.monotonic()))


def read_truth(path: Path) -> dict[int, np.ndarray]:
    """Per sysid, rows of (t_s, n, e, d, landed) from the truth CSV."""
    rows: dict[int, list[tuple[float, ...]]] = {}
    with path.open(encoding="utf-8") as f:
        for r in csv.DictReader(line for line in f if not line.startswith("#")):
            rows.setdefault(int(r["sysid"]), []).append(
                (float(r["t_s"]), float(r["n_m"]), float(r["e_m"]), float(r["d_m"]),
                 float(r["landed"])))
    return {k: np.array(v) for k, v in rows.items()}


def overhead_split(tt: np.ndarray, tr: np.ndarray, truth: dict[int, np.ndarray], me: int,
                   err: np.ndarray) -> dict[str, float | None]:
    """The 3D tracking error's RMS while another vehicle is overhead (within
    :data:`OVERHEAD_M` sideways, above) and while none is, and the share of time overhead:
    the paper's spikes where one drone flew over another."""
    mine = np.stack([np.interp(tt, tr[:, 0], tr[:, k]) for k in (1, 2, 3)], axis=1)
    over = np.zeros(len(tt), bool)
    for k, other in truth.items():
        if k == me:
            continue
        o = np.stack([np.interp(tt, other[:, 0], other[:, j]) for j in (1, 2, 3)], axis=1)
        over |= (np.hypot(*(o[:, :2] - mine[:, :2]).T) < OVERHEAD_M) & (o[:, 2] < mine[:, 2])
    e2 = np.sum(err ** 2, axis=0)
    return {"share": float(over.mean()),
            "rms_under_m": float(np.sqrt(e2[over].mean())) if over.any() else None,
            "rms_clear_m": float(np.sqrt(e2[~over].mean())) if (~over).any() else None}


def closest_between_m(truth: dict[int, np.ndarray], t0_s: float, t1_s: float) -> float | None:
    """Closest approach in [t0_s, t1_s) of the truth log between a flying vehicle and any other
    (as tests/swarm_fixtures.closest_flying_m), on the rows every vehicle logged at once."""
    keys = sorted(truth)
    n = min(len(truth[k]) for k in keys)
    a = np.stack([truth[k][:n] for k in keys])  # (vehicles, rows, 5)
    m = (a[0, :, 0] >= t0_s) & (a[0, :, 0] < t1_s)
    best = math.inf
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            flying = (a[i, m, 4] == 0) | (a[j, m, 4] == 0)
            if flying.any():
                d = np.linalg.norm(a[i, m, 1:4] - a[j, m, 1:4], axis=1)[flying]
                best = min(best, float(d.min()))
    return best if math.isfinite(best) else None


def measure(log_dir: Path, truth_csv: Path, truth_t0_unix: float, t_form: float,
            t_end: float) -> dict[str, Any]:
    from companion.analysis.summary import spacing_series, summarize, time_zero
    from companion.drone.leaving import LEAVE_TIMEOUT_S
    from companion.logs.reading import read_flight_logs

    log = read_flight_logs(log_dir)
    c = log.columns
    truth = read_truth(truth_csv)
    win = (c["state"] == "formation") & (c["t_s"] >= t_form) & (c["t_s"] <= t_end)
    rmse, rmse_est, gaps, leave, under = {}, {}, {}, {}, {}
    for agent in log.agent_ids():
        m = win & (c["id"] == agent)
        if m.sum() < 10:
            continue
        tt = c["t_s"][m] - truth_t0_unix
        tr = truth[int(agent)]
        err = [np.interp(tt, tr[:, 0], tr[:, k + 1]) - c[f"{ax}d_m"][m]
               for k, ax in enumerate("xyz")]
        rmse[str(agent)] = {ax: float(np.sqrt(np.mean(e ** 2)))
                            for ax, e in zip("xyz", err, strict=True)}
        under[str(agent)] = overhead_split(tt, tr, truth, int(agent), np.stack(err))
        rmse_est[str(agent)] = {ax: float(np.sqrt(np.mean((c[f"{ax}_m"][m] - c[f"{ax}d_m"][m])
                                                          ** 2))) for ax in "xyz"}
        g = (c["lead_phase_rad"][m] - c["phase_rad"][m]) % TWO_PI
        g = g[np.isfinite(g)]
        gaps[str(agent)] = {"mean": float(g.mean()), "std": float(g.std()),
                            "min": float(g.min()), "max": float(g.max())}
        lv = c["t_s"][(c["id"] == agent) & (c["state"] == "leaving")]
        leave[str(agent)] = float(lv.max() - lv.min()) if len(lv) else 0.0
    series = spacing_series(log)
    spacing = None
    if series is not None:
        t_unix = time_zero(log) + series.t_s
        inside = (t_unix >= t_form) & (t_unix <= t_end)
        if inside.any():
            spacing = 100.0 * float(np.median(series.error_frac[inside]))
    s = summarize(log)
    tf, te = t_form - truth_t0_unix, t_end - truth_t0_unix
    return {"closest_m": {"join": closest_between_m(truth, 0.0, tf), "formation":
                          closest_between_m(truth, tf, te), "landing":
                          closest_between_m(truth, te, math.inf)},
            "rmse_truth_m": rmse, "under_another": under, "rmse_estimate_m": rmse_est,
            "phase_gap_rad": gaps,
            "spacing_error_median_pct": spacing, "final_spacing_error_pct":
            s.final_spacing_error_pct, "time_to_spacing_5pct_s": s.time_to_spacing_5pct_s,
            "leaving_s": leave, "leave_timeouts": sum(
                v >= LEAVE_TIMEOUT_S - 1.0 for v in leave.values())}


def remeasure(tag: str) -> dict[str, Any]:
    """:func:`measure` again on the flight kept in ``runs/bench/airframe/<tag>/``."""
    work = RUNS / tag
    times = json.loads((work / "times.json").read_text(encoding="utf-8"))
    return measure(work / "run" / "logs", work / "run" / "truth.csv", **times)
