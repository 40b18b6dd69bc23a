"""Ring membership: lead/lag choice, gaps, spacing target, extrapolation."""

from __future__ import annotations

import itertools
import math
import random

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from companion.law.ring import (
    TWO_PI,
    extrapolate_phase,
    forward_gap,
    neighbour_gaps,
    ring_gap,
    ring_members,
    ring_neighbours,
    ring_order,
    spacing_target_rad,
    wrap_2pi,
)

phase = st.floats(-100.0, 100.0, allow_nan=False)
rosters = st.dictionaries(st.integers(0, 50), phase, min_size=1, max_size=12)
# phases on a coarse grid, so that ties (equal phases) happen often
tied_rosters = st.dictionaries(
    st.integers(0, 50), st.integers(0, 7).map(lambda k: k * TWO_PI / 8), min_size=1, max_size=12
)


def _separated(roster: dict[int, float], min_gap: float = 1e-6) -> bool:
    """Distinct wrapped phases, far enough apart that rounding cannot reorder them."""
    w = sorted(wrap_2pi(p) for p in roster.values())
    gaps = [b - a for a, b in itertools.pairwise(w)] + [w[0] + TWO_PI - w[-1]]
    return min(gaps) > min_gap


def _all_neighbours(roster: dict[int, float]) -> dict[int, tuple[int, int]]:
    return {i: ring_neighbours(i, p, roster) for i, p in roster.items()}


@given(st.one_of(rosters, tied_rosters))
def test_lead_and_lag_are_inverse_permutations(roster: dict[int, float]) -> None:
    nb = _all_neighbours(roster)
    leads = [lead for lead, _ in nb.values()]
    assert sorted(leads) == sorted(roster)  # every agent is someone's lead exactly once
    assert sorted(lag for _, lag in nb.values()) == sorted(roster)
    for i, (lead, lag) in nb.items():
        assert nb[lead][1] == i  # the lag of my lead is me
        assert nb[lag][0] == i  # the lead of my lag is me


@given(st.one_of(rosters, tied_rosters))
def test_following_leads_visits_everyone_once(roster: dict[int, float]) -> None:
    nb = _all_neighbours(roster)
    start = next(iter(roster))
    seen, i = [], start
    for _ in roster:
        seen.append(i)
        i = nb[i][0]
    assert i == start and sorted(seen) == sorted(roster)


@given(st.one_of(rosters, tied_rosters), st.integers(0, 50), st.one_of(phase, st.just(0.0)))
def test_neighbours_are_ring_orders(roster: dict[int, float], own: int, own_phase: float) -> None:
    """The one-pass search finds the neighbours of ``own`` in :func:`ring_order` (the
    definition), whether or not ``own`` is in the roster, ties and wrap-around included."""
    order = ring_order({**roster, own: own_phase})
    k = order.index(own)
    expected = (order[(k + 1) % len(order)], order[(k - 1) % len(order)])
    assert ring_neighbours(own, own_phase, roster) == expected


@given(rosters)
def test_lead_is_smallest_positive_gap_ahead(roster: dict[int, float]) -> None:
    assume(len(roster) >= 2 and _separated(roster))
    for i, p in roster.items():
        lead, lag = ring_neighbours(i, p, roster)
        ahead = {j: forward_gap(p, q) for j, q in roster.items() if j != i}
        behind = {j: forward_gap(q, p) for j, q in roster.items() if j != i}
        assert lead == min(ahead, key=ahead.__getitem__)
        assert lag == min(behind, key=behind.__getitem__)


@given(rosters, st.floats(-50.0, 50.0, allow_nan=False))
def test_rotation_invariance(roster: dict[int, float], shift: float) -> None:
    assume(_separated(roster))
    rotated = {i: p + shift for i, p in roster.items()}
    assert _all_neighbours(roster) == _all_neighbours(rotated)


@given(rosters)
def test_own_entry_in_roster_or_not_is_the_same(roster: dict[int, float]) -> None:
    i, p = next(iter(roster.items()))
    others = {j: q for j, q in roster.items() if j != i}
    assert ring_neighbours(i, p, roster) == ring_neighbours(i, p, others)


@given(st.one_of(rosters, tied_rosters), st.integers(0, 50))
def test_relabelling_by_a_permutation_keeps_the_ring(roster: dict[int, float], seed: int) -> None:
    assume(_separated(roster))  # ties are broken by id, which relabelling changes

    ids = list(roster)
    perm = dict(zip(ids, random.Random(seed).sample(ids, len(ids)), strict=True))
    relabelled = {perm[i]: p for i, p in roster.items()}
    nb = _all_neighbours(roster)
    nb2 = _all_neighbours(relabelled)
    for i, (lead, lag) in nb.items():
        assert nb2[perm[i]] == (perm[lead], perm[lag])


def test_alone_is_self_and_gaps_are_full_circle() -> None:
    assert ring_neighbours(4, 1.0, {}) == (4, 4)
    assert ring_neighbours(4, 1.0, {4: 3.0}) == (4, 4)
    assert neighbour_gaps(4, 1.0, (4, 1.0), (4, 1.0)) == (TWO_PI, TWO_PI)


def test_two_agents_are_each_others_both() -> None:
    assert ring_neighbours(1, 0.0, {2: 3.0}) == (2, 2)
    assert ring_neighbours(2, 3.0, {1: 0.0}) == (1, 1)
    g_lead, g_lag = neighbour_gaps(1, 0.0, (2, 3.0), (2, 3.0))
    assert g_lead == pytest.approx(3.0) and g_lag == pytest.approx(TWO_PI - 3.0)


def test_ties_broken_by_id() -> None:
    roster = {5: 1.0, 2: 1.0, 9: 1.0}
    assert ring_order(roster) == [2, 5, 9]
    assert ring_neighbours(2, 1.0, roster) == (5, 9)
    assert ring_neighbours(9, 1.0, roster) == (2, 5)


def test_direction_of_travel_is_increasing_phase() -> None:
    roster = {0: 0.1, 1: 2.0, 2: 4.0}
    assert ring_neighbours(0, 0.1, roster) == (1, 2)
    assert ring_neighbours(2, 4.0, roster) == (0, 1)  # across the wrap
    assert ring_neighbours(0, 0.1 + TWO_PI, roster) == (1, 2)  # unwrapped phase is fine


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_2pi_range(x: float) -> None:
    w = wrap_2pi(x)
    assert 0.0 <= w < TWO_PI
    assert math.isclose(math.cos(w), math.cos(x), abs_tol=1e-6)


def test_wrap_2pi_tiny_negative() -> None:
    assert wrap_2pi(-1e-20) == 0.0
    assert wrap_2pi(TWO_PI) == 0.0


@given(st.one_of(rosters, tied_rosters, st.just({0: 0.0, 1: 1.9625637214001186e-23})))
def test_gaps_around_the_ring_sum_to_two_pi(roster: dict[int, float]) -> None:
    total = 0.0
    for i, p in roster.items():
        lead, lag = ring_neighbours(i, p, roster)
        g_lead, g_lag = neighbour_gaps(i, p, (lead, roster[lead]), (lag, roster[lag]))
        assert 0.0 <= g_lead <= TWO_PI and 0.0 <= g_lag <= TWO_PI
        # my lead's lag gap is my lead gap: both sides agree on every gap
        assert neighbour_gaps(lead, roster[lead], (0, 0.0), (i, p))[1] == g_lead
        total += g_lead
    assert total == pytest.approx(TWO_PI, abs=1e-9)


def test_gaps_with_ties_follow_the_id_order() -> None:
    # 1 and 2 at the same phase: 2 is "ahead" of 1 by 0, so 1 is ahead of 2 by the whole circle
    assert neighbour_gaps(1, 0.5, (2, 0.5), (2, 0.5)) == (0.0, TWO_PI)
    assert neighbour_gaps(2, 0.5, (1, 0.5), (1, 0.5)) == (TWO_PI, 0.0)
    assert ring_gap(3, 1.0, 3, 1.0) == TWO_PI


def test_spacing_target() -> None:
    assert spacing_target_rad(1) == TWO_PI
    assert spacing_target_rad(4) == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError):
        spacing_target_rad(0)


def test_ring_members_needs_liveliness_and_a_phase() -> None:
    live = frozenset({0, 1, 2, 7})
    roster = {1: 1.0, 2: 2.0, 3: 3.0}  # 3 is not live, 7 has no phase yet
    assert ring_members(0, 0.5, live, roster) == {0: 0.5, 1: 1.0, 2: 2.0}
    assert ring_members(9, 0.5, frozenset(), roster) == {9: 0.5}


def test_extrapolate_phase() -> None:
    assert extrapolate_phase(1.0, 0.5, 10.0, 12.0, 5.0) == pytest.approx(2.0)
    assert extrapolate_phase(1.0, 0.5, 10.0, 100.0, 0.5) == pytest.approx(1.25)  # clamped
    assert extrapolate_phase(1.0, 0.5, 10.0, 9.0, 5.0) == 1.0  # future sample: as is
    assert extrapolate_phase(6.0, 1.0, 0.0, 1.0, 5.0) == pytest.approx(7.0)  # not wrapped
    with pytest.raises(ValueError):
        extrapolate_phase(1.0, 0.5, 10.0, 12.0, -1.0)


@given(phase, st.floats(-5, 5), st.floats(0, 1e9), st.floats(-100, 100), st.floats(0, 2))
def test_extrapolation_is_bounded_by_the_horizon(
    p: float, rate: float, t0: float, dt: float, horizon: float
) -> None:
    out = extrapolate_phase(p, rate, t0, t0 + dt, horizon)
    assert abs(out - p) <= abs(rate) * horizon + 1e-6
