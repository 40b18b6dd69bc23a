"""A loopback swarm through its Zenoh router (``zenoh.topology = "router"``, the ``mtls``
profile: the router enforces the per-drone rules), and the router dying mid-flight.

:class:`~companion.ground.rehearsal.SwarmRun` starts ``companion router`` itself (the test
tooling, as the demo does). Three drones take off and form through it; the router is killed
(SIGKILL: no goodbye on any link) in formation. Every drone loses every other at once — a
partition: the formation holds (nobody moves into anyone's slot) — and when the router is back,
within ``safety.orphan_timeout_s``, they hear each other again and fly on; the operator's
``land`` ends it. Judged from the SITL's truth: nobody ever closer than
``safety.min_separation_m`` to anyone, landed or not; every companion exits 0.
"""

from __future__ import annotations

import signal
import time

import pytest

from companion.commands.demo import secure_demo_config
from companion.config.load import load_config
from companion.flight.machine import State
from tests.swarm_fixtures import closest_flying_m, swarm_run, write_config

pytestmark = pytest.mark.slow

DRONES = 3
OUTAGE_S = 3.0


@pytest.mark.timeout(180)
def test_a_router_killed_in_formation_holds_the_swarm_and_it_flies_on_when_it_is_back(tmp_path):
    plain = write_config(tmp_path, 'topology = "router"\n')  # (into its [zenoh] table)
    cfg_path = secure_demo_config(plain, DRONES, tmp_path / "secure")
    run = swarm_run(cfg_path, DRONES, tmp_path / "run")
    t0 = time.monotonic()
    try:
        run.start()
        assert list(run.routers) == [0]
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 60.0), run.progress_line()
        t_formed = time.monotonic() - t0
        run.stop_router(0, signal.SIGKILL)
        assert run.router_exits[0] == -signal.SIGKILL
        time.sleep(OUTAGE_S)
        assert all(p.poll() is None for p in run.procs.values()), run.progress_line()
        run.start_router(0)
        back = time.monotonic()
        rejoined = run.wait_until(
            lambda: run.all_in(State.FORMATION)
            and all(s.n_live == DRONES for s in run.roster().values()), 15.0)
        healed_s = time.monotonic() - back
        assert rejoined, run.progress_line()
        run.wait_until(lambda: False, 5.0)  # flying on as one swarm again
        assert run.command("land"), "nobody heard the land command"
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    outputs = {i: (run.out / f"companion-{i}.out").read_text() for i in run.procs}
    closest = closest_flying_m(run)
    want = load_config(cfg_path).safety.min_separation_m
    print(f"\nrouter killed {t_formed:.0f} s in (all in formation), back after {OUTAGE_S:g} s; "
          f"all three in formation and hearing each other {healed_s:.1f} s after; closest "
          f"approach {closest:.2f} m (SITL truth, ground included); {time.monotonic() - t0:.0f} "
          "s in all")
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    for i, out in outputs.items():  # each saw the others lost at once, and held
        assert "lost in the air" in out and "the formation holds" in out, (i, out[-2000:])
    assert run.router_exits[0] == 0  # the restarted router stopped cleanly at the end
    assert closest >= want, closest
