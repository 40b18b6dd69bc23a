"""Holding together: a hold anywhere holds everyone who hears it.

Each drone decides from its own picture whether the formation must hold (obstacles.py: an
orphan, a silent drone, a drone out of formation; joining.py: a drone joining above the
curve). Pictures differ — under loss, and while a healed network relinks pair by pair over
5–20 s — so drones resumed at different times, each when its own picture was whole again, and
a resumed drone closed on one still holding (0.83–0.96 m under 20 % loss, measured). So a drone
whose formation holds for a reason of its own says so (:data:`~companion.link.swarm.wire.
FORMATION_HELD` in its state, sent in the roster at once when it changes), and every drone
that hears it holds too. Nobody passes on another's hold: two drones cannot keep each other
holding once their own reasons are gone, and a drone that cannot hear the one holding holds
already, since that one is silent to it.
"""

from __future__ import annotations

from companion.drone.joining import Slot, in_layers
from companion.drone.ring_view import RING_CODES, states_of
from companion.link.swarm.store import Received
from companion.link.swarm.wire import FORMATION_HELD

#: A change of what the roster shows (state, hold) goes out on this many ticks in a row, so
#: that one lost packet does not keep the others holding (or flying) for a roster period.
CHANGE_REPEATS = 3


def held_by(others: dict[int, Received]) -> int | None:
    """The lowest id among the others flying the formation whose formation holds for a reason
    of its own (``None``: nobody's)."""
    return min((i for i, rx in others.items()
                if rx.state.flight_state in RING_CODES  # flying the formation
                and rx.state.autopilot_flags & FORMATION_HELD), default=None)


def hold_reason(obstacle_reason: str | None, slots: dict[int, Slot] | None, curve_top_m: float,
                others: dict[int, Received], stepping_aside: bool) -> tuple[str | None, bool]:
    """Why a drone flying the formation holds it (``None``: it flies on), and whether that is
    a reason of its own: an obstacle (obstacles.py), a drone joining above the curve
    (joining.py), its own step aside (aside.py) — or else another's hold it hears."""
    reason = obstacle_reason
    if reason is None and slots is not None:
        joining = in_layers(slots, curve_top_m, states_of(others))
        if joining is not None:
            reason = f"drone {joining} is joining above the curve"
    if reason is None and stepping_aside:
        reason = "stepping aside from a descending or climbing drone's path"
    own = reason is not None
    if reason is None:  # a hold anywhere holds everyone
        holder = held_by(others)
        if holder is not None:
            reason = f"drone {holder}'s formation holds"
    return reason, own
