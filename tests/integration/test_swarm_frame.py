"""The swarm frame on the real stack: per-vehicle GPS origins fly like one shared origin.

Two 3-drone flights of the same swarm, flown side by side: the SITL with ``--local-origin
shared`` and the swarm in ``frame.mode = "local"``, beside ``--local-origin spawn`` (every
vehicle's LOCAL_POSITION_NED from its own spawn point, like PX4 on GPS) and ``frame.mode =
"geodetic"`` with ``frame.origin`` = the SITL's ``--home``. Compared on the SITL's ground
truth (shared frame): the formation centre (mean true position over the formation phase), the
final spacing error (flight logs) and the minimum airborne separation.
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

import pytest

from companion.flight.machine import State
from tests.integration.test_companion_swarm import write_config
from tests.swarm_fixtures import side_by_side, swarm_run

pytestmark = pytest.mark.slow

HOME = (47.397742, 8.545594, 488.0)
DRONES = 3
PHASE_RATE_RAD_S = 0.2  # control.phase_rate_rad_s of the default config
#: Evenly spaced drones' centroid repeats every period / DRONES: averaging over a whole number
#: of those makes the centre the curve's, not a snapshot of where on it the drones happen to be.
FORMATION_S = 2 * (2 * math.pi / PHASE_RATE_RAD_S) / DRONES


def frame_table(geodetic: bool) -> str:
    if geodetic:
        return f'[frame]\nmode = "geodetic"\norigin = [{HOME[0]}, {HOME[1]}, {HOME[2]}]\n'
    return '[frame]\nmode = "local"\n'


def truth_centre(truth: Path, t0_s: float, t1_s: float) -> tuple[float, float, float]:
    """Mean true position (shared NED) of every vehicle over ``t0_s ≤ t_s ≤ t1_s``."""
    sums, n = [0.0, 0.0, 0.0], 0
    with truth.open() as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        for r in rows:
            if t0_s <= float(r["t_s"]) <= t1_s:
                for k, key in enumerate(("n_m", "e_m", "d_m")):
                    sums[k] += float(r[key])
                n += 1
    assert n > 0
    return sums[0] / n, sums[1] / n, sums[2] / n


def fly(tmp_path: Path, geodetic: bool, base_port: int) -> dict[str, object]:
    name = "geodetic" if geodetic else "shared"
    origin = "spawn" if geodetic else "shared"
    home = ",".join(str(x) for x in HOME)
    folder = tmp_path / name
    folder.mkdir()
    run = swarm_run(write_config(folder, frame_table(geodetic)), DRONES, folder / "run",
                    sitl_args=["--local-origin", origin, "--home", home], base_port=base_port)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        assert run.sitl is not None
        ready = run.sitl.ready_monotonic
        t0 = time.monotonic() - ready
        run.wait_until(lambda: False, FORMATION_S + 0.5)
        t1 = t0 + FORMATION_S
        assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    if geodetic:  # each drone said where its own origin lies in the swarm frame
        out = (run.out / "companion-2.out").read_text()
        assert "frame: GPS global origin" in out, out
    return {"centre": truth_centre(run.out / "truth.csv", t0, t1),
            "spacing_pct": run.summary().final_spacing_error_pct,
            "min_sep_m": run.sitl_exit["min_separation_flying_m"]}


@pytest.mark.timeout(480)
def test_per_vehicle_origins_in_geodetic_mode_match_a_shared_origin(tmp_path):
    shared, geo = side_by_side(lambda base: fly(tmp_path, False, base),
                               lambda base: fly(tmp_path, True, base), drones=DRONES)
    sc, gc = shared["centre"], geo["centre"]
    offset_m = sum((a - b) ** 2 for a, b in zip(sc, gc, strict=True)) ** 0.5  # type: ignore
    for name, f in (("shared", shared), ("geodetic", geo)):
        c = f["centre"]
        print(f"{name}: formation centre N {c[0]:+.3f} E {c[1]:+.3f} D {c[2]:+.3f} m, "  # type: ignore
              f"final spacing error {f['spacing_pct']:.3f} %, "
              f"min separation (airborne) {f['min_sep_m']:.3f} m")
    print(f"centre offset geodetic vs shared: {offset_m:.3f} m")
    assert offset_m < 0.2
    for f in (shared, geo):
        assert f["spacing_pct"] is not None and f["spacing_pct"] < 5.0, f  # type: ignore
        assert f["min_sep_m"] > 0.5, f  # type: ignore
