"""Three real companions fly the formation on the multirotor model (``sitl --model multirotor``).

Real mavsdk, real Zenoh, the bundled SITL over loopback UDP; the airframe is PX4 SIH's quad
flown through PX4's cascade, in a 2 m/s wind with turbulence and downwash, positions from the
RTK profile, the companions sending pva setpoints (PX4's cascade closes the loop; on
acceleration setpoints the leaving legs wait out their 60 s timeout on this airframe, see
docs/airframe.md). Asserted from the SITL's ground truth: every drone took off, they formed,
landed and disarmed, and no two came closer than 1 m in the air. How well the companion's
control law tracks on a real airframe is measured (``companion analyze``), not asserted here.
About 45 s.
"""

from __future__ import annotations

import pytest

from companion.flight.machine import State
from tests.swarm_fixtures import closest_flying_m, swarm_run, truth_rows, write_config

SITL_ARGS = ["--model", "multirotor", "--wind", "2", "--sensing", "rtk", "--seed", "3"]


@pytest.mark.timeout(240)
def test_three_companions_take_off_form_and_land_on_the_airframe(tmp_path):
    extra = '[flight]\nshutdown_timeout_s = 40.0\n[control]\nsetpoint = "pva"\n'
    run = swarm_run(write_config(tmp_path, extra), 3, tmp_path / "run", sitl_args=SITL_ARGS)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        run.wait_until(lambda: False, 5.0)
        assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    assert codes == {1: 0, 2: 0, 3: 0}, run.progress_line()
    rows = truth_rows(run)
    for sysid in ("1", "2", "3"):
        mine = [r for r in rows if r["sysid"] == sysid]
        assert min(float(r["d_m"]) for r in mine) < -1.0  # took off
        assert mine[-1]["armed"] == "0" and mine[-1]["landed"] == "1"  # down and disarmed
    assert closest_flying_m(run) >= 1.0
    assert run.sitl_exit["min_separation_flying_m"] >= 1.0, run.sitl_exit
