"""What the page is told once, when it loads: the swarm's curve (sampled, local NED), its
geofence and its drones. Pure (numpy)."""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.config.schema import SwarmConfig

#: Points of the curve drawn in the views.
CURVE_POINTS = 240


def page_settings(cfg: SwarmConfig) -> dict[str, Any]:
    """The page's settings: ``curve`` ``[[n, e, d], …]`` m (closed: the last point is the first),
    ``fence`` (radius about the local origin and ceiling, m), ``swarm`` and ``drones``."""
    phi = np.linspace(0.0, 2.0 * np.pi, CURVE_POINTS + 1)
    p = cfg.make_curve().points(phi)
    n, e, d = cfg.curve_frame().to_ned(p[:, 0], p[:, 1], p[:, 2])
    curve = np.round(np.stack([n, e, d], axis=-1), 3).tolist()
    return {"swarm": cfg.swarm.name, "drones": list(cfg.swarm.drones), "curve": curve,
            "fence": {"radius_m": cfg.limits.geofence_radius_m,
                      "max_altitude_m": cfg.limits.geofence_max_altitude_m},
            "phase_rate_rad_s": cfg.control.phase_rate_rad_s}
