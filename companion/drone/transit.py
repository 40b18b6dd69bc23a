"""Leaving the formation, flown: a transit layer claimed against the other leavers, its legs
stepped each tick (:mod:`~companion.drone.leaving` has the layers and the legs), and the input
that ends it (above the landing spot; or blind too long: what its own PX4 does with an orphan,
which the others now take it to do: orphan_plan.py)."""

from __future__ import annotations

from companion.config.schema import SwarmConfig
from companion.drone.guard import COLUMN_CLEAR_FACTOR
from companion.drone.leaving import (
    LEAVE_TIMEOUT_S,
    LeavePlan,
    claims,
    climb_column,
    free_layer,
    layer_altitude_m,
    layer_count,
    transit_layer,
)
from companion.drone.observation import Setpoint
from companion.drone.obstacles import LEAVING, Picture
from companion.drone.orphan_plan import OrphanPlan
from companion.drone.setpoints import ZERO, leg_kind, shape
from companion.flight.machine import Input
from companion.law.control import Gains, Limits
from companion.link.autopilot.protocol import SetpointKind, Vec3
from companion.link.swarm.store import Received


class Transit:
    """Drone ``drone_id``'s way down from the formation; ``ranked``: it has a slot, so its
    rank among ``swarm.drones`` is its own layer."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, curve_top_m: float, gains: Gains,
                 limits: Limits, kind: SetpointKind, ranked: bool) -> None:
        self.id, self.curve_top_m, self.safety = drone_id, curve_top_m, cfg.safety
        self.gains, self.limits, self.kind = gains, limits, kind
        self.own_layer = sorted(cfg.swarm.drones).index(drone_id) + 1 if ranked else None
        self.layers = layer_count(curve_top_m, cfg.limits.geofence_max_altitude_m)
        self.plan = LeavePlan()

    def reset(self) -> None:
        """A new way down: the layer and legs are handed out on the next tick."""
        self.plan = LeavePlan()

    def fly(self, now_s: float, pos: Vec3, vel: Vec3, push: Vec3,
            airborne: list[tuple[int, Vec3]], others: dict[int, Received], pic: Picture,
            home_ned_m: Vec3 | None, since: tuple[float, OrphanPlan], notes: list[str]
            ) -> tuple[Setpoint, Input | None]:
        """This tick's setpoint, and the input that ends the leaving (or None); ``since``:
        when leaving began, and what this drone's PX4 does with an orphan."""
        entered_s, own_plan = since
        plan = self.plan
        layer = self._layer(pos, airborne, others, notes)
        if layer != plan.layer:
            plan.set_layer(layer, layer_altitude_m(layer, self.curve_top_m), pos, home_ned_m)
        blind_s = plan.blind(pic.blind, pic.hears, pos, now_s)  # leaving.py: blind, it holds
        climbs = [c for c in (climb_column(rx.state.pos_ned_m, rx.state.layer, self.curve_top_m)
                              for rx in others.values() if rx.state.flight_state == LEAVING)
                  if c is not None]  # a crossing waits beside them too
        target, vcmd, acmd, done = plan.step(
            pos, vel, self.gains, self.limits, push,
            [p for _, p in airborne] + pic.positions, pic.columns + climbs,
            COLUMN_CLEAR_FACTOR * self.safety.min_separation_m, pic.unheard,
            self._level_first(airborne, others, plan.layer))
        notes.extend(plan.notes)
        plan.notes.clear()
        inp: Input | None = None
        safety = self.safety
        if blind_s > safety.orphan_timeout_s:  # what the others now take it to do
            action = "land" if own_plan.descends else "hold"
            notes.append(f"leaving: heard nobody for {safety.orphan_timeout_s:g} s; {action} "
                         "here (what its PX4 does with an orphan: COM_OBL_RC_ACT)")
            inp = Input.LEFT if own_plan.descends else Input.HOLD
        elif done or (blind_s == 0.0 and now_s - entered_s > LEAVE_TIMEOUT_S):
            inp = Input.LEFT
        return shape(leg_kind(self.kind), pos, target, ZERO, vcmd, acmd, any(push), leg=True), inp

    def _level_first(self, airborne: list[tuple[int, Vec3]], others: dict[int, Received],
                     layer: int) -> list[Vec3]:
        """The airborne drones this one's climb waits for when level with one: all but the
        leavers bound for a higher layer than its own (by id on a tie), which wait for it."""
        out = []
        for i, p in airborne:
            rx = others.get(i)
            if (rx is not None and rx.state.flight_state == LEAVING
                    and (rx.state.layer, i) > (layer, self.id)):
                continue
            out.append(p)
        return out

    def _layer(self, pos: Vec3, airborne: list[tuple[int, Vec3]], others: dict[int, Received],
               notes: list[str]) -> int:
        """The transit layer: handed out when leaving starts, moved when another leaver of a
        lower id claims it while this one still climbs."""
        claimed = claims({i: rx.state.layer for i, rx in others.items()
                          if rx.state.flight_state == LEAVING})
        plan, layer = self.plan, self.plan.layer
        if not plan.legs:  # handed out when leaving starts
            layer = transit_layer(pos, self.id, airborne, claimed, self.layers, self.own_layer)
        elif plan.climbing and claimed.get(layer, self.id) < self.id:  # claimed at once: move
            layer = free_layer(layer, set(claimed), self.layers)
            notes.append(f"leaving: drone {claimed[plan.layer]} climbs to layer {plan.layer} "
                         f"too; taking layer {layer}")
        return layer
