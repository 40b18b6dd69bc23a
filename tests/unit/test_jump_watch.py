"""The position-estimate jump watch: consecutive samples compared with what the last one
predicted; a gap in the telemetry is not a jump."""

from __future__ import annotations

from companion.drone.watch import JUMP_MAX_GAP_S, JumpWatch
from companion.link.autopilot.protocol import PositionSample


def sample(x_m: float, t_s: float, vx_m_s: float = 1.0) -> PositionSample:
    return PositionSample((x_m, 0.0, -5.0), (vx_m_s, 0.0, 0.0), t_s)


def test_a_sample_where_the_last_one_predicted_is_no_jump():
    w = JumpWatch()
    assert w.check(sample(0.0, 0.0)) == (0.0, None)
    jump, note = w.check(sample(0.02, 0.02))
    assert jump < 1e-9 and note is None and w.jumps == 0


def test_a_jump_is_noted_and_a_large_one_is_not_trusted():
    w = JumpWatch()
    w.check(sample(0.0, 0.0))
    jump, note = w.check(sample(1.02, 0.02))
    assert abs(jump - 1.0) < 1e-9 and note is not None and "flown on" in note
    _, note = w.check(sample(5.04, 0.04))
    assert note is not None and "not trusted" in note and w.jumps == 2


def test_after_a_gap_in_the_telemetry_the_next_sample_is_not_judged():
    w = JumpWatch()
    w.check(sample(0.0, 0.0))
    late = JUMP_MAX_GAP_S + 2.75  # a 3 s dropout: the drone moved anyhow
    assert w.check(sample(2.0, late)) == (0.0, None)
    jump, note = w.check(sample(2.0 + 0.02, late + 0.02))  # compared again from there
    assert jump < 1e-9 and note is None and w.jumps == 0


def test_the_same_sample_twice_is_not_compared_with_itself():
    w = JumpWatch()
    first = sample(0.0, 0.0)
    w.check(first)
    assert w.check(first) == (0.0, None)
    assert w.check(sample(1.5, 0.02))[1] is not None
