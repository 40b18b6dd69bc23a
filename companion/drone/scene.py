"""What one tick accumulates and sees, as values (:class:`~companion.drone.tick.DroneCore`'s
working state between observing and deciding)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.drone import ring_view
from companion.drone.obstacles import Picture
from companion.flight.machine import Action
from companion.link.autopilot.protocol import Vec3
from companion.link.swarm.store import Received


class Decision:
    """What a tick accumulates before it is frozen into a
    :class:`~companion.drone.observation.TickOut`."""

    def __init__(self) -> None:
        self.actions: list[Action] = []
        self.notes: list[str] = []


@dataclass(frozen=True)
class Scene:
    """What one tick sees around the drone, before it steers."""

    pos: Vec3
    vel: Vec3
    phase_rad: float
    others: dict[int, Received]
    airborne: list[tuple[int, Vec3]]
    pic: Picture
    ring: ring_view.Ring
    push: Vec3
    #: The separation guard's caps on the law's approach to drones near it (guard.py).
    approach: list[tuple[Vec3, float]]
