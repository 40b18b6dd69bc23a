"""Companions whose wall clocks disagree by up to a minute fly as synchronised ones.

Real processes on the real stack, the two swarms flown side by side; each companion's wall
clock is shifted with libfaketime, preloaded into the companion itself (``FAKETIME``,
``DONT_FAKE_MONOTONIC=1``: its monotonic clock untouched, as on a computer that booted without
network time). Not through the ``faketime`` command: that forks, and the PID a test keeps
would be the wrapper's, which a SIGKILL ends while the companion flies on. Spacing is judged
from the SITL's ground truth (phases of the true positions), and the flight logs of the skewed
swarm must analyse across drones.
"""

from __future__ import annotations

import glob
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.config.load import load_config
from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from companion.law.ops import ARRAY
from companion.link.swarm.certs import write_swarm_keys
from tests.swarm_fixtures import side_by_side, swarm_run, truth_rows, write_config

LIBFAKETIME = next(iter(sorted(glob.glob("/usr/lib/*/faketime/libfaketime.so.1")
                               + glob.glob("/usr/lib/faketime/libfaketime.so.1"))), None)
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(LIBFAKETIME is None,
                                 reason="libfaketime is not installed (apt-get install faketime)")]
OFFSETS_S = {1: 0.0, 2: -60.0, 3: -2.0, 4: 2.0, 5: 60.0}


def shifted_clock(offset_s: float) -> dict[str, str]:
    """The environment that shifts a process's wall clock by ``offset_s`` (none for 0)."""
    if not offset_s:
        return {}
    assert LIBFAKETIME is not None
    return {"LD_PRELOAD": LIBFAKETIME, "FAKETIME": f"{offset_s:+g}s", "DONT_FAKE_MONOTONIC": "1"}


def truth_spacing_error_pct(run: SwarmRun, t0_s: float, t1_s: float) -> float:
    """Largest |gap − 2π/N| / (2π/N) of the true positions' phases over [t0, t1] (median
    over time of the per-sample worst gap)."""
    ctl = load_config(run.config_path).controller()
    by_t: dict[float, dict[int, tuple[float, float, float]]] = {}
    for r in truth_rows(run):
        t = float(r["t_s"])
        if t0_s <= t <= t1_s:
            by_t.setdefault(round(t, 2), {})[int(r["sysid"])] = (
                float(r["n_m"]), float(r["e_m"]), float(r["d_m"]))
    n = run.drones
    target = 2 * math.pi / n
    worst = []
    for pos in by_t.values():
        if len(pos) != n:
            continue
        p = np.array(list(pos.values()))
        ph = np.sort(np.mod(ctl.phase(p[:, 0], p[:, 1], p[:, 2], ARRAY), 2 * math.pi))
        gaps = np.diff(np.append(ph, ph[0] + 2 * math.pi))
        worst.append(float(np.max(np.abs(gaps - target)) / target * 100.0))
    return float(np.median(worst))


def fly(tmp_path: Path, offsets: dict[int, float], base_port: int
        ) -> tuple[SwarmRun, float, dict]:
    run = swarm_run(write_config(tmp_path), len(offsets), tmp_path / "run",
                    env=lambda i: shifted_clock(offsets.get(i, 0.0)), base_port=base_port)
    try:
        run.start()
        assert run.sitl is not None
        ready = run.sitl.ready_monotonic
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        time.sleep(25.0)
        t1 = time.monotonic() - ready
        assert run.all_in(State.FORMATION)
        assert all(s.n_live == len(offsets) for s in run.roster().values())  # nobody dropped
        assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    assert codes == dict.fromkeys(offsets, 0)
    return run, truth_spacing_error_pct(run, t1 - 10.0, t1), run.sitl_exit


@pytest.mark.solo
@pytest.mark.timeout(420)
def test_clocks_a_minute_apart_fly_as_synchronised_ones(tmp_path):
    (_, synced_err, synced_exit), (skewed, skewed_err, skewed_exit) = side_by_side(
        lambda base: fly(tmp_path / "synced", dict.fromkeys(OFFSETS_S, 0.0), base),
        lambda base: fly(tmp_path / "skewed", OFFSETS_S, base), drones=len(OFFSETS_S))
    print(f"\ntruth spacing error over the last 10 s of formation: synchronised "
          f"{synced_err:.2f} %, clocks offset {sorted(OFFSETS_S.values())} s: {skewed_err:.2f} %"
          f"; min airborne separation {synced_exit['min_separation_flying_m']:.2f} / "
          f"{skewed_exit['min_separation_flying_m']:.2f} m")
    assert skewed_err < 5.0 and skewed_err == pytest.approx(synced_err, abs=2.0)
    assert skewed_exit["min_separation_flying_m"] > 0.5
    # the logs of the skewed swarm analyse across drones (one swarm clock in every file)
    s = skewed.summary()
    assert s.agents == len(OFFSETS_S) and s.final_spacing_error_pct is not None
    assert s.final_spacing_error_pct < 5.0, s
    # while drones join, and as they land and leave, the median of the clocks heard moves among
    # the three middle ones (−2, 0, +2 s): a minute off is 58–62 s off that
    def last_clock_note(i: int) -> str:
        lines = (skewed.out / f"companion-{i}.out").read_text().splitlines()
        return ([x for x in lines if ": clock: " in x] or [""])[-1]

    assert re.search(r"wall clock is \+(5[89]|6[0-2])\.\d s off", last_clock_note(5))
    assert re.search(r"wall clock is -(5[89]|6[0-2])\.\d s off", last_clock_note(2))
    assert "wall clock is" not in last_clock_note(1)


def test_a_clock_far_behind_the_certificates_is_named_before_anything_connects(tmp_path):
    """A computer 800 days behind (no real-time clock, no time sync): the certificates are
    dated back 730 days, so this one is refused at load, and the line names the clock."""
    write_swarm_keys(tmp_path / "keys", "t", [1], ["operator"])
    cfg = write_config(tmp_path, '[security]\nprofile = "mtls"\nkeys_dir = "keys"\n')
    done = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(cfg),
                           "--id", "1", "--connect", "udpin://127.0.0.1:9"],
                          env={**os.environ, **shifted_clock(-800 * 86400.0)},
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("config error: security.keys_dir: ") and (
        "ca.pem is not valid yet by this computer's clock: the clock says") in line, line
