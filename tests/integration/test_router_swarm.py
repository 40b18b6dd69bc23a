"""A loopback swarm through its Zenoh routers (``zenoh.topology = "router"``, the ``mtls``
profile: the routers enforce the per-drone rules), and the routers dying mid-flight.

:class:`~companion.ground.rehearsal.SwarmRun` starts ``companion router`` itself (the test
tooling, as the demo does). Three drones take off and form through two linked routers; one is
killed (SIGKILL: no goodbye on any link) in formation, and its clients fail over to the other;
then that one is killed too. Every drone loses every other at once — a partition: the
formation holds (nobody moves into anyone's slot) — and when the routers are back, within
``safety.orphan_timeout_s``, they hear each other again and fly on; the operator's ``land``
ends it. Judged from the SITL's truth: nobody ever closer than
``safety.min_separation_m`` to anyone, landed or not; every companion exits 0.
"""

from __future__ import annotations

import signal
import time

import pytest

from companion.commands.demo import secure_demo_config
from companion.config.load import load_config
from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from tests.swarm_fixtures import closest_flying_m, swarm_run, write_config

pytestmark = pytest.mark.slow

DRONES = 3
OUTAGE_S = 3.0


def whole(run: SwarmRun) -> bool:
    """Every drone in formation, each hearing all three."""
    return run.all_in(State.FORMATION) and all(s.n_live == DRONES for s in run.roster().values())


@pytest.mark.timeout(180)
def test_routers_killed_in_formation_fail_over_then_hold_the_swarm_until_they_are_back(tmp_path):
    """Two linked routers (``zenoh.routers = 2``): drone 2 and the watcher are router 0's
    clients, drones 1 and 3 router 1's. Router 0 killed: its clients re-dial router 1 and the
    swarm stays whole in formation. Router 1 killed too: nobody hears anybody — the formation
    holds — until both are back."""
    plain = write_config(tmp_path, 'topology = "router"\nrouters = 2\n')  # (its [zenoh])
    cfg_path = secure_demo_config(plain, DRONES, tmp_path / "secure")
    run = swarm_run(cfg_path, DRONES, tmp_path / "run")
    t0 = time.monotonic()
    try:
        run.start()
        assert list(run.routers) == [0, 1]
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 60.0), run.progress_line()
        t_formed = time.monotonic() - t0
        run.stop_router(0, signal.SIGKILL)
        assert run.router_exits[0] == -signal.SIGKILL
        t_cut = time.monotonic()
        assert run.wait_until(lambda: whole(run), 5.0), run.progress_line()
        failover_s = time.monotonic() - t_cut
        run.stop_router(1, signal.SIGKILL)
        time.sleep(OUTAGE_S)
        assert all(p.poll() is None for p in run.procs.values()), run.progress_line()
        back = time.monotonic()
        run.start_routers()
        assert run.wait_until(lambda: whole(run), 15.0), run.progress_line()
        healed_s = time.monotonic() - back
        run.wait_until(lambda: False, 2.0)  # flying on as one swarm again
        assert run.command("land"), "nobody heard the land command"
        codes = run.wait_exit(60.0)
    finally:
        run.stop()
    outputs = {i: (run.out / f"companion-{i}.out").read_text() for i in run.procs}
    closest = closest_flying_m(run)
    want = load_config(cfg_path).safety.min_separation_m
    print(f"\nrouter 0 killed {t_formed:.0f} s in (all in formation): whole again through "
          f"router 1 after {failover_s:.1f} s; router 1 killed, both back after {OUTAGE_S:g} s: "
          f"whole again {healed_s:.1f} s after they were started; closest approach "
          f"{closest:.2f} m (SITL truth, ground included); {time.monotonic() - t0:.0f} s in all")
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    for i, out in outputs.items():  # each saw the others lost at once, and held
        assert "lost in the air" in out and "the formation holds" in out, (i, out[-2000:])
    assert run.router_exits == {0: 0, 1: 0}  # the restarted routers stopped cleanly at the end
    assert closest >= want, closest
