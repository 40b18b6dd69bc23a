"""The real-stack parts: ``loop`` (control loop at 50 and 100 Hz), ``cost`` (CPU and memory of
a companion beside the bare MAVSDK baseline) and ``scale`` (the largest swarm that flies in
real time). Each part is ``run(quick) -> (results, rows)``; ``quick`` flies nothing and only
checks the figures' shaping (:func:`loop_rows` …) on a made-up flight."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

from bench.flights import fly_baselines, fly_swarm, median
from bench.measure import Row, fmt

LOOP_DRONES = 10
TARGET_LATENCY_MEDIAN_MS, TARGET_LATENCY_P99_MS = 0.5, 2.0
TARGET_MISSED_PCT = 1.0
TARGET_CPU_RATIO, TARGET_RSS_MB = 1.5, 60.0
#: issue 28: the companion within 15 % of its floor's CPU, within 15 MB of its memory
TARGET_FLOOR_CPU_RATIO, TARGET_OVER_FLOOR_MB = 1.15, 15.0
SCALE_NS = (10, 20, 30)
#: the loop's rate, then the large-swarm rate: a swarm that misses at one flies at the next
SCALE_RATES_HZ = (50.0, 20.0)
TARGET_SCALE_N = 30
TOPOLOGIES = ("mesh", "router")  # the loopback recipe's zenoh.topology
#: the swarm of TARGET_SCALE_N flown again on the SITL's rigid-body model (the real airframe),
#: through the router at the large-swarm rate: configs/sitl-30.toml's rehearsal
AIRFRAME_MODEL, AIRFRAME_TOPOLOGY, AIRFRAME_RATE_HZ = "multirotor", "router", SCALE_RATES_HZ[-1]
TARGET_CONSENSUS_RATIO = 1.5
MIN_SEPARATION_M = 1.0


def _cap_s(drones: int) -> float:
    """How long a scale flight waits for 5 %: 1.5× the theoretical time from 100 % + 10 s."""
    from bench.flights import theory_consensus_s
    from companion.analysis.summary import theory_decay_rate

    t = theory_consensus_s(1.0, theory_decay_rate(2.0, drones)) or 0.0
    return TARGET_CONSENSUS_RATIO * t + 10.0


def _le(v: float | None, limit: float) -> bool | None:
    return None if v is None or v != v else v <= limit


def loop_rows(rate_hz: float, f: dict[str, Any]) -> list[Row]:
    sp = f.get("setpoint_interval_ms") or {}
    n = f["drones"]
    tag = f"{rate_hz:g} Hz, {n} drones"
    return [
        Row("loop", f"sample→setpoint median ({tag})", fmt(f.get("latency_ms_median"), 2, " ms"),
            f"≤ {TARGET_LATENCY_MEDIAN_MS} ms", _le(f.get("latency_ms_median"),
                                                    TARGET_LATENCY_MEDIAN_MS)),
        Row("loop", f"sample→setpoint p99 ({tag})", fmt(f.get("latency_ms_p99"), 2, " ms"),
            f"≤ {TARGET_LATENCY_P99_MS} ms", _le(f.get("latency_ms_p99"), TARGET_LATENCY_P99_MS)),
        Row("loop", f"setpoint interval at the SITL ({tag})",
            f"median {fmt(sp.get('median'), 1)} ms, p99 {fmt(sp.get('p99'), 1)} ms, "
            f"σ {fmt(sp.get('std'), 2)} ms"),
        Row("loop", f"missed deadlines ({tag})", fmt(f.get("missed_pct"), 2, " %"),
            f"< {TARGET_MISSED_PCT} %", _le(f.get("missed_pct"), TARGET_MISSED_PCT)),
    ]


def run_loop(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    data: dict[str, Any] = {}
    rows: list[Row] = []
    for rate in (50.0, 100.0):
        f = _fake_flight(LOOP_DRONES, rate) if quick else (
            fly_swarm(LOOP_DRONES, rate, converge_cap_s=_cap_s(LOOP_DRONES)) if rate == 50.0
            else fly_swarm(LOOP_DRONES, rate))
        data[f"{rate:g}"] = f
        rows += loop_rows(rate, f)
    return data, rows


def cost_rows(f: dict[str, Any], b: dict[str, Any], fl: dict[str, Any]
              ) -> tuple[dict[str, Any], list[Row]]:
    """``f`` the companions' flight, ``b`` the bare MAVSDK baselines, ``fl`` the floor (the
    baseline plus the companion's Zenoh traffic: what the companion's own code adds to)."""
    comp, base = median(f.get("companion_cpu_pct")), median(b.get("cpu_pct"))
    floor = median(fl.get("cpu_pct"))
    ratio = comp / base if base and base == base else None
    floor_ratio = floor / base if base and base == base and floor == floor else None
    rss = median(f.get("companion_rss_mb"))
    to_floor = comp / floor if floor and floor == floor else None
    floor_rss = median(fl.get("rss_mb"))
    over_floor = rss - floor_rss if rss == rss and floor_rss == floor_rss else None
    data = {"drones": f["drones"], "rate_hz": f["rate_hz"],
            "companion_cpu_pct_median": comp, "companion_cpu_pct_max": max(
                f.get("companion_cpu_pct") or [float("nan")]),
            "companion_rss_mb_median": rss, "baseline_cpu_pct_median": base,
            "baseline_rss_mb_median": median(b.get("rss_mb")), "cpu_ratio": ratio,
            "floor_cpu_pct_median": floor, "floor_rss_mb_median": floor_rss,
            "floor_cpu_ratio": floor_ratio, "cpu_ratio_to_floor": to_floor,
            "rss_over_floor_mb": over_floor, "sitl_cpu_pct": f.get("sitl_cpu_pct")}
    tag = f"{f['drones']} drones at {f['rate_hz']:g} Hz"
    return data, [
        Row("cost", f"companion CPU, % of one core ({tag})", fmt(comp, 1, " %")),
        Row("cost", "bare MAVSDK baseline CPU (same run)", fmt(base, 1, " %")),
        Row("cost", "companion / baseline CPU", fmt(ratio, 2, "×"), f"≤ {TARGET_CPU_RATIO}×",
            _le(ratio, TARGET_CPU_RATIO)),
        Row("cost", "floor (baseline + the companion's Zenoh traffic) CPU",
            f"{fmt(floor, 1, ' %')} ({fmt(floor_ratio, 2, '×')} the baseline)"),
        Row("cost", "companion / floor CPU", fmt(to_floor, 2, "×"),
            f"≤ {TARGET_FLOOR_CPU_RATIO}×", _le(to_floor, TARGET_FLOOR_CPU_RATIO)),
        Row("cost", "companion resident memory", fmt(rss, 1, " MB"), f"≤ {TARGET_RSS_MB:g} MB",
            _le(rss, TARGET_RSS_MB)),
        Row("cost", "baseline resident memory", fmt(data["baseline_rss_mb_median"], 1, " MB")),
        Row("cost", "floor resident memory", fmt(data["floor_rss_mb_median"], 1, " MB")),
        Row("cost", "companion memory above the floor's", fmt(over_floor, 1, " MB"),
            f"≤ {TARGET_OVER_FLOOR_MB:g} MB", _le(over_floor, TARGET_OVER_FLOOR_MB)),
    ]


def run_cost(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    if quick:
        f = _fake_flight(LOOP_DRONES, 50.0)
        b = {"cpu_pct": [4.0] * LOOP_DRONES, "rss_mb": [40.0] * LOOP_DRONES}
        fl = {"cpu_pct": [5.0] * LOOP_DRONES, "rss_mb": [55.0] * LOOP_DRONES}
    else:
        f = fly_swarm(LOOP_DRONES, 50.0, converge_cap_s=_cap_s(LOOP_DRONES))
        b = fly_baselines(LOOP_DRONES, 50.0)
        fl = fly_baselines(LOOP_DRONES, 50.0, floor=True)
    flr = ({"processes": LOOP_DRONES, "rate_hz": 50.0, "cpu_pct": [4.0] * LOOP_DRONES,
            "rss_mb": [55.0] * LOOP_DRONES, "router_cpu_pct": 3.0} if quick
           else fly_baselines(LOOP_DRONES, 50.0, floor=True, topology="router"))
    data, rows = cost_rows(f, b, fl)
    rows.append(router_floor_row(flr, median(b.get("cpu_pct"))))
    data["flight"], data["baseline"], data["floor"], data["floor_router"] = f, b, fl, flr
    return data, rows


def router_floor_row(fl: dict[str, Any], base: float) -> Row:
    """The floor through a router: per process (MAVSDK + the companion's Zenoh traffic as a
    client of ``companion router``) plus the router's share of it, beside the baseline."""
    per, router = median(fl.get("cpu_pct")), fl.get("router_cpu_pct")
    n = fl["processes"]
    share = router / n if router is not None else math.nan
    ratio = (per + share) / base if base and base == base else None
    return Row("cost", "floor through a router (same traffic, clients of companion router) CPU",
               f"{fmt(per, 1, ' %')} + router {fmt(router, 1, ' %')} / {n} = "
               f"{fmt(per + share, 1, ' %')} ({fmt(ratio, 2, '×')} the baseline); "
               f"{fmt(median(fl.get('rss_mb')), 1, ' MB')}")


def real_time(f: dict[str, Any]) -> bool:
    """Flown in real time: formed, < 1 % missed deadlines, 5 % spacing within 1.5× theory + 1 s
    (both from when the last drone reached formation: bench.flights.from_all_in_formation),
    nobody closer than 1 m in formation."""
    t5, th = f.get("time_to_5pct_after_formation_s"), f.get("theory_time_after_formation_s")
    return bool(f.get("formed") and f.get("missed_pct") is not None
                and f["missed_pct"] < TARGET_MISSED_PCT
                and t5 is not None and th is not None and t5 <= TARGET_CONSENSUS_RATIO * th + 1.0
                and (f.get("min_separation_m") or 0.0) >= MIN_SEPARATION_M)


def floor_row(fl: dict[str, Any]) -> Row:
    """What N floor processes (MAVSDK + the companion's Zenoh traffic, none of its code), the
    router (topology ``router``) and the SITL take of the machine: the share the companions'
    own code would have to fit in."""
    procs, sitl = sum(fl.get("cpu_pct") or [math.nan]), fl.get("sitl_cpu_pct", math.nan)
    router = fl.get("router_cpu_pct")
    total = procs + sitl + (router or 0.0)
    cap = 100.0 * (os.cpu_count() or 1)
    topology = fl.get("topology") or "mesh"
    return Row("scale", f"{topology} floor at N = {fl['processes']} (MAVSDK + Zenoh each, "
               f"SITL; {fl['rate_hz']:g} Hz)",
               f"{fmt(procs, 0, ' %')}" + (f" + router {fmt(router, 0, ' %')}"
                                            if router is not None else "")
               + f" + SITL {fmt(sitl, 0, ' %')} = {fmt(total, 0, ' %')} of the machine's "
               f"{cap:.0f} % ({fmt(median(fl.get('cpu_pct')), 1, ' %')} per process)")


def scale_rows(flights: list[dict[str, Any]], floors: list[dict[str, Any]] | None = None
               ) -> tuple[dict[str, Any], list[Row]]:
    """``flights`` of either topology (``topology``, default mesh) and model (``model``,
    default point); ``floors``: the floor at the target N per topology (:func:`floor_row`),
    when measured. The largest N flown in real time, per topology, on the point model; a flight
    on another model is held to real time on its own row."""
    rows = []
    for f in flights:
        router, model = f.get("router_cpu_pct"), f.get("model", "point")
        airframe = model != "point"
        rows.append(Row(
            "scale", f"{f.get('topology', 'mesh')} N = {f['drones']} at {f['rate_hz']:g} Hz "
            + (f"on the {model} model " if airframe else "")
            + f"(circle r = {f['radius_m']:.1f} m)",
            f"{'real time' if real_time(f) else 'NOT real time'}: missed "
            f"{fmt(f.get('missed_pct'), 2, ' %')}, all in formation at "
            f"{fmt(f.get('all_in_formation_s'), 1)} s, from there 5 % in "
            f"{fmt(f.get('time_to_5pct_after_formation_s'), 1)} s (theory "
            f"{fmt(f.get('theory_time_after_formation_s'), 1)} s from "
            f"{fmt(f.get('spacing_error_at_formation_pct'), 0, ' %')}), min sep "
            f"{fmt(f.get('min_separation_m'), 2, ' m')} (whole flight "
            f"{fmt(f.get('min_separation_flying_m'), 2, ' m')}), companion CPU "
            f"{fmt(median(f.get('companion_cpu_pct')), 1, ' %')}, SITL "
            f"{fmt(f.get('sitl_cpu_pct'), 0, ' %')}"
            + (f", router {fmt(router, 0, ' %')}" if router is not None else ""),
            "real time" if airframe else "", real_time(f) if airframe else None))
    rows += [floor_row(fl) for fl in floors or []]
    point = [f for f in flights if f.get("model", "point") == "point"]
    best: dict[str, int] = {}
    by_rate: dict[str, dict[str, int]] = {}
    for topology in TOPOLOGIES:
        mine = [f for f in point if f.get("topology", "mesh") == topology]
        if not mine:
            continue
        by_rate[topology] = {f"{r:g}": max((f["drones"] for f in mine
                                            if f["rate_hz"] == r and real_time(f)), default=0)
                             for r in sorted({f["rate_hz"] for f in mine}, reverse=True)}
        best[topology] = max(by_rate[topology].values())
        at = ", ".join(f"{n} at {r} Hz" for r, n in by_rate[topology].items())
        rows.append(Row("scale", f"largest N flown in real time ({topology})",
                        f"{best[topology]} ({at})", f"≥ {TARGET_SCALE_N}",
                        best[topology] >= TARGET_SCALE_N))
    return {"largest_real_time_n": best, "largest_real_time_n_by_rate_hz": by_rate,
            "flights": point,
            "airframe": [f for f in flights if f.get("model", "point") != "point"],
            "floors": floors}, rows


def scale_ladder(fly: Callable[[int, float], dict[str, Any]]) -> list[dict[str, Any]]:
    """The flights of one topology: each N of :data:`SCALE_NS` at the highest rate of
    :data:`SCALE_RATES_HZ` not yet given up; a rate whose swarm is not in real time is given up
    (a larger swarm will not do better at it) and the same N flown at the next; stops when every
    rate is given up. ``fly(n, rate_hz)`` flies one swarm."""
    flights, rates = [], list(SCALE_RATES_HZ)
    for n in SCALE_NS:
        while rates:
            flights.append(fly(n, rates[0]))
            if real_time(flights[-1]):
                break
            rates.pop(0)
        if not rates:
            break
    return flights


def run_scale(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    flights, floors = [], []
    for topology in TOPOLOGIES:
        flights += scale_ladder(
            lambda n, hz, t=topology: {**_fake_flight(n, hz), "topology": t} if quick
            else fly_swarm(n, hz, converge_cap_s=_cap_s(n), topology=t))
        floors += [{"processes": TARGET_SCALE_N, "rate_hz": hz, "topology": topology,
                    "cpu_pct": [5.5 * hz / 50.0] * TARGET_SCALE_N,
                    "rss_mb": [50.0] * TARGET_SCALE_N, "sitl_cpu_pct": 21.0,
                    "router_cpu_pct": 8.0 if topology == "router" else None} if quick
                   else fly_baselines(TARGET_SCALE_N, hz, floor=True, topology=topology)
                   for hz in SCALE_RATES_HZ]
    n, hz = TARGET_SCALE_N, AIRFRAME_RATE_HZ
    flights.append({**_fake_flight(n, hz), "topology": AIRFRAME_TOPOLOGY,
                    "model": AIRFRAME_MODEL} if quick else
                   fly_swarm(n, hz, converge_cap_s=_cap_s(n), topology=AIRFRAME_TOPOLOGY,
                             model=AIRFRAME_MODEL))
    return scale_rows(flights, floors)


def _fake_flight(drones: int, rate_hz: float) -> dict[str, Any]:
    """A made-up flight with every key :func:`fly_swarm` fills (``--quick``: no processes)."""
    from bench.flights import circle_radius_m

    return {"drones": drones, "rate_hz": rate_hz, "radius_m": circle_radius_m(drones),
            "formed": True, "companion_cpu_pct": [5.0] * drones,
            "companion_rss_mb": [50.0] * drones, "sitl_cpu_pct": 30.0,
            "latency_ms_median": 0.4, "latency_ms_p99": 1.5, "missed_pct": 0.1,
            "setpoint_interval_ms": {"median": 1e3 / rate_hz, "p99": 1e3 / rate_hz + 1.0,
                                     "std": 0.3},
            "min_separation_m": 1.5, "time_to_spacing_5pct_s": 10.0,
            "theory_time_to_5pct_s": 9.0, "all_in_formation_s": 8.0,
            "spacing_error_at_formation_pct": 12.0, "time_to_5pct_after_formation_s": 2.0,
            "theory_time_after_formation_s": 3.5, "decay_rate_measured_per_s": 0.25,
            "decay_rate_theory_per_s": 0.25}
