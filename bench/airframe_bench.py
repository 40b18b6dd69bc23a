"""The ``airframe`` part: the multirotor model's CPU cost per vehicle (``sitl --model multirotor``).

In process, no sockets: 10 vehicles armed and hovering after a takeoff, in a 3 m/s wind with
turbulence and downwash on, each fleet tick timed with the process's CPU clock over 10 s of
simulated flight at 250 Hz physics (50 Hz position control). Three figures: the engine alone
(``sitl.airframe.engine``: control, attitude, rates, mixer, rigid bodies, air), the whole tick
of the multirotor fleet (the vehicles' mode logic and estimates too: ``sitl.multirotor``), and
the point model's tick of the same vehicles for comparison. Telemetry and MAVLink I/O are the
same for both models and not in these figures (``python -m bench sitl --model multirotor``
measures the whole SITL process). Target: 10 vehicles within 15 % of one core.
"""

from __future__ import annotations

import time
from typing import Any

from bench.measure import Row
from swarm_sitl.fleet_config import FleetConfig
from swarm_sitl.modes import Input
from swarm_sitl.multirotor import Multirotors
from swarm_sitl.vehicle import Vehicle

TARGET_PCT_10 = 15.0


def _fleet(n: int, model: str) -> tuple[list[Vehicle], FleetConfig]:
    cfg = FleetConfig(count=n, model=model, physics_hz=250.0,
                      wind_m_s=3.0 if model == "multirotor" else 0.0)
    vs = [Vehicle(sysid=i + 1, spawn_ne=p, rigid_body=model == "multirotor")
          for i, p in enumerate(cfg.spawn_points())]
    for v in vs:
        v.apply(Input.ARM)
        v.apply(Input.TAKEOFF)
    return vs, cfg


def measure(n: int, seconds: float) -> dict[str, float]:
    """CPU % of one core of the engine, the multirotor tick and the point tick, N vehicles."""
    out: dict[str, float] = {}
    vs, cfg = _fleet(n, "multirotor")
    mr = Multirotors(vs, cfg)
    dt, t = 1.0 / cfg.physics_hz, 0.0
    for _ in range(round(4.0 / dt)):  # take off first
        t += dt
        mr.tick(t, dt)
    engine_s = total_s = 0.0
    eng, real_physics = mr.engine, mr.engine.physics
    steps = round(seconds / dt)

    def timed_physics(*a: Any) -> None:
        nonlocal engine_s
        c = time.process_time()
        real_physics(*a)
        engine_s += time.process_time() - c

    real_control = eng.control

    def timed_control(*a: Any) -> None:
        nonlocal engine_s
        c = time.process_time()
        real_control(*a)
        engine_s += time.process_time() - c

    eng.physics, eng.control = timed_physics, timed_control  # type: ignore[method-assign]
    for _ in range(steps):
        t += dt
        c = time.process_time()
        mr.tick(t, dt)
        total_s += time.process_time() - c
    out["engine_pct"] = 100.0 * engine_s / seconds
    out["multirotor_tick_pct"] = 100.0 * total_s / seconds
    vs, _ = _fleet(n, "point")
    c = time.process_time()
    for _ in range(steps):
        t += dt
        for v in vs:
            v.tick(t, dt)
    out["point_tick_pct"] = 100.0 * (time.process_time() - c) / seconds
    out["airborne"] = float(sum(not v.body.on_ground for v in mr.vehicles))
    return out


def run(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    n, seconds = (3, 1.0) if quick else (10, 10.0)
    m = measure(n, seconds)
    met = m["multirotor_tick_pct"] <= TARGET_PCT_10 if n == 10 else None
    rows = [
        Row("airframe", f"engine alone, {n} vehicles (250 Hz)",
            f"{m['engine_pct']:.1f} % of a core ({m['engine_pct'] / n:.2f} % per vehicle)"),
        Row("airframe", f"multirotor fleet tick, {n} vehicles",
            f"{m['multirotor_tick_pct']:.1f} % ({m['multirotor_tick_pct'] / n:.2f} % per vehicle)",
            f"≤ {TARGET_PCT_10:g} % for 10", met),
        Row("airframe", f"point model tick, {n} vehicles (250 Hz)",
            f"{m['point_tick_pct']:.1f} % ({m['point_tick_pct'] / n:.2f} % per vehicle)"),
    ]
    return {"vehicles": n, "simulated_s": seconds, **m}, rows
