"""Helpers for the real-stack swarm tests: a swarm TOML of one's own, and the SITL's truth."""

from __future__ import annotations

import csv
import math
import uuid
from pathlib import Path

from companion.demo import SwarmRun
from swarm_sitl.testing import free_tcp_base


def write_config(tmp_path: Path, extra: str = "", name: str = "swarm.toml") -> Path:
    """A swarm TOML with a unique swarm name and free Zenoh ports (tests can run side by side);
    ``extra`` is appended (more tables)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = tmp_path / name
    cfg.write_text(f'[swarm]\nname = "t{uuid.uuid4().hex[:10]}"\n'
                   f"[zenoh]\nport_base = {free_tcp_base(17)}\n{extra}")
    return cfg


def truth_rows(run: SwarmRun) -> list[dict[str, str]]:
    """The SITL's ground-truth log of ``run`` (see README "Ground-truth log")."""
    with (run.out / "truth.csv").open() as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def closest_airborne_m(run: SwarmRun, since_s: float = 0.0) -> float:
    """Closest approach of two airborne vehicles in the truth log from ``since_s`` on."""
    by_t: dict[str, list[tuple[float, float, float]]] = {}
    for r in truth_rows(run):
        if float(r["t_s"]) >= since_s and r["landed"] == "0":
            by_t.setdefault(r["t_s"], []).append(
                (float(r["n_m"]), float(r["e_m"]), float(r["d_m"])))
    return min((math.dist(a, b) for pts in by_t.values() for i, a in enumerate(pts)
                for b in pts[i + 1:]), default=math.inf)
