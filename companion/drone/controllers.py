"""The controllers one drone flies by: the formation law, the same law at the join speed
(``limits.join_speed_m_s``), and both held still (φ̇ = 0) while the formation holds."""

from __future__ import annotations

from dataclasses import dataclass, replace

from companion.config.schema import SwarmConfig
from companion.flight.machine import State
from companion.law.control import Controller, Limits


@dataclass(frozen=True)
class Laws:
    formation: Controller
    join: Controller
    hold: Controller
    hold_join: Controller

    @classmethod
    def of(cls, cfg: SwarmConfig) -> Laws:
        ctl = cfg.controller()
        join = replace(ctl, limits=Limits(cfg.limits.accel_max_m_s2, cfg.limits.join_speed_m_s))
        still = replace(ctl.gains, k_phi=0.0, phase_rate_rad_s=0.0)  # the formation holds
        return cls(formation=ctl, join=join, hold=replace(ctl, gains=still),
                   hold_join=replace(join, gains=still))

    def pick(self, state: State, held: bool) -> Controller:
        """The law for ``state`` (joining: the join speed), held or not."""
        if state is State.JOINING:
            return self.hold_join if held else self.join
        return self.hold if held else self.formation
