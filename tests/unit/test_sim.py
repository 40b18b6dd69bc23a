import math

import numpy as np
import pytest

from companion.analysis.batch_sim import RingIndex, simulate, write_sim_log
from companion.analysis.summary import summarize, theory_decay_rate
from companion.config.load import parse_config
from companion.law.control import Controller, Gains
from companion.logs.reading import read_flight_logs


def cfg(**sim):
    return parse_config({}, overrides={"sim": sim})


def gaps_at_end(log):
    c = log.columns
    last = c["t_s"] == c["t_s"].max()
    return (c["lead_phase_rad"][last] - c["phase_rad"][last]) % (2 * math.pi)


@pytest.mark.parametrize("n", [3, 10])
def test_corrected_law_converges_to_even_spacing(n):
    log = simulate(cfg(agents=n, duration_s=40.0))
    gaps = gaps_at_end(log)
    np.testing.assert_allclose(gaps, 2 * math.pi / n, rtol=0.01)
    s = summarize(log)
    assert s.time_to_spacing_5pct_s is not None and s.time_to_spacing_5pct_s < 20


def test_printed_sign_bunches_agents():
    c = cfg(agents=10, duration_s=40.0)
    printed = Controller(c.make_curve(), c.curve_frame(), Gains(consensus_sign=-1), c.limits_())
    gaps = gaps_at_end(simulate(c, controller=printed))
    # agents bunch: most gaps collapse and one grows towards the whole circle
    assert np.sort(gaps)[-1] > 4.0
    assert np.median(gaps) < 0.2


def test_exact_feedforward_keeps_steady_error_under_1cm():
    s = summarize(simulate(cfg(agents=10, duration_s=40.0)))
    worst = max(max(r.values()) for r in s.rmse_m.values())
    assert worst < 0.01


def test_paper_feedforward_is_worse_on_the_dumbbell():
    c = parse_config({}, overrides={"control": {"feedforward": "paper"}})
    s = summarize(simulate(c))
    assert max(max(r.values()) for r in s.rmse_m.values()) > 0.05


def test_decay_rate_is_near_theory():
    s = summarize(simulate(cfg(agents=10, duration_s=40.0)))
    assert s.decay_rate_theory_per_s == pytest.approx(theory_decay_rate(2.0, 10))
    assert s.decay_rate_measured_per_s == pytest.approx(s.decay_rate_theory_per_s, rel=0.25)


def test_single_agent_flies_at_nominal_rate():
    log = simulate(cfg(agents=1, duration_s=10.0))
    c = log.columns
    assert np.all(c["lead_id"] == -1)
    np.testing.assert_allclose(c["phase_rate_rad_s"], 0.2)


def test_seeded_runs_repeat_and_seeds_differ():
    a = simulate(cfg(agents=4, duration_s=2.0, seed=7, position_noise_m=0.01))
    b = simulate(cfg(agents=4, duration_s=2.0, seed=7, position_noise_m=0.01))
    d = simulate(cfg(agents=4, duration_s=2.0, seed=8, position_noise_m=0.01))
    np.testing.assert_array_equal(a.columns["x_m"], b.columns["x_m"])
    assert not np.array_equal(a.columns["x_m"], d.columns["x_m"])


def test_delay_and_noise_still_converge():
    log = simulate(cfg(agents=5, duration_s=40.0, neighbour_delay_s=0.2, position_noise_m=0.01))
    # even spacing at the end (the noise leaves about 1 % on a gap), reached well within the run
    np.testing.assert_allclose(gaps_at_end(log), 2 * math.pi / 5, rtol=0.03)
    s = summarize(log)
    assert s.time_to_spacing_5pct_s is not None and s.time_to_spacing_5pct_s < 20
    assert s.final_spacing_error_pct is not None and s.final_spacing_error_pct < 3.0


def test_ring_by_phase():
    ring = RingIndex.by_phase(np.array([0.1, 3.0, -1.0]))
    assert ring.lead.tolist() == [1, 2, 0] and ring.lag.tolist() == [2, 0, 1]
    alone = RingIndex.by_phase(np.array([1.0]))
    assert alone.lead.tolist() == [-1]


def test_log_round_trip(tmp_path):
    log = simulate(cfg(agents=3, duration_s=2.0))
    write_sim_log(log, tmp_path)
    back = read_flight_logs(tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == [
        "agent-001.csv", "agent-002.csv", "agent-003.csv"]
    np.testing.assert_allclose(back.columns["x_m"], log.columns["x_m"], atol=1e-6)
    assert back.meta[2]["k_phi"] == 2.0
    assert summarize(back).time_to_spacing_5pct_s == summarize(log).time_to_spacing_5pct_s


def test_too_large_log_is_refused_with_the_key():
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match=r"sim\.log_rate_hz"):
        simulate(cfg(agents=100_000, duration_s=100.0))


def test_flight_log_writer_flushes_so_a_crash_loses_little(tmp_path):
    from companion.logs.flight_log import COLUMNS, FlightLogWriter, LogRow

    def row(t_s: float, x_m: float) -> LogRow:
        r = LogRow(*([math.nan] * len(COLUMNS)))
        r.t_s, r.id, r.state, r.x_m = t_s, 1, "formation", x_m
        return r

    path = tmp_path / "agent-001.csv"
    w = FlightLogWriter(path, {"agent_id": 1}, flush_s=0.0)
    w.write(row(1.5, 0.25))
    w.write(row(1.52, 0.5))
    # not closed (as after a crash): the rows are on disk already
    lines = path.read_text().splitlines()
    assert len(lines) == 4 and lines[3].startswith("1.52,1,formation,")
    log = read_flight_logs(path)
    np.testing.assert_allclose(log.columns["x_m"], [0.25, 0.5])
    w.close()
