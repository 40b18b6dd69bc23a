"""The real autopilot of one drone: MAVSDK at the drone's MAVLink URL, in the swarm frame."""

from __future__ import annotations

from collections.abc import Callable

from companion.config.schema import SwarmConfig
from companion.link.autopilot.protocol import Autopilot, GlobalOrigin


def mavlink_url(cfg: SwarmConfig, drone_id: int) -> str:
    """``mavlink.url`` with ``{port}`` = ``base_port + id − 1`` (PX4 SITL: 14540 + instance)."""
    return cfg.mavlink.url.replace("{port}", str(cfg.mavlink.base_port + drone_id - 1))


def real_autopilot(cfg: SwarmConfig, drone_id: int, url: str | None,
                   say: Callable[[str], None], *, forward: bool = True) -> Autopilot:
    """MAVSDK to drone ``drone_id``'s autopilot (``url`` overrides ``mavlink.url``), in the
    swarm frame (README "Frames"); ``forward``: to ``mavlink.forward_url`` too, if set."""
    from companion.link.autopilot.mavsdk_autopilot import MavsdkAutopilot

    autopilot: Autopilot = MavsdkAutopilot(
        url or mavlink_url(cfg, drone_id), system_id=cfg.mavlink.system_id, say=say,
        forward_url=cfg.mavlink.forward_url if forward else None)
    origin = cfg.frame.origin if cfg.frame.mode == "geodetic" else None
    if origin is not None:  # positions into the swarm frame
        from companion.link.autopilot.framed import FramedAutopilot  # (pymap3d: geodetic only)

        autopilot = FramedAutopilot(autopilot, GlobalOrigin(*origin), say=say)
    return autopilot
