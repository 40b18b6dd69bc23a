"""Faults on the real stack (SITL + companions over UDP and Zenoh), judged from the SITL's
ground truth: no two airborne vehicles closer than ``safety.min_separation_m``."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time

import pytest

from companion.config.load import load_config
from companion.flight.machine import State
from companion.ground.status_table import swarm_rows
from tests.swarm_fixtures import (
    closest_flying_between_m,
    closest_flying_m,
    spacing_error_pct,
    swarm_run,
    truth_rows,
    truth_time_s,
    write_config,
)

pytestmark = pytest.mark.slow


@pytest.mark.timeout(300)
@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_a_dead_or_frozen_companion_leaves_an_obstacle_nobody_flies_through(tmp_path, how):
    run = swarm_run(write_config(tmp_path, "[safety]\norphan_timeout_s = 15.0\n"), 4,
                    tmp_path / "run")
    try:
        run.start()
        assert run.sitl is not None
        ready = run.sitl.ready_monotonic
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        time.sleep(5.0)
        t_fault = time.monotonic() - ready
        run.procs[2].send_signal(signal.SIGKILL if how == "SIGKILL" else signal.SIGSTOP)
        time.sleep(3.0)
        assert sorted(i for i in run.roster() if i != 2) == [1, 3, 4]
        # the others hold the formation, then (its PX4 holds the orphan: it hovers) land
        codes = {i: run.procs[i].wait(60) for i in (1, 3, 4)}
        took_s = time.monotonic() - ready - t_fault
    finally:
        if how == "SIGSTOP" and run.procs[2].poll() is None:
            run.procs[2].send_signal(signal.SIGCONT)
        run.stop()
    assert codes == {1: 0, 3: 0, 4: 0}
    for i in (1, 3):
        out = (run.out / f"companion-{i}.out").read_text()
        assert "obstacle: drone 2 lost in the air" in out and "formation holds" in out
        assert "may still hover there" in out
    want = load_config(run.config_path).safety.min_separation_m
    after = closest_flying_m(run, t_fault)
    print(f"\n{how}: closest approach after the fault {after:.2f} m (truth, ground included); "
          f"the other three down {took_s:.0f} s after it")
    assert after >= want, after


@pytest.mark.timeout(200)
def test_a_companion_stalled_for_0_7_s_holds_in_px4_hold_instead_of_landing(tmp_path):
    """SIGSTOP for 0.7 s in formation: every thread of the companion stopped, its autopilot
    link's too, while PX4 streamed on; it holds (PX4 Hold), it does not fail safe."""
    run = swarm_run(write_config(tmp_path), 2, tmp_path / "run")
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        run.procs[2].send_signal(signal.SIGSTOP)
        time.sleep(0.7)
        run.procs[2].send_signal(signal.SIGCONT)
        assert run.wait_until(lambda: run.states().get(2) is State.HOLDING, 10.0), run.states()
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        if run.procs[2].poll() is None:
            run.procs[2].send_signal(signal.SIGCONT)
        run.stop()
    assert codes == {1: 0, 2: 0}, codes
    out = (run.out / "companion-2.out").read_text()
    assert "control loop stalled" in out and "holding (PX4 Hold)" in out, out[-2000:]
    assert "position_lost" not in out


@pytest.mark.timeout(300)
def test_a_mavlink_cut_ends_in_a_landing_that_is_retried_until_it_happens(tmp_path):
    run = swarm_run(write_config(tmp_path), 3, tmp_path / "run",
                    sitl_args=["--fault", "vehicle=1 at=30 link=cut for=3"])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 29.0), run.progress_line()
        assert run.procs[1].wait(60) == 1  # failsafe: landed, exit 1
        time.sleep(5.0)
        states = run.states()
        assert states.get(2) is State.FORMATION and states.get(3) is State.FORMATION
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    assert codes == {1: 1, 2: 0, 3: 0}
    out = (run.out / "companion-1.out").read_text()
    assert "sending it again" in out and "autopilot in LAND, as commanded" in out
    print(f"\nMAVLink cut: closest {run.sitl_exit['min_separation_flying_m']} m (truth, "
          "whole flight)")
    assert run.sitl_exit["min_separation_flying_m"] >= 1.0, run.sitl_exit


def modes_after(run, sysid: int, t0_s: float) -> list[str]:
    """Vehicle ``sysid``'s PX4 modes in the truth log from ``t0_s`` on, repeats collapsed."""
    out: list[str] = []
    for r in truth_rows(run):
        if int(r["sysid"]) == sysid and float(r["t_s"]) >= t0_s and r["mode"] not in out[-1:]:
            out.append(r["mode"])
    return out


@pytest.mark.timeout(200)
def test_a_degraded_position_accuracy_holds_the_drone_then_it_leaves_and_lands(tmp_path):
    """Vehicle 2's receiver reports eph 1 m from 40 s and its estimate wanders as much
    (``eph=1``; the positioning rule of three drones on the default dumbbell needs 0.24 m), so
    it really is off where it says: it holds (PX4 Hold), then leaves by the
    transit layers and lands, while the other two hold (it is an obstacle) with their guard
    4.5 m wider of it; as it leaves, the operator lands them too. Judged from the SITL's
    truth."""
    run = swarm_run(write_config(tmp_path, swarm="drones = [1, 2, 3]\n"), 3, tmp_path / "run",
                    sitl_args=["--fault", "vehicle=2 at=40 eph=1"])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 39.0), run.progress_line()
        assert run.wait_until(lambda: run.states().get(2) is State.LEAVING, 25.0), \
            run.progress_line()
        assert run.command("land")  # the others leave with it, their guard wide of it
        codes = run.wait_exit(90.0)  # (the others step aside of its descent first)
    finally:
        run.stop()
    assert codes == {1: 0, 2: 0, 3: 0}, codes
    modes = modes_after(run, 2, 40.0)
    assert modes[:3] == ["OFFBOARD", "HOLD", "OFFBOARD"] and "LAND" in modes, modes
    assert [r["landed"] for r in truth_rows(run) if r["sysid"] == "2"][-1] == "1"
    out2 = (run.out / "companion-2.out").read_text()
    assert "position accuracy degraded: eph 1.00 m" in out2, out2[-2000:]
    out1 = (run.out / "companion-1.out").read_text()
    assert "formation holds: drone 2 is out of formation in the air" in out1
    closest = closest_flying_m(run, 40.0)
    print(f"\naccuracy degraded: closest {closest:.2f} m after the fault (truth, ground "
          f"included); whole flight {run.sitl_exit['min_separation_flying_m']} m")
    assert closest >= load_config(run.config_path).safety.min_separation_m, closest
    assert run.sitl_exit["min_separation_flying_m"] >= 1.0, run.sitl_exit


@pytest.mark.timeout(300)
def test_telemetry_stopped_then_a_position_jump(tmp_path):
    """Vehicle 1's telemetry stops for 3 s at 40 s (its companion loses its position: failsafe
    land, the others hold while it is in the air, then fly on as three); vehicle 3's estimate
    jumps 1 m at 62 s (noted and flown on: the vehicle itself moves 1 m)."""
    run = swarm_run(write_config(tmp_path), 4, tmp_path / "run",
                    sitl_args=["--fault", "vehicle=1 at=40 telemetry=stop for=3",
                              "--fault", "vehicle=3 at=62 jump=1.0,0.0,0.0"])
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 39.0), run.progress_line()
        assert run.procs[1].wait(60) == 1  # failsafe: landed, exit 1
        time.sleep(max(0.0, 62.0 - truth_time_s(run)))  # (wait_until stops at an exit 1)
        wall_62 = time.time()
        time.sleep(max(0.0, 75.0 - truth_time_s(run)))
        wall_75 = time.time()
        states = run.states()
        assert all(states.get(i) is State.FORMATION for i in (2, 3, 4)), states
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    assert codes == {1: 1, 2: 0, 3: 0, 4: 0}, codes
    out1 = (run.out / "companion-1.out").read_text()
    assert "autopilot in LAND, as commanded" in out1
    assert "jumped" not in out1 and "LAND not allowed" not in out1  # not after the gap/landing
    out2 = (run.out / "companion-2.out").read_text()
    assert "formation holds: drone 1 is out of formation in the air" in out2, out2
    out3 = (run.out / "companion-3.out").read_text()
    jumps = [float(m) for m in re.findall(r"position estimate jumped ([\d.]+) m", out3)]
    assert len(jumps) == 1 and 0.9 <= jumps[0] <= 1.1, jumps  # (0.99 m: it flew meanwhile)
    want = load_config(run.config_path).safety.min_separation_m
    telemetry = closest_flying_between_m(run, 40.0, 62.0)
    jump = closest_flying_between_m(run, 62.0, 75.0)
    after_telemetry = spacing_error_pct(run, wall_62 - 5.0, wall_62)
    after_jump = spacing_error_pct(run, wall_75 - 5.0, wall_75)
    print(f"\ntelemetry stopped: closest {telemetry:.2f} m, spacing error after "
          f"{after_telemetry:.2f} %; position jump 1 m: closest {jump:.2f} m, spacing error "
          f"after {after_jump:.2f} % (truth)")
    assert min(telemetry, jump) >= want, (telemetry, jump)
    assert after_telemetry is not None and after_telemetry < 5.0
    assert after_jump is not None and after_jump < 5.0


@pytest.mark.timeout(300)
def test_a_killed_companion_restarted_in_the_air_rejoins_the_formation(tmp_path):
    """SIGKILL drone 2's companion mid-formation (its vehicle hovers: PX4's offboard loss),
    start it again 3 s later: it finds its vehicle armed and in the air, skips arming and
    take-off and rejoins; the others hold while it is out, then fly on as four."""
    run = swarm_run(write_config(tmp_path), 4, tmp_path / "run")
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        time.sleep(5.0)
        t_fault = truth_time_s(run)
        run.procs[2].send_signal(signal.SIGKILL)
        run.procs[2].wait(10)
        time.sleep(3.0)
        run.spawn(2)
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 60.0), run.progress_line()
        t_back = truth_time_s(run)
        time.sleep(10.0)
        wall_end = time.time()
        assert run.command("land")
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    assert codes == {1: 0, 2: 0, 3: 0, 4: 0}, codes
    out2 = (run.out / "companion-2.out").read_text()
    assert "armed and in the air already: rejoining the formation" in out2, out2
    out1 = (run.out / "companion-1.out").read_text()
    assert "obstacle: drone 2 lost in the air" in out1 and "obstacle: drone 2 is back" in out1
    want = load_config(run.config_path).safety.min_separation_m
    closest = closest_flying_m(run, t_fault)  # to the end: the landing included
    after = spacing_error_pct(run, wall_end - 5.0, wall_end)
    print(f"\nrestart: back in formation {t_back - t_fault:.1f} s after the kill; closest "
          f"{closest:.2f} m (truth), spacing error after {after} %")
    assert closest >= want, closest
    assert after is not None and after < 5.0, after


@pytest.mark.timeout(300)
def test_a_full_disk_in_flight_stops_the_log_not_the_flight(tmp_path):
    """The companions' log folder is a 120 MB tmpfs of the test's own (preflight wants 100 MB
    free); in formation it is filled to the last byte: each companion says once that its log
    stopped, flies on, lands on the operator's command and exits 3 (log incomplete). Root only
    (mount)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a small tmpfs")
    run = swarm_run(write_config(tmp_path), 3, tmp_path / "run")
    run.log_dir.mkdir(parents=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=120m", "tmpfs",
                              str(run.log_dir)], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        try:
            run.start()
            assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), \
                run.progress_line()
            time.sleep(3.0)
            t_full = truth_time_s(run)
            with contextlib.suppress(OSError), (run.log_dir / "filler").open("wb") as f:
                while True:
                    f.write(b"\0" * (1 << 20))
            time.sleep(10.0)
            rows = swarm_rows(run.watcher.roster_received(), run.watcher.live_ids(),
                              time.monotonic()) if run.watcher else []
            assert run.all_in(State.FORMATION), run.progress_line()
            assert run.command("land")
            codes = run.wait_exit(60.0)
        finally:
            run.stop()
        logs = [p.stat().st_size for p in run.log_dir.glob("agent-*.csv")]
    finally:
        subprocess.run(["umount", "-l", str(run.log_dir)], capture_output=True)
    assert codes == {1: 3, 2: 3, 3: 3}, codes
    assert len(logs) == 3 and all(size > 0 for size in logs)
    for i in (1, 2, 3):
        out = (run.out / f"companion-{i}.out").read_text()
        assert out.count("warning: flight log stopped, flying on") == 1, out
    want = load_config(run.config_path).safety.min_separation_m
    closest = closest_flying_m(run, t_full)
    errs = [r.spacing_error_pct for r in rows if r.spacing_error_pct is not None]
    print(f"\ndisk full: closest {closest:.2f} m after it (truth), spacing error "
          f"{max(errs):.2f} % 10 s later (roster)")
    assert closest >= want, closest
    assert errs and max(errs) < 5.0, errs


@pytest.mark.solo
@pytest.mark.timeout(480)
def test_ten_drones_join_from_the_spawn_grid_without_the_guard_converge_and_land(tmp_path):
    """Ten drones take off together from the SITL's grid (two rows of five, 2.5 m apart) onto
    a dumbbell sized for ten (radius 2 m: 1.2 m apart in formation) with ``swarm.drones``
    known: the deconflicted join (climb to one's own layer, cross, descend onto one's slot)
    never brings two closer than ``safety.min_separation_m`` and never wakes the guard; then
    the formation converges to even spacing (5 % and below) with sub-decimetre tracking, and
    all ten land on ``companion swarm land`` and exit 0."""
    cfg = write_config(tmp_path, "[curve]\nradius_m = 2.0\n",
                       swarm=f"drones = {list(range(1, 11))}\n")
    run = swarm_run(cfg, 10, tmp_path / "run")
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 240.0), run.progress_line()
        t_formed = truth_time_s(run)
        run.wait_until(lambda: False, 25.0)
        assert run.command("land")
        codes = run.wait_exit(120.0)
    finally:
        run.stop()
    assert codes == dict.fromkeys(range(1, 11), 0), codes
    guard = {}
    for i in range(1, 11):
        out = (run.out / f"companion-{i}.out").read_text()
        assert "join: descend onto its slot" in out, out
        found = re.search(r"separation guard active (\d+) times", out)
        assert found is not None, out
        guard[i] = int(found.group(1))
    want = load_config(run.config_path).safety.min_separation_m
    closest_join = closest_flying_between_m(run, 0.0, t_formed)
    print(f"\n10-drone join: in formation {t_formed:.1f} s after the SITL started; closest "
          f"{closest_join:.2f} m (truth); guard activations {guard}")
    assert closest_join >= want, closest_join
    assert guard == dict.fromkeys(range(1, 11), 0), guard
    s = run.summary()
    assert s.agents == 10
    assert s.time_to_spacing_5pct_s is not None, s
    assert s.final_spacing_error_pct is not None and s.final_spacing_error_pct < 5.0, s
    for agent, r in s.rmse_m.items():
        assert max(r.values()) < 0.1, (agent, r)
    assert s.latency_ms_median is not None and s.latency_ms_median < 25.0, s
    assert run.sitl_exit["min_separation_flying_m"] > 0.5, run.sitl_exit
