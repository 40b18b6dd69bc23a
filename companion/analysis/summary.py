"""``companion analyze``: what a flight (simulated or real) achieved, from its flight logs.

Definitions (README.md, "Analysis"):

* Rows are grouped in time bins of ``bin_s`` (0.1 s; each agent's last row in a bin counts),
  using only rows of drones in the ring (``joining`` or ``formation``: the consensus runs in
  both). Time zero is the first such row — in simulation, the start. The window ends where
  the final departure begins (the first of the drones that leave the ring within
  ``DEPARTURE_WAVE_S`` of the last one), so landing at the end is not counted as lost spacing;
  a drone landed alone mid-flight is, and the others' re-spacing after it.
* Spacing error of a bin: the largest ``|gap − 2π/N_live| / (2π/N_live)`` over agents, where
  ``gap = wrap(lead_phase − phase)`` is the phase gap to the leading neighbour.
* Time to spacing ``p %``: the first bin after which the spacing error stays ≤ p % to the end.
* Decay rate: least-squares slope of ``ln(rms(gap − 2π/N))`` over the stretch where it falls
  from 30 % of its peak to three times its final noise floor; theory ``(k_φ/3)·2(1 − cos 2π/N)``.
* RMSE per agent and axis (local NED x = north, y = east, z = down) of ``position − x_d`` over
  the steady part: ``formation`` rows from the time to 1 % spacing on (else 5 %, else the
  second half of the formation).
* Minimum separation: the smallest 3D distance between two agents in any bin (all states).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.logs.flight_log import FlightLog

TWO_PI = 2.0 * math.pi
MAX_PAIR_BINS = 2000
RING_STATES = ("joining", "formation")
#: The flight-log columns :func:`summarize` reads (``analyze`` without ``--plots`` reads no more).
SUMMARY_COLUMNS = ("t_s", "id", "state", "phase_rad", "lead_phase_rad", "n_live", "x_m", "y_m",
                   "z_m", "xd_m", "yd_m", "zd_m", "saturated", "latency_ms")
DEPARTURE_WAVE_S = 10.0


def ring_rows(log: FlightLog) -> NDArray[np.bool_]:
    """Rows of drones taking part in the consensus."""
    return np.isin(log.columns["state"], RING_STATES)


def time_zero(log: FlightLog) -> float:
    """The first row in the ring (the consensus starts), else the first row."""
    ring = ring_rows(log)
    t = log.columns["t_s"]
    return float(t[ring].min() if ring.any() else t.min())


@dataclass(frozen=True)
class Summary:
    """The numbers ``companion analyze --json`` prints (same keys)."""

    agents: int
    n_live: int
    formation_duration_s: float
    time_to_spacing_5pct_s: float | None
    time_to_spacing_1pct_s: float | None
    decay_rate_measured_per_s: float | None
    decay_rate_theory_per_s: float | None
    final_spacing_error_pct: float | None
    min_separation_m: float | None
    rmse_m: dict[str, dict[str, float]]
    steady_from_s: float | None
    saturated_fraction: float
    latency_ms_median: float | None
    latency_ms_p99: float | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SpacingSeries:
    """Per-bin spacing figures of the formation (times relative to the first formation row)."""

    t_s: NDArray[np.float64]
    error_frac: NDArray[np.float64]  # largest relative gap error
    error_rms_rad: NDArray[np.float64]
    n_live: int


def _bins(t: NDArray[np.float64], t0: float, bin_s: float) -> NDArray[np.int64]:
    return np.floor((t - t0) / bin_s + 1e-9).astype(np.int64)


def _last_per_bin(bins: NDArray[np.int64], ids: NDArray[np.int64]) -> NDArray[np.int64]:
    """Indices of the last row of each (bin, id) pair; rows are sorted by time."""
    key = bins * (int(ids.max()) + 1) + ids
    rev = key[::-1]
    _, first_in_rev = np.unique(rev, return_index=True)
    return np.sort(len(key) - 1 - first_in_rev)


def spacing_series(log: FlightLog, bin_s: float = 0.1) -> SpacingSeries | None:
    c = log.columns
    form = ring_rows(log) & np.isfinite(c["lead_phase_rad"])
    if not form.any():
        return None
    t, ids = c["t_s"][form], c["id"][form].astype(np.int64)
    t0 = time_zero(log)
    last = {int(i): float(t[ids == i].max()) for i in np.unique(ids)}
    latest = max(last.values())
    t_end = min(v for v in last.values() if v >= latest - DEPARTURE_WAVE_S)
    keep = t <= t_end - bin_s
    if keep.sum() >= 2:  # (a one-tick log keeps its only rows)
        form[np.nonzero(form)[0][~keep]] = False
        t, ids = c["t_s"][form], c["id"][form].astype(np.int64)
    bins = _bins(t, t0, bin_s)
    idx = _last_per_bin(bins, ids)
    b = bins[idx]
    n_live = c["n_live"][form][idx]
    target = TWO_PI / n_live
    gap = (c["lead_phase_rad"][form][idx] - c["phase_rad"][form][idx]) % TWO_PI
    rel = np.abs(gap - target) / target
    ub, inv = np.unique(b, return_inverse=True)
    worst = np.zeros(len(ub))
    np.maximum.at(worst, inv, rel)
    sq = np.zeros(len(ub))
    np.add.at(sq, inv, (gap - target) ** 2)
    count = np.bincount(inv).astype(np.float64)
    mode_n = int(np.bincount(n_live.astype(np.int64)).argmax())
    rms = np.asarray(np.sqrt(sq / count), np.float64)
    return SpacingSeries(np.asarray(ub * bin_s, np.float64), worst, rms, mode_n)


def time_to_within(s: SpacingSeries, frac: float) -> float | None:
    """First time after which the spacing error stays within ``frac`` to the end."""
    bad = np.nonzero(s.error_frac > frac)[0]
    if len(bad) == 0:
        return float(s.t_s[0])
    if bad[-1] == len(s.t_s) - 1:
        return None
    return float(s.t_s[bad[-1] + 1])


def measured_decay_rate(s: SpacingSeries) -> float | None:
    e = s.error_rms_rad
    if len(e) < 10 or not np.any(e > 0):
        return None
    tail = e[-max(3, len(e) // 10):]
    floor = float(np.median(tail))
    peak_i = int(np.argmax(e))
    after = np.arange(len(e)) >= peak_i
    start = np.nonzero(after & (e <= 0.3 * e[peak_i]))[0]
    if len(start) == 0:
        return None
    stop = np.nonzero((np.arange(len(e)) > start[0]) & (e <= 3.0 * floor))[0]
    end = stop[0] if len(stop) else len(e)
    seg = slice(start[0], end)
    tt, ee = s.t_s[seg], e[seg]
    ok = ee > 0
    if ok.sum() < 5:
        return None
    slope = np.polyfit(tt[ok], np.log(ee[ok]), 1)[0]
    return float(-slope)


def theory_decay_rate(k_phi: float, n: int) -> float | None:
    """Slowest gap mode of the corrected law with perfect tracking, 1/s."""
    if n < 2:
        return None
    return (k_phi / 3.0) * 2.0 * (1.0 - math.cos(TWO_PI / n))


def min_separation_m(log: FlightLog, bin_s: float = 0.1) -> float | None:
    c = log.columns
    ids = c["id"].astype(np.int64)
    agents = np.unique(ids)
    if len(agents) < 2:
        return None
    bins = _bins(c["t_s"], float(c["t_s"].min()), bin_s)
    idx = _last_per_bin(bins, ids)
    ub, inv = np.unique(bins[idx], return_inverse=True)
    slot = np.searchsorted(agents, ids[idx])
    pos = np.full((len(ub), len(agents), 3), np.nan)
    pos[inv, slot] = np.stack([c["x_m"][idx], c["y_m"][idx], c["z_m"][idx]], axis=-1)
    if len(ub) > MAX_PAIR_BINS and len(agents) > 100:
        pos = pos[:: int(math.ceil(len(ub) / MAX_PAIR_BINS))]
    best = math.inf
    for i in range(len(agents) - 1):
        d = np.linalg.norm(pos[:, i + 1 :, :] - pos[:, i : i + 1, :], axis=-1)
        if np.isfinite(d).any():
            best = min(best, float(np.nanmin(d)))
    return best if math.isfinite(best) else None


def summarize(log: FlightLog, bin_s: float = 0.1) -> Summary:
    """Compute every figure of the summary from a flight log."""
    c = log.columns
    agents = log.agent_ids()
    meta = next(iter(log.meta.values()), {})
    series = spacing_series(log, bin_s)
    form = c["state"] == "formation"
    t0 = time_zero(log)
    t_form = float(c["t_s"][form].min()) if form.any() else t0
    t5 = t1 = rate = final = None
    n_live = len(agents)
    if series is not None:
        n_live = series.n_live
        t5, t1 = time_to_within(series, 0.05), time_to_within(series, 0.01)
        rate = measured_decay_rate(series)
        final = float(series.error_frac[-1] * 100.0)
    dur = float(c["t_s"][form].max() - t_form) if form.any() else 0.0
    steady = t1 if t1 is not None else (t5 if t5 is not None else t_form - t0 + dur / 2.0)
    rmse: dict[str, dict[str, float]] = {}
    steady_rows = form & (c["t_s"] - t0 >= steady)
    for agent in agents:
        m = steady_rows & (c["id"] == agent)
        if not m.any():
            continue
        rmse[str(agent)] = {
            ax: float(np.sqrt(np.mean((c[f"{ax}_m"][m] - c[f"{ax}d_m"][m]) ** 2)))
            for ax in ("x", "y", "z")
        }
    lat = c["latency_ms"][np.isfinite(c["latency_ms"])]
    sat = c["saturated"][form]
    return Summary(
        agents=len(agents),
        n_live=n_live,
        formation_duration_s=dur,
        time_to_spacing_5pct_s=t5,
        time_to_spacing_1pct_s=t1,
        decay_rate_measured_per_s=rate,
        decay_rate_theory_per_s=theory_decay_rate(float(meta.get("k_phi", math.nan)), n_live),
        final_spacing_error_pct=final,
        min_separation_m=min_separation_m(log, bin_s),
        rmse_m=rmse,
        steady_from_s=steady if rmse else None,
        saturated_fraction=float(np.mean(sat > 0)) if len(sat) else 0.0,
        latency_ms_median=float(np.median(lat)) if len(lat) else None,
        latency_ms_p99=float(np.percentile(lat, 99)) if len(lat) else None,
    )


def _f(v: float | None, unit: str, digits: int = 2) -> str:
    return "not reached" if v is None else f"{v:.{digits}f} {unit}".rstrip()


def format_summary(s: Summary) -> str:
    """The human-readable summary ``companion analyze`` prints."""
    lines = [
        f"agents                 {s.agents} (N_live {s.n_live}, target gap "
        f"{TWO_PI / max(s.n_live, 1):.4f} rad)",
        f"formation flown        {s.formation_duration_s:.1f} s",
        f"time to 5 % spacing    {_f(s.time_to_spacing_5pct_s, 's')}",
        f"time to 1 % spacing    {_f(s.time_to_spacing_1pct_s, 's')}",
        f"decay rate             measured {_f(s.decay_rate_measured_per_s, '1/s', 3)}, "
        f"theory {_f(s.decay_rate_theory_per_s, '1/s', 3)}",
        f"final spacing error    {_f(s.final_spacing_error_pct, '%', 3)}",
        f"min separation         {_f(s.min_separation_m, 'm', 3)}",
        f"acceleration/speed limiting active in {s.saturated_fraction * 100:.1f} % of rows",
    ]
    if s.latency_ms_median is not None:
        lines.append(f"sample→setpoint        median {s.latency_ms_median:.2f} ms, "
                     f"p99 {_f(s.latency_ms_p99, 'ms')}")
    lines.append(f"RMSE over the steady part (from {_f(s.steady_from_s, 's', 1)}), metres:")
    lines.append("  agent      x (N)      y (E)      z (D)")
    for agent, r in s.rmse_m.items():
        lines.append(f"  {agent:>5}  {r['x']:9.4f}  {r['y']:9.4f}  {r['z']:9.4f}")
    return "\n".join(lines)
