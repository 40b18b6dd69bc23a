"""Faults on the real stack (SITL + companions over UDP and Zenoh), judged from the SITL's
ground truth: no two airborne vehicles closer than ``safety.min_separation_m``."""

from __future__ import annotations

import signal
import time

import pytest

from companion.config import load_config
from companion.demo import SwarmRun
from companion.flight.machine import State
from tests.swarm_fixtures import closest_airborne_m, write_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_a_dead_or_frozen_companion_leaves_an_obstacle_nobody_flies_through(tmp_path, how):
    run = SwarmRun(write_config(tmp_path, "[safety]\norphan_timeout_s = 15.0\n"), 4,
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
        holding = [i for i, s in run.roster().items() if i != 2]
        assert holding == [1, 3, 4] or sorted(holding) == [1, 3, 4]
        # the others hold the formation, then (the orphan hovers: orphan_action = hold) land
        codes = {i: run.procs[i].wait(60) for i in (1, 3, 4)}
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
    after = closest_airborne_m(run, t_fault)
    print(f"\n{how}: closest approach after the fault {after:.2f} m (truth)")
    assert after >= want, after


@pytest.mark.timeout(300)
def test_a_mavlink_cut_ends_in_a_landing_that_is_retried_until_it_happens(tmp_path):
    run = SwarmRun(write_config(tmp_path), 3, tmp_path / "run",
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
    assert run.sitl_exit["min_separation_airborne_m"] >= 1.0, run.sitl_exit
