"""Four real companions fly the formation on the multirotor model (``sitl --model multirotor``)
in field conditions, through the faults of docs/faults.md's airframe column.

Real mavsdk, real Zenoh, the bundled SITL over loopback UDP; the airframe is PX4 SIH's quad
flown through PX4's cascade, in a 5 m/s wind with its turbulence and downwash, positions from
the RTK profile, hover-thrust estimates off by σ = 5 %, the companions on the default pva
setpoints. In formation: vehicle 1's MAVLink cut for 3 s (its companion fails safe: land),
vehicle 2's telemetry stopped for 3 s (position lost: land), drone 3's companion killed (its
vehicle hovers: an orphan the last drone holds around, then lands beside). Asserted from the
SITL's ground truth: every drone took off, formed, and is down and disarmed but the orphan,
and no two came closer than ``safety.min_separation_m`` in the air, the whole flight. The
10-drone figures are ``python -m bench safety`` (docs/airframe.md). About 2 min.

That flight is marked ``field_wind`` and is not part of ``make test`` (the multirotor model
of four vehicles is the SITL's heaviest load, and the pool starves it); run it with
``pytest -m field_wind tests/integration/test_airframe_swarm.py`` (docs/airframe.md, "Safety on
the airframe", has its figures).
What CI flies on the airframe is the 3-drone formation below, in a 2 m/s wind.
"""

from __future__ import annotations

import signal
import time

import pytest

from companion.config.load import load_config
from companion.flight.machine import State
from tests.swarm_fixtures import closest_flying_m, swarm_run, truth_rows, truth_time_s, write_config

CUT_S, TELEMETRY_S = 45.0, 70.0  # s after the SITL is ready
SITL_ARGS = ["--model", "multirotor", "--wind", "5", "--sensing", "rtk", "--seed", "3",
             "--fault", f"vehicle=1 at={CUT_S:g} link=cut for=3",
             "--fault", f"vehicle=2 at={TELEMETRY_S:g} telemetry=stop for=3"]


@pytest.mark.timeout(240)
def test_three_companions_take_off_form_and_land_on_the_airframe(tmp_path):
    """3 drones, 2 m/s wind with turbulence and downwash, RTK, pva setpoints: all take off,
    form, land and disarm, and no two come closer than 1 m (SITL truth)."""
    extra = '[flight]\nshutdown_timeout_s = 40.0\n[control]\nsetpoint = "pva"\n'
    args = ["--model", "multirotor", "--wind", "2", "--sensing", "rtk", "--seed", "3"]
    run = swarm_run(write_config(tmp_path, extra), 3, tmp_path / "run", sitl_args=args)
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


@pytest.mark.field_wind
@pytest.mark.timeout(300)
def test_four_companions_fly_the_faults_on_the_airframe_in_field_wind(tmp_path):
    extra = ("[flight]\nshutdown_timeout_s = 40.0\n[safety]\norphan_timeout_s = 10.0\n"
             '[control]\nsetpoint = "pva"\n')
    sitl_toml = tmp_path / "sitl.toml"
    sitl_toml.write_text("[airframe]\nhover_thrust_error = 0.05\n")
    run = swarm_run(write_config(tmp_path, extra), 4, tmp_path / "run",
                    sitl_args=["--config", str(sitl_toml), *SITL_ARGS])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), CUT_S - 5.0), \
            run.progress_line()
        assert run.procs[1].wait(TELEMETRY_S + 5.0 - truth_time_s(run)) == 1  # failsafe: land
        assert run.procs[2].wait(40.0) == 1  # position lost: land
        end = time.monotonic() + 20.0  # (wait_until stops at an exit 1)
        while time.monotonic() < end and any(run.states().get(i) is not State.FORMATION
                                             for i in (3, 4)):
            time.sleep(0.25)
        assert all(run.states().get(i) is State.FORMATION for i in (3, 4)), run.states()
        run.procs[3].send_signal(signal.SIGKILL)
        assert run.procs[4].wait(60.0) == 0  # held around the orphan, then landed
        time.sleep(1.0)
    finally:
        run.stop()
    out4 = (run.out / "companion-4.out").read_text()
    assert "obstacle: drone 3 lost in the air" in out4 and "may still hover there" in out4
    rows = truth_rows(run)
    for sysid in ("1", "2", "3", "4"):
        mine = [r for r in rows if r["sysid"] == sysid]
        assert min(float(r["d_m"]) for r in mine) < -1.0  # took off
        if sysid != "3":  # (3: the orphan, hovering)
            assert mine[-1]["armed"] == "0" and mine[-1]["landed"] == "1"  # down, disarmed
    want = load_config(run.config_path).safety.min_separation_m
    closest = closest_flying_m(run)
    print(f"\nairframe, field wind, faults: closest approach {closest:.2f} m (truth, the whole "
          f"flight; SITL summary {run.sitl_exit.get('min_separation_flying_m')} m)")
    assert closest >= want
    assert run.sitl_exit["min_separation_flying_m"] >= want, run.sitl_exit
