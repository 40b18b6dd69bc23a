"""``python -m bench all --quick``: every part's pure code runs in seconds; the figures'
helpers compute what they say."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.__main__ import PARTS, main
from bench.flights import (
    circle_radius_m,
    from_all_in_formation,
    missed_deadlines,
    phase_rate_rad_s,
    theory_consensus_s,
)
from bench.stack import cost_rows, floor_row, real_time, router_floor_row, scale_ladder, scale_rows
from bench.zenoh_bench import crossover_n
from companion.analysis.summary import SpacingSeries
from companion.logs.flight_log import FlightLog
from swarm_sitl.intervals import IntervalHistogram


def test_bench_all_quick_writes_every_part_and_its_rows(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["all", "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["parts"]) == set(PARTS)
    assert {r["part"] for r in doc["rows"]} == set(PARTS)
    assert all(r["met"] is None for r in doc["rows"])  # quick: nothing is held to a target
    batch = doc["parts"]["batch"]["batch"]
    assert [b["agents"] for b in batch] == [10, 100, 1_000, 10_000]
    assert all(b["agent_steps_per_s"] > 0 for b in batch)
    conv = doc["parts"]["convergence"]["runs"]
    assert [c["n"] for c in conv] == [3, 10, 25]
    assert doc["parts"]["analysis"]["peak_rss_mb"] > 10
    assert doc["parts"]["cost"]["floor"]["cpu_pct"] and doc["parts"]["cost"]["floor_router"]
    assert [(f["topology"], f["rate_hz"]) for f in doc["parts"]["scale"]["floors"]] == [
        ("mesh", 50.0), ("mesh", 20.0), ("router", 50.0), ("router", 20.0)]
    assert set(doc["parts"]["scale"]["largest_real_time_n"]) == {"mesh", "router"}
    table = capsys.readouterr().out
    assert "companion / baseline CPU" in table and "floor through a router" in table
    for topology in ("mesh", "router"):
        assert f"largest N flown in real time ({topology})" in table
        assert f"{topology} floor at N = 30" in table
        assert f"{topology} N = 3: one-way state latency" in table
    assert "router's total CPU is below the mesh's from N =" in table


def test_the_floor_is_set_beside_the_baseline_and_summed_against_the_machine(monkeypatch):
    flight = {"drones": 10, "rate_hz": 50.0, "companion_cpu_pct": [9.0, 8.0, 10.0],
              "companion_rss_mb": [90.0, 91.0, 92.0]}
    base = {"cpu_pct": [2.0, 2.0, 2.0], "rss_mb": [35.0] * 3}
    floor = {"cpu_pct": [3.0, 3.5, 3.0], "rss_mb": [50.0, 51.0, 52.0]}
    data, rows = cost_rows(flight, base, floor)
    assert data["cpu_ratio"] == 4.5 and data["floor_cpu_ratio"] == 1.5
    assert data["floor_cpu_pct_median"] == 3.0 and data["floor_rss_mb_median"] == 51.0
    assert any(r.value == "3.0 % (1.50× the baseline)" for r in rows)
    assert data["cpu_ratio_to_floor"] == 3.0 and data["rss_over_floor_mb"] == 40.0
    held = {r.what: (r.value, r.target, r.met) for r in rows}
    assert held["companion / floor CPU"] == ("3.00×", "≤ 1.15×", False)
    assert held["companion memory above the floor's"] == ("40.0 MB", "≤ 15 MB", False)
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    row = floor_row({"processes": 30, "rate_hz": 50.0, "cpu_pct": [5.5] * 30,
                     "sitl_cpu_pct": 21.0})
    assert row.value == "165 % + SITL 21 % = 186 % of the machine's 200 % (5.5 % per process)"
    assert row.what.startswith("mesh floor at N = 30")
    assert row.met is None  # a figure, not a target


def test_the_floor_through_a_router_counts_the_routers_share_and_the_crossover_interpolates():
    row = router_floor_row({"processes": 10, "cpu_pct": [3.0] * 10, "rss_mb": [50.0] * 10,
                            "router_cpu_pct": 10.0}, 2.0)
    assert row.value == "3.0 % + router 10.0 % / 10 = 4.0 % (2.00× the baseline); 50.0 MB"
    # the figures: mesh 30 peers 130 %, router 58 %; 10 agents 22 % against 12 %
    assert crossover_n({10: 22.0, 30: 130.0}, {10: 12.0, 30: 58.0}) == 10.0
    assert math.isclose(crossover_n({3: 3.0, 10: 22.0}, {3: 6.0, 10: 12.0}), 3 + 7 * 3 / 13)
    assert crossover_n({3: 3.0, 10: 5.0}, {3: 6.0, 10: 12.0}) is None


def test_missed_deadlines_counts_gaps_over_one_and_a_half_periods():
    t = np.array([0.0, 0.02, 0.04, 0.10, 0.12, 0.0, 0.02, 0.031])
    ids = np.array([1, 1, 1, 1, 1, 2, 2, 2])
    assert missed_deadlines(t, ids, 0.02) == (1, 6)


def test_theory_consensus_time_is_the_log_decay_to_five_percent():
    assert math.isclose(theory_consensus_s(1.0, 0.5), math.log(20.0) / 0.5)
    assert theory_consensus_s(0.01, 0.5) == 0.0  # already within 5 %
    assert theory_consensus_s(1.0, None) is None


def test_neighbours_on_the_bench_circle_are_far_enough_apart():
    for n in (10, 20, 30):
        chord = 2.0 * circle_radius_m(n) * math.sin(math.pi / n)
        assert chord >= 2.4


def test_a_larger_bench_circle_is_flown_at_the_ten_drone_circles_speed():
    for n in (3, 10):
        assert phase_rate_rad_s(n) == 0.2  # the paper's
    for n in (20, 30):
        assert math.isclose(phase_rate_rad_s(n) * circle_radius_m(n), 0.2 * circle_radius_m(10))


def test_real_time_needs_every_criterion():
    good = {"formed": True, "missed_pct": 0.2, "time_to_5pct_after_formation_s": 12.0,
            "theory_time_after_formation_s": 10.0, "min_separation_m": 1.4}
    assert real_time(good)
    assert not real_time({**good, "missed_pct": 1.5})
    assert not real_time({**good, "time_to_5pct_after_formation_s": 20.0})
    assert not real_time({**good, "min_separation_m": 0.9})
    assert not real_time({**good, "time_to_5pct_after_formation_s": None})
    assert not real_time({**good, "theory_time_after_formation_s": None})


def test_a_swarm_that_misses_at_50_hz_is_flown_at_20_and_the_largest_n_is_per_rate():
    good = {"formed": True, "missed_pct": 0.2, "time_to_5pct_after_formation_s": 12.0,
            "theory_time_after_formation_s": 10.0, "min_separation_m": 1.4,
            "radius_m": 4.0, "topology": "router"}
    flown = []

    def fly(n: int, hz: float) -> dict:
        flown.append((n, hz))
        missed = 3.0 if (hz == 50.0 and n > 10) or n > 30 else 0.2
        return {**good, "drones": n, "rate_hz": hz, "missed_pct": missed}

    flights = scale_ladder(fly)
    assert flown == [(10, 50.0), (20, 50.0), (20, 20.0), (30, 20.0)]
    data, rows = scale_rows(flights)
    assert data["largest_real_time_n"] == {"router": 30}
    assert data["largest_real_time_n_by_rate_hz"] == {"router": {"50": 10, "20": 30}}
    held = {r.what: (r.value, r.met) for r in rows}
    assert held["largest N flown in real time (router)"] == ("30 (10 at 50 Hz, 30 at 20 Hz)", True)
    assert "router N = 20 at 20 Hz (circle r = 4.0 m)" in held
    flown.clear()  # a swarm that misses at every rate ends the ladder
    assert len(scale_ladder(lambda n, hz: {**fly(n, hz), "missed_pct": 3.0})) == 2
    assert flown == [(10, 50.0), (10, 20.0)]


def test_the_airframe_flight_is_held_to_real_time_on_its_own_row_not_in_the_largest_n():
    good = {"formed": True, "missed_pct": 0.2, "time_to_5pct_after_formation_s": 1.0,
            "theory_time_after_formation_s": 0.0, "min_separation_m": 2.4, "radius_m": 11.9,
            "topology": "router", "drones": 30, "rate_hz": 20.0}
    point = {**good, "drones": 20}
    for missed, met in ((0.2, True), (1.5, False)):
        airframe = {**good, "model": "multirotor", "missed_pct": missed}
        data, rows = scale_rows([point, airframe])
        held = {r.what: (r.target, r.met) for r in rows}
        assert held["router N = 30 at 20 Hz on the multirotor model (circle r = 11.9 m)"] == (
            "real time", met)
        assert held["router N = 20 at 20 Hz (circle r = 11.9 m)"] == ("", None)
        assert data["largest_real_time_n"] == {"router": 20}  # the point model's
        assert data["flights"] == [point] and data["airframe"] == [airframe]


def test_the_consensus_is_timed_from_when_the_last_drone_reached_formation():
    # drone 1 in formation from t = 100 s, drone 2 joining until 110 s; the error is 300 %
    # while it joins, 20 % when it arrives, within 5 % from 113 s on
    t = np.arange(100.0, 130.0, 0.5)
    rows_t = np.concatenate([t, t])
    ids = np.repeat([1, 2], len(t))
    state = np.where((ids == 2) & (rows_t < 110.0), "joining", "formation")
    log = FlightLog({"t_s": rows_t, "id": ids, "state": state}, {})
    bins = np.arange(0.0, 30.0, 0.1)
    err = np.where(bins < 10.0, 3.0, np.where(bins < 13.0, 0.2, 0.01))
    series = SpacingSeries(bins, err, err, 2)
    got = from_all_in_formation(log, series, 13.0, 0.5)
    assert got["all_in_formation_s"] == 10.0
    assert got["spacing_error_at_formation_pct"] == 20.0
    assert math.isclose(got["time_to_5pct_after_formation_s"], 3.0)
    assert math.isclose(got["theory_time_after_formation_s"], math.log(4.0) / 0.5)
    # a drone that never gets there: no figure
    never = FlightLog({"t_s": rows_t, "id": ids,
                       "state": np.where(ids == 2, "joining", "formation")}, {})
    assert from_all_in_formation(never, series, 13.0, 0.5)[
        "time_to_5pct_after_formation_s"] is None
    assert from_all_in_formation(log, None, 13.0, 0.5)["all_in_formation_s"] is None


def test_setpoint_interval_histogram_per_source():
    h = IntervalHistogram()
    for k in range(101):
        h.event(1, 0.02 * k)
        h.event(2, 5.0 + 0.01 * k)
    h.event(1, 100.0)  # a pause longer than the histogram: not part of the stream
    d = h.as_dict()
    assert d["count"] == 200
    assert d["median"] is not None and 9.9 <= d["median"] <= 20.1
    assert d["p99"] is not None and 19.9 <= d["p99"] <= 20.1
    assert math.isclose(d["mean"], 15.0, abs_tol=0.01)


def test_the_wait_for_a_quiet_machine_reads_proc_and_gives_up_in_time():
    import time

    from bench.measure import idle_fraction, wait_quiet

    assert 0.0 <= idle_fraction(0.2) <= 1.0
    t0 = time.monotonic()
    waited_s, idle = wait_quiet(min_idle=1.5, timeout_s=1.2)  # never this idle: the timeout
    assert 1.2 <= waited_s <= time.monotonic() - t0 < 4.0
    assert 0.0 <= idle <= 1.0
    waited_s, _ = wait_quiet(min_idle=0.0, timeout_s=30.0)  # always: one second's reading
    assert waited_s < 3.0


@pytest.mark.parametrize("which", ["fidelity", "setpoints", "safety"])
def test_the_airframes_proof_parts_quick_give_their_rows(tmp_path, capsys, which):
    out = tmp_path / "b.json"
    assert main([which, "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    rows = [r["what"] for r in doc["rows"]]
    assert any("RMSE x y z, drone 1" in w for w in rows)
    assert any("closest approach (truth, whole flight)" in w for w in rows)


def test_the_airframes_proof_measures_rmse_and_closest_approach_on_the_truth():
    from bench.airframe_flights import closest_between_m, overhead_split

    t = np.arange(0.0, 10.0, 0.1)
    one = lambda n, d, landed=0.0: np.stack(  # noqa: E731
        [t, np.full_like(t, n), np.zeros_like(t), np.full_like(t, d), np.full_like(t, landed)],
        axis=1)
    truth = {1: one(0.0, -5.0), 2: one(0.5, -7.0), 3: one(3.0, 0.0, landed=1.0)}
    assert closest_between_m(truth, 0.0, 100.0) == pytest.approx(np.hypot(0.5, 2.0))
    err = np.stack([np.where(t < 5.0, 0.3, 0.1), np.zeros_like(t), np.zeros_like(t)])
    split = overhead_split(t, truth[1], truth, 1, err)  # drone 2 is above drone 1 throughout
    assert split["share"] == 1.0 and split["rms_clear_m"] is None
    assert split["rms_under_m"] == pytest.approx(np.sqrt((0.09 + 0.01) / 2), rel=1e-3)
