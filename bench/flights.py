"""Real-stack flights for ``python -m bench loop|cost|scale``: the bundled SITL and N companion
processes (:class:`companion.ground.rehearsal.SwarmRun`), or N bare MAVSDK baselines, on loopback
ports in 23000-25999.

A swarm flight: take off, join a circle sized so that neighbours are 2.5 m apart on it, and
once every drone is in formation sample each companion's CPU (``/proc/<pid>/stat``, % of one
core) and resident memory over a window; then wait (up to a cap) for the spacing to settle
within 5 %, land, and read the flight logs (latency, missed deadlines, convergence) and the
SITL's exit summary (setpoint intervals as the vehicles saw them; the ground-truth separation
over the whole flight, take-off and joining included, beside the formation's from the logs).
Results are cached per (drones, rate), so ``bench all`` flies each swarm once.
"""

from __future__ import annotations

import contextlib
import math
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.measure import cpu_s, rss_mb, tcp_base, udp_base, wait_quiet

if TYPE_CHECKING:
    from companion.ground.rehearsal import SwarmRun

SPACING_M = 2.5  # arc length between neighbours on the circle (1 m apart even at 50 % error)
SETTLE_S = 3.0  # after everyone is in formation, before sampling
CENTRE_UP_M = 5.0  # the circle's height, m
PHASE_RATE_RAD_S = 0.2  # the paper's φ̇_d (configs/sitl.toml)
#: the drones' speed along a circle of more than 10, m/s: the 10-drone circle's at the paper's
#: phase rate (0.2 rad/s × 3.98 m), so a larger swarm asks no more of each vehicle
SPEED_M_S = PHASE_RATE_RAD_S * SPACING_M * 10 / (2.0 * math.pi)
_cache: dict[tuple[int, float, float, str, str], dict[str, Any]] = {}



def circle_radius_m(drones: int) -> float:
    return max(2.0, SPACING_M * drones / (2.0 * math.pi))


def formation_timeout_s(drones: int) -> float:
    """How long a bench flight waits for every drone to reach formation (the join's layers
    climb one drone at a time)."""
    return 60.0 + 3.0 * drones


def phase_rate_rad_s(drones: int) -> float:
    """The paper's phase rate, slowed on a larger circle to fly it at :data:`SPEED_M_S`."""
    return min(PHASE_RATE_RAD_S, SPEED_M_S / circle_radius_m(drones))


def theory_consensus_s(e0_frac: float, rate_per_s: float | None, within: float = 0.05
                       ) -> float | None:
    """Time for a spacing error ``e0_frac`` to decay to ``within`` at the theoretical rate."""
    if rate_per_s is None or rate_per_s <= 0 or not math.isfinite(e0_frac):
        return None
    return max(0.0, math.log(max(e0_frac, within) / within) / rate_per_s)


def from_all_in_formation(log: Any, series: Any, t5_s: float | None,
                          rate_per_s: float | None) -> dict[str, float | None]:
    """The consensus timed from when the last drone reached formation, not from the first
    ring row: the deconflicted join's legs (the formation holds while anyone is on them) took
    29 of the 29.2 s that N = 10 needed to 5 %, and its first bin's error (212–650 %, drones
    still at their take-off phases) set the theory it was held to.

    ``t5_s`` and ``rate_per_s`` are the summary's time to 5 % (from the first ring row) and
    theoretical decay rate. ``all_in_formation_s``: that moment, s after the first ring row;
    ``spacing_error_at_formation_pct``: the spacing error in the first bin from then;
    ``time_to_5pct_after_formation_s``: from then until the error stays within 5 % (0 if it
    already does), ``None`` if it never does or a drone never reached formation;
    ``theory_time_after_formation_s``: the theory's time from that error."""
    from companion.analysis.summary import time_zero

    out: dict[str, float | None] = dict.fromkeys(
        ("all_in_formation_s", "spacing_error_at_formation_pct",
         "time_to_5pct_after_formation_s", "theory_time_after_formation_s"))
    c = log.columns
    form, ids = c["state"] == "formation", c["id"]
    agents = np.unique(ids)
    if series is None or not len(series.t_s) or len(np.unique(ids[form])) < len(agents):
        return out  # (a drone that never reached formation)
    t_all = max(float(c["t_s"][form & (ids == i)].min()) for i in agents) - time_zero(log)
    k = min(int(np.searchsorted(series.t_s, t_all - 1e-9)), len(series.t_s) - 1)
    err = float(series.error_frac[k])
    out.update(all_in_formation_s=round(t_all, 2), spacing_error_at_formation_pct=100.0 * err,
               time_to_5pct_after_formation_s=None if t5_s is None else max(0.0, t5_s - t_all),
               theory_time_after_formation_s=theory_consensus_s(err, rate_per_s))
    return out


def missed_deadlines(t_s: np.ndarray, ids: np.ndarray, period_s: float) -> tuple[int, int]:
    """(late ticks, ticks): a tick is late when it comes more than half a period after its
    deadline, i.e. > 1.5 periods after the previous row of the same drone."""
    late = total = 0
    for i in np.unique(ids):
        t = np.sort(t_s[ids == i])
        if len(t) < 2:
            continue
        gaps = np.diff(t)
        late += int(np.sum(gaps > 1.5 * period_s))
        total += len(gaps)
    return late, total


def ceiling_m(drones: int) -> float:
    """A ceiling under which the deconflicted join's layers fit (preflight ``config.join``):
    30 m (the default) up to 16 drones, higher beyond."""
    from companion.drone.joining import layers_top_m
    from companion.drone.leaving import CEILING_MARGIN_M

    return max(30.0, math.ceil(layers_top_m(drones, CENTRE_UP_M) + CEILING_MARGIN_M))


def write_config(path: Path, drones: int, rate_hz: float, zenoh_base: int,
                 topology: str = "mesh") -> Path:
    r = circle_radius_m(drones)
    path.write_text(
        f'[swarm]\nname = "b{uuid.uuid4().hex[:8]}"\ndrones = {list(range(1, drones + 1))}\n'
        f'[curve]\ntype = "circle"\nradius_m = {r:.3f}\n'
        f"centre_ned_m = [0.0, 0.0, {-CENTRE_UP_M:g}]\n"
        f"[control]\nrate_hz = {rate_hz:g}\nphase_rate_rad_s = {phase_rate_rad_s(drones):.4f}\n"
        f"[limits]\ngeofence_max_altitude_m = {ceiling_m(drones):g}\n"
        f'[zenoh]\nport_base = {zenoh_base}\ntopology = "{topology}"\n', encoding="utf-8")
    return path


def _spacing_error_pct(run: Any) -> float | None:
    from companion.ground.status_table import swarm_rows

    rows = swarm_rows(run.watcher.roster_received(), run.watcher.live_ids(), time.monotonic())
    errs = [r.spacing_error_pct for r in rows if r.spacing_error_pct is not None]
    return max(errs) if len(errs) == run.drones else None


def _sample(pids: list[int], seconds: float) -> tuple[list[float], list[float]]:
    """CPU % of one core of each process over ``seconds``, and its peak RSS (MB)."""
    c0, t0 = [cpu_s(p) for p in pids], time.monotonic()
    peak = [rss_mb(p) for p in pids]
    end = t0 + seconds
    while time.monotonic() < end:
        time.sleep(min(1.0, max(0.0, end - time.monotonic())))
        peak = [max(a, rss_mb(p)) for a, p in zip(peak, pids, strict=True)]
    c1, t1 = [cpu_s(p) for p in pids], time.monotonic()
    return [100.0 * (b - a) / (t1 - t0) for a, b in zip(c0, c1, strict=True)], peak


def fly_swarm(drones: int, rate_hz: float, measure_s: float = 20.0,
              converge_cap_s: float = 0.0, topology: str = "mesh", model: str = "point"
              ) -> dict[str, Any]:
    """One swarm flight (cached); ``converge_cap_s`` > 0 waits that long at most for 5 %;
    ``topology``: the loopback recipe's (``router``: the companions are clients of one
    ``companion router``, whose CPU is sampled too); ``model``: the SITL's (``sitl --model``)."""
    key = (drones, rate_hz, converge_cap_s, topology, model)
    if key not in _cache:
        _cache[key] = _fly_swarm(drones, rate_hz, measure_s, converge_cap_s, topology, model)
    return _cache[key]


def _wait_settled(run: SwarmRun, cap_s: float) -> None:
    """Until the spacing error has stayed within 5 % for 3 s, or ``cap_s`` has passed."""
    settled_since: float | None = None
    end = time.monotonic() + cap_s
    while time.monotonic() < end:
        err = _spacing_error_pct(run)
        if err is not None and err <= 5.0:
            settled_since = settled_since or time.monotonic()
            if time.monotonic() - settled_since >= 3.0:
                return
        else:
            settled_since = None
        time.sleep(0.5)


def _in_formation(run: SwarmRun, measure_s: float) -> dict[str, Any]:
    """After :data:`SETTLE_S`, the companions', the SITL's and the routers' CPU and memory."""
    time.sleep(SETTLE_S)
    assert run.sitl is not None
    n = len(run.procs)
    routers = [p.pid for p in run.routers.values()]
    cpu, rss = _sample([*(p.pid for p in run.procs.values()), run.sitl.pid, *routers],
                       measure_s)
    return {"companion_cpu_pct": cpu[:n], "companion_rss_mb": rss[:n], "sitl_cpu_pct": cpu[n],
            "sitl_rss_mb": rss[n], "router_cpu_pct": sum(cpu[n + 1:]) if routers else None}


def _fly_swarm(drones: int, rate_hz: float, measure_s: float,
               converge_cap_s: float, topology: str, model: str) -> dict[str, Any]:
    from companion.analysis.summary import min_separation_m, spacing_series, summarize
    from companion.flight.machine import State
    from companion.ground.rehearsal import SwarmRun
    from companion.logs.reading import read_flight_logs

    out: dict[str, Any] = {"drones": drones, "rate_hz": rate_hz, "topology": topology,
                           "model": model, "radius_m": round(circle_radius_m(drones), 3)}
    out["quiet_wait_s"], out["idle_before"] = wait_quiet()  # the last flight's processes gone
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        work = Path(tmp)
        cfg = write_config(work / "swarm.toml", drones, rate_hz, tcp_base(max(drones, 16) + 1),
                           topology)
        run = SwarmRun(cfg, drones, work / "run", base_port=udp_base(drones),
                       sitl_args=["--model", model])
        t_start = time.monotonic()
        try:
            run.start()
            formed = run.wait_until(lambda: run.all_in(State.FORMATION),
                                    formation_timeout_s(drones))
            out["formed"] = formed
            if not formed:  # who was where, and the last words of any companion that exited
                out["progress"] = run.progress_line()
            out["join_s"] = round(time.monotonic() - t_start, 1)
            if formed:
                out.update(_in_formation(run, measure_s))
                _wait_settled(run, converge_cap_s)
            run.command("land")
            run.wait_exit(60.0)
        finally:
            run.stop()
        out["wall_s"] = round(time.monotonic() - t_start, 1)
        try:
            log = read_flight_logs(run.log_dir)
        except Exception as exc:
            out["error"] = f"no flight logs: {exc}"
            return out
    s = summarize(log)
    c = log.columns
    form = c["state"] == "formation"
    late, ticks = missed_deadlines(c["t_s"][form], c["id"][form], 1.0 / rate_hz)
    series = spacing_series(log)
    e0 = float(series.error_frac[0]) if series is not None and len(series.error_frac) else math.nan
    t_theory = theory_consensus_s(e0, s.decay_rate_theory_per_s)
    formed_at = from_all_in_formation(log, series, s.time_to_spacing_5pct_s,
                                      s.decay_rate_theory_per_s)
    sitl = run.sitl_exit
    out.update(
        latency_ms_median=s.latency_ms_median, latency_ms_p99=s.latency_ms_p99,
        missed_deadlines=late, ticks=ticks, missed_pct=100.0 * late / ticks if ticks else None,
        setpoint_interval_ms=sitl.get("setpoint_interval_ms"),
        min_separation_m=min_separation_m(log.select(form)) if form.any() else None,
        min_separation_flying_m=sitl.get("min_separation_flying_m"),
        time_to_spacing_5pct_s=s.time_to_spacing_5pct_s, initial_spacing_error_pct=100.0 * e0,
        theory_time_to_5pct_s=t_theory, **formed_at,
        decay_rate_measured_per_s=s.decay_rate_measured_per_s,
        decay_rate_theory_per_s=s.decay_rate_theory_per_s,
        final_spacing_error_pct=s.final_spacing_error_pct)
    return out


def fly_baselines(count: int, rate_hz: float, measure_s: float = 20.0,
                  floor: bool = False, topology: str = "mesh") -> dict[str, Any]:
    """``count`` bare MAVSDK baselines (:mod:`bench.baseline_mavsdk`) on one SITL fleet: their
    CPU % of one core and resident memory while all stream, as :func:`fly_swarm` samples them.
    ``floor``: each also carries the companion's Zenoh traffic (its ``--zenoh-base``), in one
    ring of ``count``; ``topology = "router"``: as clients of one ``companion router`` (its CPU
    in ``router_cpu_pct``)."""
    from swarm_sitl.process import SitlProcess

    key = (-count, rate_hz, 1.0 if floor else 0.0, topology if floor else "", "point")
    if key in _cache:
        return _cache[key]
    script = str(Path(__file__).with_name("baseline_mavsdk.py"))
    base = udp_base(count)
    link: list[str] = []
    zenoh_base = tcp_base(max(count, 16) + 1)
    if floor:
        link = ["--zenoh-base", str(zenoh_base), "--drones", str(count), "--topology", topology]
    procs: list[subprocess.Popen[str]] = []
    out: dict[str, Any] = {"processes": count, "rate_hz": rate_hz, "floor": floor,
                           "topology": topology if floor else None}
    out["quiet_wait_s"], out["idle_before"] = wait_quiet()
    with SitlProcess(count=count, base_port=base, gcs_port=0) as sitl, \
            _floor_router(zenoh_base if floor and topology == "router" else None) as router:
        try:
            for i in range(1, count + 1):
                procs.append(subprocess.Popen(
                    [sys.executable, script, "--url", sitl.url(i), "--rate", f"{rate_hz:g}",
                     "--seconds", f"{measure_s + SETTLE_S + 5.0:g}",
                     *([*link, "--id", str(i)] if floor else [])],
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
            for p in procs:  # each prints one line once offboard
                assert p.stdout is not None
                line = p.stdout.readline()
                if "streaming" not in line:
                    out["error"] = f"a baseline did not stream: {line.strip()!r}"
                    return out
            time.sleep(SETTLE_S)
            cpu, rss = _sample([*(p.pid for p in procs), sitl.pid,
                                *([router.pid] if router else [])], measure_s)
            out.update(cpu_pct=cpu[:count], rss_mb=rss[:count], sitl_cpu_pct=cpu[count],
                       router_cpu_pct=cpu[count + 1] if router else None)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    _cache[key] = out
    return out


@contextlib.contextmanager
def _floor_router(port_base: int | None) -> Iterator[subprocess.Popen[str] | None]:
    """``companion router`` for the floor's swarm (``bench-floor``) on ``port_base + 0``, up
    until the block ends (``None``: no router)."""
    if port_base is None:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="bench-router-") as tmp:
        cfg = Path(tmp) / "floor.toml"
        cfg.write_text(f'[swarm]\nname = "bench-floor"\n[zenoh]\nport_base = {port_base}\n'
                       'topology = "router"\n', encoding="utf-8")
        p = subprocess.Popen([sys.executable, "-m", "companion", "router", "--config", str(cfg)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            assert p.stdout is not None
            line = p.stdout.readline()
            if not line.startswith("router: ready"):
                raise RuntimeError(f"the floor's router did not start: {line.strip()!r}")
            yield p
        finally:
            p.terminate()
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def median(values: list[float] | None) -> float:
    return statistics.median(values) if values else math.nan
