"""Speed of the controller core: one agent's step (µs) and batch throughput (agent-steps/s)."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from bench.measure import Row, fmt
from companion.config.load import parse_config
from companion.law.ops import ARRAY, SCALAR

TARGET_STEP_US = 50.0
TARGET_THROUGHPUT_1000 = 5e6


def machine() -> str:
    """CPU model, core count and the Python/numpy versions: quote it beside every figure."""
    from bench.measure import machine as cpu

    return f"{cpu()}, numpy {np.__version__}"


def _percentiles(samples_s: list[float]) -> tuple[float, float]:
    a = np.asarray(samples_s) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def bench_single(reps: int) -> dict[str, float]:
    ctl = parse_config({}).controller()
    rng = np.random.default_rng(0)
    inputs = [
        ((float(p[0]), float(p[1]), -5.0 + float(p[2])), (0.1, -0.2, 0.05),
         float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)))
        for p in rng.normal(size=(256, 3))
    ]
    times = []
    clock = time.perf_counter
    for k in range(reps):
        pos, vel, lead, lag = inputs[k & 255]
        t0 = clock()
        ctl.step(pos, vel, lead, lag, SCALAR)
        times.append(clock() - t0)
    med, p99 = _percentiles(times[reps // 10 :])
    return {"median_us": med, "p99_us": p99}


def bench_batch(n: int, min_time_s: float) -> dict[str, float]:
    ctl = parse_config({}).controller()
    rng = np.random.default_rng(n)
    pos = tuple(rng.normal(size=n) + off for off in (0.0, 0.0, -5.0))
    vel = tuple(rng.normal(scale=0.2, size=n) for _ in range(3))
    lead, lag = rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    times: list[float] = []
    start = time.perf_counter()
    while time.perf_counter() - start < min_time_s or len(times) < 20:
        t0 = time.perf_counter()
        ctl.step(pos, vel, lead, lag, ARRAY)
        times.append(time.perf_counter() - t0)
    med, p99 = _percentiles(times[len(times) // 10 :])
    return {"agents": n, "step_median_us": med, "step_p99_us": p99,
            "agent_steps_per_s": n / (med * 1e-6)}


SIZES = (10, 100, 1_000, 10_000)


def run(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    """The ``batch`` part of ``python -m bench all``: one agent's step and batch throughput."""
    single = bench_single(2_000 if quick else 50_000)
    batch = [bench_batch(n, 0.05 if quick else 1.0) for n in SIZES]
    at_1000 = next(b for b in batch if b["agents"] == 1_000)["agent_steps_per_s"]
    rows = [Row("batch", "one agent's step (median)", fmt(single["median_us"], 1, " µs"),
                f"≤ {TARGET_STEP_US:g} µs", single["median_us"] <= TARGET_STEP_US)]
    rows += [Row("batch", f"batch step, N = {b['agents']}",
                 f"{b['agent_steps_per_s'] / 1e6:.2f} M agent-steps/s",
                 "≥ 5 M" if b["agents"] == 1_000 else "",
                 at_1000 >= TARGET_THROUGHPUT_1000 if b["agents"] == 1_000 else None)
             for b in batch]
    return {"single_step": single, "batch": batch}, rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench core", description=__doc__)
    parser.add_argument("--reps", type=int, default=50_000, help="single-agent steps to time")
    parser.add_argument("--seconds", type=float, default=2.0, help="time per batch size")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    single = bench_single(args.reps)
    batch = [bench_batch(n, args.seconds) for n in SIZES]
    result: dict[str, Any] = {
        "machine": machine(),
        "single_step": single, "batch": batch,
        "targets": {"single_step_us": TARGET_STEP_US,
                    "agent_steps_per_s_at_1000": TARGET_THROUGHPUT_1000},
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"machine: {result['machine']}")
    ok = "meets" if single["median_us"] <= TARGET_STEP_US else "MISSES"
    print(f"one agent's step: median {single['median_us']:.1f} µs, p99 {single['p99_us']:.1f} µs "
          f"({ok} the ≤ {TARGET_STEP_US:g} µs target)")
    print("   agents   step median   step p99   agent-steps/s")
    for b in batch:
        print(f"  {b['agents']:7d}  {b['step_median_us']:9.1f} µs  {b['step_p99_us']:7.1f} µs"
              f"   {b['agent_steps_per_s'] / 1e6:8.2f} M")
    at_1000 = next(b for b in batch if b["agents"] == 1_000)["agent_steps_per_s"]
    ok = "meets" if at_1000 >= TARGET_THROUGHPUT_1000 else "MISSES"
    print(f"N = 1000: {at_1000 / 1e6:.2f} M agent-steps/s ({ok} the ≥ 5 M target)")
    return 0
