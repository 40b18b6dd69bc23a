"""PNG figures of a flight, like the paper's: phase separation, x/y/z error, 3D trajectory.

Computing lives in :mod:`companion.analysis.summary`; this module only draws (matplotlib, Agg).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from companion.analysis.summary import ring_rows, time_zero
from companion.logs.flight_log import FlightLog

FIGURES = ("phase_separation.png", "tracking_error.png", "trajectory.png")


def write_plots(log: FlightLog, out_dir: str | Path) -> list[Path]:
    """Write the three figures into ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    c, t0 = log.columns, time_zero(log)
    t = c["t_s"] - t0
    ids = log.agent_ids()
    paths = []

    fig, ax = plt.subplots(figsize=(8, 4.5))
    form = ring_rows(log) & np.isfinite(c["lead_phase_rad"])
    for agent in ids:
        m = form & (c["id"] == agent)
        gap = (c["lead_phase_rad"][m] - c["phase_rad"][m]) % (2 * math.pi)
        ax.plot(t[m], gap, lw=1, label=f"{agent}")
    n_live = c["n_live"][form]
    if len(n_live):
        target = 2 * math.pi / np.bincount(n_live.astype(int)).argmax()
        ax.axhline(target, color="k", ls="--", lw=1, label="2π/N")
    ax.set(xlabel="time (s, 0 = consensus starts)", ylabel="gap to leading neighbour (rad)",
           title="Phase separation")
    if len(ids) <= 12:
        ax.legend(fontsize=7, ncol=2)
    paths.append(_save(fig, out / FIGURES[0]))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, (axis, name) in enumerate(zip("xyz", ("north", "east", "down"), strict=True)):
        for agent in ids:
            m = c["id"] == agent
            axes[k].plot(t[m], c[f"{axis}_m"][m] - c[f"{axis}d_m"][m], lw=1)
        axes[k].set_ylabel(f"{axis} error (m)\n({name})")
        axes[k].grid(alpha=0.3)
    axes[-1].set_xlabel("time (s, 0 = consensus starts)")
    axes[0].set_title("Position − reference")
    paths.append(_save(fig, out / FIGURES[1]))

    paths.append(_save_views(log, out / FIGURES[2]))
    return paths


def _span(values: np.ndarray) -> float:
    """The range of the finite ``values`` (at least 0.1 m)."""
    finite = values[np.isfinite(values)]
    return max(0.1, float(np.ptp(finite))) if len(finite) else 0.1


def _save_views(log: FlightLog, path: Path) -> Path:
    """3D on the left; on the right the top view (east–north, to scale) over the side view
    from the south (east–up), sharing the east axis."""
    c, ids = log.columns, log.agent_ids()
    n, e, up = c["x_m"], c["y_m"], -c["z_m"]
    fig = plt.figure(figsize=(12, 6))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.25], wspace=0.12, hspace=0.35,
                            left=0.02, right=0.97, bottom=0.09, top=0.93)
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    axy = fig.add_subplot(grid[0, 1])
    axz = fig.add_subplot(grid[1, 1], sharex=axy)
    for agent in ids:
        m = c["id"] == agent
        ax3.plot(e[m], n[m], up[m], lw=0.8)
        axy.plot(e[m], n[m], lw=0.8)
        axz.plot(e[m], up[m], lw=0.8)
    ax3.set(xlabel="east (m)", ylabel="north (m)", title="Trajectories")
    ax3.set_zlabel("up (m)")
    ax3.yaxis.set_major_locator(MaxNLocator(3))
    spans_m = (_span(e), _span(n), _span(up))
    ax3.set_box_aspect(tuple(max(s, 0.4 * max(spans_m)) for s in spans_m), zoom=0.9)
    axy.set(ylabel="north (m)", title="Top view", aspect="equal", adjustable="datalim")
    axz.set(xlabel="east (m)", ylabel="up (m)", title="Side view (from the south)")
    for ax in (axy, axz):
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
