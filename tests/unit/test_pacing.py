import itertools

import pytest

from companion.shell.pacing import TickClock


def run(clock: TickClock, sample_period_s: float, offset_s: float, ticks: int) -> list[float]:
    """Ticks on time; returns how long each tick found the newest sample waiting."""
    waits = []
    now = clock.next_s
    for _ in range(ticks):
        newest = offset_s + sample_period_s * ((now - offset_s) // sample_period_s)
        clock.observe(newest)
        waits.append(now - newest)
        now = clock.advance(now)
    return waits


def test_locks_onto_same_rate_telemetry():
    clock = TickClock(period_s=0.02, next_s=0.0)
    waits = run(clock, 0.02, offset_s=0.0137, ticks=300)
    assert clock.locked
    assert max(waits[-50:]) < 0.0015  # was up to 20 ms before locking
    assert max(waits[:3]) > 0.005


def test_free_runs_on_other_rates_and_keeps_its_period():
    clock = TickClock(period_s=0.02, next_s=0.0)
    deadlines = []
    now = 0.0
    for k in range(200):
        clock.observe(0.0333 * (k * 0.02 // 0.0333))
        now = clock.advance(now)
        deadlines.append(now)
    assert not clock.locked
    gaps = [b - a for a, b in itertools.pairwise(deadlines)]
    assert gaps == pytest.approx([0.02] * len(gaps))


def test_overrun_does_not_catch_up():
    clock = TickClock(period_s=0.02, next_s=0.0)
    assert clock.advance(1.0) == 1.0 and clock.overruns == 1
    assert clock.advance(1.0) == pytest.approx(1.02)
