"""``python -m bench convergence``: time to 5 % spacing and the decay rate against theory for
N = 3, 10, 25, flown by the batch simulator (``companion sim``: the same controller, vehicles as
ideal double integrators, the default config on a circle sized like the scale flights); the
full-stack convergence is in the ``scale`` part."""

from __future__ import annotations

import argparse
from typing import Any

from bench.measure import Row, fmt

NS = (3, 10, 25)
TARGET_RATE_RATIO = (0.8, 1.25)  # measured decay rate within this factor of theory


def converge(n: int, duration_s: float) -> dict[str, Any]:
    from bench.flights import circle_radius_m, theory_consensus_s
    from companion.analysis.batch_sim import simulate
    from companion.analysis.summary import spacing_series, summarize
    from companion.config.load import load_config

    cfg = load_config(None, overrides={
        "curve": {"type": "circle", "radius_m": circle_radius_m(n)},
        "sim": {"agents": n, "duration_s": duration_s, "log_rate_hz": 10.0}})
    log = simulate(cfg)
    assert log is not None
    s = summarize(log)
    series = spacing_series(log)
    e0 = float(series.error_frac[0]) if series is not None else float("nan")
    return {"n": n, "duration_s": duration_s, "initial_spacing_error_pct": 100.0 * e0,
            "time_to_spacing_5pct_s": s.time_to_spacing_5pct_s,
            "theory_time_to_5pct_s": theory_consensus_s(e0, s.decay_rate_theory_per_s),
            "decay_rate_measured_per_s": s.decay_rate_measured_per_s,
            "decay_rate_theory_per_s": s.decay_rate_theory_per_s,
            "rate_ratio": (s.decay_rate_measured_per_s / s.decay_rate_theory_per_s
                           if s.decay_rate_measured_per_s and s.decay_rate_theory_per_s
                           else None)}


def run(quick: bool) -> tuple[dict[str, Any], list[Row]]:
    from bench.stack import _cap_s

    results = [converge(n, 20.0 if quick else 2.0 * _cap_s(n)) for n in NS]
    rows = []
    lo, hi = TARGET_RATE_RATIO
    for r in results:
        ratio = r["rate_ratio"]
        rows.append(Row(
            "convergence", f"N = {r['n']} (batch sim, {r['duration_s']:.0f} s)",
            f"5 % in {fmt(r['time_to_spacing_5pct_s'], 1)} s (theory "
            f"{fmt(r['theory_time_to_5pct_s'], 1)} s from {fmt(r['initial_spacing_error_pct'], 0)}"
            f" %); decay {fmt(r['decay_rate_measured_per_s'], 3)}/s vs theory "
            f"{fmt(r['decay_rate_theory_per_s'], 3)}/s",
            f"rate {lo}–{hi}× theory", None if ratio is None else lo <= ratio <= hi))
    return {"runs": results}, rows


def main(argv: list[str] | None = None) -> int:
    from bench.report import print_rows

    ap = argparse.ArgumentParser(prog="python -m bench convergence", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="20 s flights (a smoke test)")
    _, rows = run(ap.parse_args(argv).quick)
    print_rows(rows)
    return 0
