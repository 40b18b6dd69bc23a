"""The separation guard and a descending drone's column: the formation below it steps aside
(guard.column_yield_m); the guard's onsets are counted."""

from __future__ import annotations

import math

import pytest

from companion.drone.guard import SeparationGuard, clear_of_columns, column_yield_m

NAN = math.nan


def test_a_reference_under_a_descending_drone_steps_aside_to_the_clearance():
    shift = column_yield_m((0.0, 0.13, -3.3), [(0.0, -0.06, -4.25)], 1.5, [], tie_north=True)
    assert shift[2] == 0.0 and shift[0] == pytest.approx(0.0)
    assert 0.13 + shift[1] == pytest.approx(-0.06 + 1.5)  # east, away from it, 1.5 m clear


def test_directly_under_it_odd_ids_step_north_even_south():
    north = column_yield_m((1.0, 2.0, -3.0), [(1.0, 2.0, -5.0)], 1.5, [], tie_north=True)
    south = column_yield_m((1.0, 2.0, -3.0), [(1.0, 2.0, -5.0)], 1.5, [], tie_north=False)
    assert north == pytest.approx((1.5, 0.0, 0.0)) and south == pytest.approx((-1.5, 0.0, 0.0))


@pytest.mark.parametrize("column", [
    (0.0, 2.0, -4.0),      # clear already (2 m sideways)
    (0.0, 0.5, -1.0),      # it is well below us: its path does not cross ours
    (NAN, NAN, NAN),       # unknown position: nothing to step aside from
])
def test_nothing_to_do(column):
    assert column_yield_m((0.0, 0.0, -3.0), [column], 1.5, [], tie_north=True) == (0.0, 0.0, 0.0)


def test_level_with_it_within_the_clearance_counts():
    shift = column_yield_m((0.0, 1.0, -3.0), [(0.0, 0.0, -2.0)], 1.5, [], tie_north=True)
    assert shift == pytest.approx((0.0, 0.5, 0.0))


def test_it_steps_to_the_side_with_the_most_room_from_the_others():
    # straight away (east) would bring it next to a holding neighbour; it turns away from it
    ref, column, neighbour = (0.0, 0.1, -3.0), (0.0, 0.0, -5.0), (0.0, 1.8, -3.0)
    straight = column_yield_m(ref, [column], 1.5, [], tie_north=True)
    turned = column_yield_m(ref, [column], 1.5, [neighbour], tie_north=True)
    assert straight == pytest.approx((0.0, 1.4, 0.0))
    spot = (ref[0] + turned[0], ref[1] + turned[1], ref[2])
    assert math.hypot(spot[0], spot[1]) == pytest.approx(1.5)  # clear of the column
    assert math.dist(spot, neighbour) > 1.5 and spot[1] >= -1e-9  # not back through it


def test_clear_of_columns_is_what_column_yield_aims_at():
    column = (0.0, 0.0, -5.0)
    ref = (0.2, 0.0, -3.0)
    shift = column_yield_m(ref, [column], 1.5, [], tie_north=True)
    spot = (ref[0] + shift[0], ref[1] + shift[1], ref[2])
    assert not clear_of_columns(ref, [column], 1.5)
    assert clear_of_columns(spot, [column], 1.5 - 1e-9) and clear_of_columns(spot, [column], 1.2)


def test_the_guard_counts_its_onsets_not_its_ticks():
    g = SeparationGuard(1, guard_m=0.8, avoid_speed_m_s=2.0)
    far, near = [(0.0, 5.0, -3.0)], [(0.0, 0.3, -3.0)]
    pos = (0.0, 0.0, -3.0)
    pushes = [g.push(pos, o, joining=False) for o in (far, near, near, near, far, near)]
    assert g.activations == 2
    assert [note is not None for _, note in pushes] == [False, True, False, False, False, True]


def test_a_climb_is_in_the_way_above_it_never_below_it():
    climber = (0.0, 0.0, -3.0)  # leaving: it climbs straight up from 3 m
    above, beside_above, below = (0.3, 0.0, -4.5), (2.0, 0.0, -4.5), (0.3, 0.0, -1.0)
    assert not clear_of_columns(above, [], 1.5, [climber])
    assert clear_of_columns(beside_above, [], 1.5, [climber])
    assert clear_of_columns(below, [], 1.5, [climber])  # 2 m below it: not in its way
    assert not clear_of_columns((0.3, 0.0, -2.0), [], 1.5, [climber])  # less than 1.5 m below
    shift = column_yield_m(above, [], 1.5, [], tie_north=True, climbs_ned_m=[climber])
    spot = (above[0] + shift[0], above[1] + shift[1], above[2])
    assert clear_of_columns(spot, [], 1.5 - 1e-9, [climber]) and shift[2] == 0.0
    assert column_yield_m(below, [], 1.5, [], tie_north=True, climbs_ned_m=[climber]) == (
        0.0, 0.0, 0.0)


def test_the_guards_approach_caps_stop_a_joining_law_at_the_guards_edge():
    """Inside the guard the law may not close at all; joining by the law it closes on a drone
    just outside at its position gain times the distance left to the guard, and on one far
    enough away it is not capped; in formation only the guard itself caps."""
    g = SeparationGuard(1, guard_m=0.8, avoid_speed_m_s=2.0, approach_1_s=0.8)
    pos = (0.0, 0.0, -3.0)
    inside, edge, far = (0.0, 1.0, -3.0), (1.5, 0.0, -3.0), (0.0, -9.0, -3.0)
    g.push(pos, [inside, edge, far], joining=True)  # joining: the guard is 1.2 m
    caps = {round(u[0], 6): cap for u, cap in g.approach}
    assert len(g.approach) == 2 and caps[0.0] == 0.0  # towards +e, inside
    assert caps[1.0] == pytest.approx(0.8 * (1.5 - 1.2))  # towards +n, 0.3 m left to go
    g.push(pos, [inside, edge, far], joining=False)  # in formation: 0.8 m, no caps outside
    assert g.approach == []
    g.push(pos, [(0.0, 0.5, -3.0), edge], joining=False)
    assert g.approach == [((0.0, 1.0, 0.0), 0.0)]


def test_a_drone_not_surely_where_it_was_heard_is_approached_as_while_joining():
    """In formation, a drone last heard too long ago (or an obstacle) caps the law's approach
    to it at the joining guard's edge; the same drone heard now does not; its accuracy's extra
    room counts on top."""
    g = SeparationGuard(1, guard_m=0.8, avoid_speed_m_s=2.0, approach_1_s=0.8)
    pos, other = (0.0, 0.0, -3.0), (1.5, 0.0, -3.0)
    g.push(pos, [other], joining=False)
    assert g.approach == []
    g.push(pos, [other], joining=False, unsure=[other])
    (u, cap), = g.approach
    assert u == pytest.approx((1.0, 0.0, 0.0)) and cap == pytest.approx(0.8 * (1.5 - 1.2))
    g.push(pos, [other], joining=False, extra_m={other: 0.2}, unsure=[other])
    assert g.approach[0][1] == pytest.approx(0.8 * (1.5 - 1.4))
    g.push(pos, [(0.0, 1.1, -3.0)], joining=False, unsure=[(0.0, 1.1, -3.0)])
    assert g.approach == [((0.0, 1.0, 0.0), 0.0)]  # inside that edge: no approach at all


def test_a_drone_is_unsure_once_unheard_for_longer_than_the_bound():
    """ring_view.doubtful: the airborne others heard more than UNSURE_AFTER_S ago, and the
    joining ones heard since."""
    from companion.drone.guard import UNSURE_AFTER_S
    from companion.drone.ring_view import doubtful
    from companion.flight.machine import State
    from companion.link.swarm.store import Received
    from companion.link.swarm.wire import AgentState

    def rx(pos: tuple[float, float, float], state: State, at_s: float) -> Received:
        return Received(AgentState(agent_id=2, seq=1, time_s=at_s, phase_rad=0.0,
                                   phase_rate_rad_s=0.0, flight_state=int(state), n_live=3,
                                   pos_ned_m=pos), rx_mono_s=at_s)

    now = 100.0
    others = {2: rx((1.0, 0.0, -3.0), State.FORMATION, now - UNSURE_AFTER_S - 0.1),
              3: rx((2.0, 0.0, -3.0), State.FORMATION, now - 0.2),
              4: rx((3.0, 0.0, 0.0), State.DONE, now - UNSURE_AFTER_S - 0.1),
              5: rx((4.0, 0.0, -3.0), State.JOINING, now - 0.2),
              6: rx((5.0, 0.0, -3.0), State.JOINING, now - UNSURE_AFTER_S - 0.1)}
    assert doubtful(others, now) == ([(1.0, 0.0, -3.0), (5.0, 0.0, -3.0)], [(4.0, 0.0, -3.0)])


def test_a_joining_drone_is_approached_from_the_formation_as_joiners_approach_each_other():
    """In formation, the law closes on a joining drone at the position gain times the distance
    left to the joining edge: the joining guard's, or 90 % of a tighter formation spacing."""
    g = SeparationGuard(1, guard_m=0.8, avoid_speed_m_s=2.0, approach_1_s=0.8)
    pos, joiner = (0.0, 0.0, -3.0), (1.5, 0.0, -3.0)
    g.push(pos, [joiner], joining=False, joiners=[joiner])
    assert g.approach[0][1] == pytest.approx(0.8 * (1.5 - 1.2))
    g.push(pos, [joiner], joining=False, spacing_m=1.0, joiners=[joiner])
    assert g.approach[0][1] == pytest.approx(0.8 * (1.5 - 0.9))
