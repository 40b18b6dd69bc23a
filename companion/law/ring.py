"""Ring membership: who is ahead of me, who is behind me, and how far apart we should be.

Pure (standard library only). Phases are in radians; the direction of travel is *increasing*
phase. Any real phase is accepted and wrapped to ``[0, 2π)`` internally.

The ring order is the cyclic order of ``(wrapped phase, id)``: agents are sorted by wrapped
phase, equal phases are ordered by id. My **leading** neighbour is the next agent after me in
that order (the smallest positive wrapped gap ahead; on a tie, the lowest id ahead of me in the
tie-break), my **lagging** neighbour the one before me. Because the order is one cycle, lead and
lag are inverse permutations of the roster: the lag of my lead is me.

Degenerate rings:

- N = 1 (only me): lead and lag are both **me**. :func:`neighbour_gaps` then reports gaps of
  2π on both sides, which is what the controller expects of a lone agent.
- N = 2: lead and lag are both the other agent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from collections.abc import Set as AbstractSet

__all__ = [
    "TWO_PI",
    "extrapolate_phase",
    "forward_gap",
    "neighbour_gaps",
    "ring_gap",
    "ring_members",
    "ring_neighbours",
    "ring_order",
    "spacing_target_rad",
    "wrap_2pi",
]

TWO_PI = 2.0 * math.pi


def wrap_2pi(phase_rad: float) -> float:
    """``phase_rad`` wrapped to ``[0, 2π)`` (never exactly 2π, even for tiny negatives)."""
    w = math.fmod(phase_rad, TWO_PI)
    if w < 0.0:
        w += TWO_PI
    # fmod is exact, but the += above can round up to 2π for tiny negative inputs.
    return 0.0 if w >= TWO_PI else w


def forward_gap(from_rad: float, to_rad: float) -> float:
    """Phase distance travelled from ``from_rad`` forward to ``to_rad``, in ``[0, 2π)``."""
    return wrap_2pi(to_rad - from_rad)


def ring_order(phases: Mapping[int, float]) -> list[int]:
    """Agent ids in ring order: by wrapped phase, ties broken by id (lowest first)."""
    return sorted(phases, key=lambda i: (wrap_2pi(phases[i]), i))


def ring_neighbours(
    own_id: int, own_phase_rad: float, roster: Mapping[int, float]
) -> tuple[int, int]:
    """``(lead_id, lag_id)`` of ``own_id`` among ``roster`` (``{id: phase_rad}``).

    ``roster`` may or may not contain ``own_id``; ``own_phase_rad`` is used for me either way.
    Returns ``(own_id, own_id)`` when I am alone.
    """
    # ring_order's neighbours of mine in one pass (no sort: this runs every control tick)
    me = (wrap_2pi(own_phase_rad), own_id)
    after = before = first = last = None  # the keys just after and before mine, lowest, highest
    for i, phase in roster.items():
        if i == own_id:
            continue
        key = (wrap_2pi(phase), i)
        if key > me:
            after = key if after is None or key < after else after
        else:
            before = key if before is None or key > before else before
        first = key if first is None or key < first else first
        last = key if last is None or key > last else last
    if first is None or last is None:
        return own_id, own_id
    lead = after if after is not None else first  # (past the highest: round to the lowest)
    lag = before if before is not None else last
    return lead[1], lag[1]


def ring_gap(from_id: int, from_rad: float, to_id: int, to_rad: float) -> float:
    """Gap from one agent forward to the next one in ring order, in ``[0, 2π]``.

    Consistent with :func:`ring_order`, so that the gaps around the ring always add up to 2π:
    agents at the same wrapped phase are ordered by id, so the gap forward to a *higher* id at
    the same phase is 0, and to a lower id (or to oneself) the whole circle, 2π.
    """
    d = wrap_2pi(to_rad) - wrap_2pi(from_rad)
    if d > 0.0:
        return d
    if d < 0.0:
        return d + TWO_PI  # may round to 2π when the difference is below one ulp
    return 0.0 if to_id > from_id else TWO_PI


def neighbour_gaps(
    own_id: int,
    own_phase_rad: float,
    lead: tuple[int, float],
    lag: tuple[int, float],
) -> tuple[float, float]:
    """``(gap_to_lead_rad, gap_from_lag_rad)`` as :func:`ring_gap` s, each in ``[0, 2π]``.

    ``lead`` and ``lag`` are ``(id, phase_rad)`` of the neighbours from :func:`ring_neighbours`.
    A neighbour that is me (N = 1) gives 2π: the whole circle is free around a lone agent.
    """
    lead_id, lead_phase = lead
    lag_id, lag_phase = lag
    return (
        ring_gap(own_id, own_phase_rad, lead_id, lead_phase),
        ring_gap(lag_id, lag_phase, own_id, own_phase_rad),
    )


def spacing_target_rad(n_live: int) -> float:
    """Target gap between ring neighbours, 2π / ``n_live``; ``n_live`` must be >= 1."""
    if n_live < 1:
        raise ValueError(f"n_live must be >= 1, got {n_live}")
    return TWO_PI / n_live


def ring_members(
    own_id: int,
    own_phase_rad: float,
    live_ids: AbstractSet[int],
    roster_phases: Mapping[int, float],
) -> dict[int, float]:
    """The ring used for neighbour choice: ``{id: phase_rad}`` of live agents with a known phase.

    An agent counts when its liveliness is up **and** its roster entry has arrived (a live agent
    whose phase is not yet known cannot be placed on the ring; it joins at its first roster
    message). Roster entries of agents that are not live are ignored. I am always a member.
    """
    members = {i: p for i, p in roster_phases.items() if i in live_ids}
    members[own_id] = own_phase_rad
    return members


def extrapolate_phase(
    phase_rad: float,
    rate_rad_s: float,
    t_sample_s: float,
    t_now_s: float,
    max_horizon_s: float,
) -> float:
    """Phase at ``t_now_s`` of an agent sampled at ``(t_sample_s, phase_rad, rate_rad_s)``.

    The horizon ``t_now_s - t_sample_s`` is clamped to ``[0, max_horizon_s]``: a stale sample is
    not extrapolated forever, and a sample stamped in the future (clock skew) is used as it is.
    Times are in seconds on the same clock (the wire carries UNIX time). The result is **not**
    wrapped, so an unwrapped phase stays continuous; wrap it with :func:`wrap_2pi` if needed.
    """
    if max_horizon_s < 0.0:
        raise ValueError(f"max_horizon_s must be >= 0, got {max_horizon_s}")
    dt = min(max(t_now_s - t_sample_s, 0.0), max_horizon_s)
    return phase_rad + rate_rad_s * dt
