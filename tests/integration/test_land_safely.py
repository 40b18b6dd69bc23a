"""Every land ends on the ground by a safe path, orphans planned by what their PX4 will do,
commands that survive a wrong clock — on the real stack, judged from the SITL's ground truth
counting the ground (a flying vehicle and any other, landed or not)."""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from tests.swarm_fixtures import closest_flying_m, swarm_run, truth_time_s, write_config

pytestmark = pytest.mark.slow

FAKETIME = shutil.which("faketime")


def companion_cli(*args: str, fast_s: float = 0.0) -> subprocess.CompletedProcess[str]:
    """``companion …`` as a subprocess; ``fast_s``: on a computer whose clock is that fast
    (libfaketime)."""
    cmd = [sys.executable, "-m", "companion", *args]
    if fast_s:
        assert FAKETIME is not None
        cmd = [FAKETIME, "-f", f"+{fast_s:g}s", *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def stacked(run: SwarmRun, within_m: float = 0.4) -> tuple[int, int] | None:
    """Two drones of the formation one above the other (closer than ``within_m`` sideways)."""
    pos = {i: s.pos_ned_m for i, s in run.roster().items()
           if s.flight_state == int(State.FORMATION)}
    ids = sorted(pos)
    for k, i in enumerate(ids):
        for j in ids[k + 1:]:
            a, b = pos[i], pos[j]
            if math.hypot(a[0] - b[0], a[1] - b[1]) < within_m and abs(a[2] - b[2]) > 1.0:
                return i, j
    return None


def poll(done, timeout_s: float) -> bool:
    """Wait for ``done()`` (SwarmRun.wait_until gives up at a companion's failure, which
    these tests cause on purpose)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if done():
            return True
        time.sleep(0.25)
    return done()


def out_of(run: SwarmRun, i: int) -> str:
    return (run.out / f"companion-{i}.out").read_text()


@pytest.mark.timeout(300)
@pytest.mark.skipif(FAKETIME is None, reason="needs libfaketime (apt install faketime; .ci/run "
                    "installs it)")
def test_hold_at_the_crossing_then_land_from_a_laptop_whose_clock_stepped(tmp_path: Path):
    """Four drones on the dumbbell. The operator's hold — from a laptop 10 min fast — comes
    while two are stacked at the crossing; 6 s later the same operator's land from a correct
    clock. Both are acknowledged by every drone (no clock decides), and the land resumes
    offboard and leaves by the layers: nobody comes down onto the drone below (land in
    place put them 0.10 m apart)."""
    run = swarm_run(write_config(tmp_path, swarm="drones = [1, 2, 3, 4]\n"), 4,
                    tmp_path / "run")
    cfg = str(run.config_path)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        assert run.wait_until(lambda: stacked(run) is not None, 30.0), "nobody stacked"
        pair = stacked(run)
        held = companion_cli("swarm", "hold", "--config", cfg, fast_s=600.0)
        assert held.returncode == 0, held.stderr
        assert "acknowledged by drones: 1, 2, 3, 4" in held.stdout, held.stdout
        assert run.wait_until(lambda: run.all_in(State.HOLDING), 5.0), run.progress_line()
        time.sleep(6.0)
        t_land, w_land = truth_time_s(run), time.monotonic()
        landed = companion_cli("swarm", "land", "--config", cfg)
        assert landed.returncode == 0, landed.stderr
        assert "acknowledged by drones: 1, 2, 3, 4" in landed.stdout, landed.stdout
        codes = run.wait_exit(120.0)
        took_s = time.monotonic() - w_land
    finally:
        run.stop()
    assert codes == {1: 0, 2: 0, 3: 0, 4: 0}, codes
    for i in range(1, 5):
        assert "land: holding → leaving" in out_of(run, i)
    closest = closest_flying_m(run, t_land)
    print(f"\nhold at the crossing {pair}, then land: closest approach {closest:.2f} m "
          f"(SITL truth, ground included); whole flight "
          f"{run.sitl_exit['min_separation_flying_m']} m; everyone down {took_s:.0f} s after "
          "the land")
    assert closest >= run.cfg.safety.min_separation_m, closest


@pytest.mark.timeout(300)
def test_an_orphan_whose_px4_lands_it_is_a_column_until_down_then_the_rest_fly_on(tmp_path):
    """Every vehicle's PX4 lands an orphan (COM_OBL_RC_ACT 4) and the config says nothing: a
    killed companion's drone is its column down until it must be down, then the other three
    fly on as a formation of three; then all land."""
    run = swarm_run(write_config(tmp_path), 4, tmp_path / "run",
                    sitl_args=["--offboard-loss", "land"])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        time.sleep(3.0)
        t_kill = truth_time_s(run)
        run.procs[2].send_signal(signal.SIGKILL)
        assert poll(lambda: "must be down by now" in out_of(run, 1), 40.0)
        time.sleep(8.0)
        states = run.states()
        assert all(states.get(i) is State.FORMATION for i in (1, 3, 4)), states
        assert run.command("land")
        w_land = time.monotonic()
        codes = {i: run.procs[i].wait(90) for i in (1, 3, 4)}
        took_s = time.monotonic() - w_land
    finally:
        run.stop()
    assert codes == {1: 0, 3: 0, 4: 0}
    closest = closest_flying_m(run, t_kill)
    print(f"\norphan under Land: closest approach after the kill {closest:.2f} m (SITL truth, "
          f"ground included); the other three down {took_s:.0f} s after the land")
    assert closest >= run.cfg.safety.min_separation_m, closest


@pytest.mark.timeout(120)
def test_a_config_that_contradicts_the_vehicle_fails_preflight_and_nobody_arms(tmp_path):
    """``safety.orphan_action = "land"`` against vehicles whose PX4 holds an orphan: each
    drone's preflight fails px4.COM_OBL_RC_ACT, naming the value to set; nobody takes off."""
    run = swarm_run(write_config(tmp_path, '[safety]\norphan_action = "land"\n'), 2,
                    tmp_path / "run")
    try:
        run.start()
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    assert codes == {1: 1, 2: 1}, codes
    for i in (1, 2):
        out = out_of(run, i)
        assert ('fail px4.COM_OBL_RC_ACT: 5 (Hold) contradicts safety.orphan_action = "land": '
                "set COM_OBL_RC_ACT = 4 (Land)") in out, out[-2000:]
    assert run.sitl_exit.get("min_separation_flying_m") is None  # nobody flew


@pytest.mark.timeout(300)
def test_two_sigints_to_one_companion_and_the_other_drone_still_ends_on_the_ground(tmp_path):
    """Two drones; two SIGINTs to drone 1's companion (it commands PX4 Land and exits). Drone 2,
    alone with an orphan whose PX4 holds it, lands the swarm after the orphan timeout; it
    starts to leave hearing nobody, so it comes down where it is, nothing being below it (it
    was left hovering in PX4 Hold for ten minutes, an acknowledged land notwithstanding)."""
    run = swarm_run(write_config(tmp_path, "[safety]\norphan_timeout_s = 8.0\n"), 2,
                    tmp_path / "run")
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        w_sig = time.monotonic()
        run.procs[1].send_signal(signal.SIGINT)
        time.sleep(0.5)
        run.procs[1].send_signal(signal.SIGINT)
        assert run.procs[1].wait(30) == 1
        code = run.procs[2].wait(60)
        took_s = time.monotonic() - w_sig
    finally:
        run.stop()
    assert code == 0
    out = out_of(run, 2)
    assert "may still hover there (its PX4 holds an orphan)" in out
    assert "nothing below: landing where it is" in out and "landed: landing → done" in out
    print(f"\ntwo SIGINTs: closest approach {run.sitl_exit['min_separation_flying_m']} m (SITL "
          f"truth, ground included); both down {took_s:.0f} s after the first SIGINT")
    assert run.sitl_exit["min_separation_flying_m"] >= run.cfg.safety.min_separation_m
