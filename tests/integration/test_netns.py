"""The field profiles flown as separate computers: one Linux network namespace per computer.

Each drone's companion runs in its own namespace, the bundled SITL (all vehicles, for the
ground truth), the operator's tools and — for the router profile — ``companion router`` in the
ground station's; a "Wi-Fi" namespace joins them with 10 % loss and 20 ms delay towards every
drone (:mod:`tests.netns` explains the topology, and why this kernel needs a userspace bridge
instead of ``tc netem``). The profiles are per-test copies of ``configs/field-mesh.toml`` and
``configs/field-router.toml`` with their Zenoh JSON5 files: fresh keys from ``companion keys``,
the test's ground-station address; the Wi-Fi interface is ``wlan0``, as shipped. Three drones
take off, join, fly 20 s of formation and land on the operator's ``land``; every companion
must exit 0, the spacing must converge (5 %) and the SITL's ground truth must keep them more
than 0.5 m apart in the air; the router profile's flight goes on into an outage of the
router. A rehearsal spread over three hosts (the SITL and the router on one, companions on
two others, 2 % loss + 10 ms) flies four drones. Skipped where namespaces cannot be made
(not root, no ``ip``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from companion.flight.machine import State
from tests.netns import Lab, unavailable_reason
from tests.netns_swarm import NetnsSwarmRun, field_swarm, land_everyone
from tests.swarm_fixtures import spacing_error_pct

pytestmark = pytest.mark.slow

DRONES = 3
LOSS_PCT, DELAY_MS = 10.0, 20.0
FORMATION_S = 20.0
HOSTS_LOSS_PCT, HOSTS_DELAY_MS = 2.0, 10.0  # a laptop LAN (with some loss)


@pytest.fixture
def lab(tmp_path: Path):
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"cannot make network namespaces here: {reason}")
    with Lab(DRONES, LOSS_PCT, DELAY_MS, tmp_path) as made:
        print(f"netns lab: {made.impairment}")
        yield made


def fly(lab: Lab, profile: str, tmp_path: Path, formation_s: float = FORMATION_S,
        host_of: dict[int, int] | None = None) -> tuple[NetnsSwarmRun, dict[int, int | None]]:
    run = field_swarm(lab, profile, tmp_path, host_of=host_of)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 150.0), run.progress_line()
        run.wait_until(lambda: False, formation_s)
        land_everyone(run)
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    return run, codes


def check_and_report(run: NetnsSwarmRun, codes: dict[int, int | None], what: str,
                     min_sep_m: float = 0.5) -> None:
    s, lab = run.summary(), run.lab
    sep_m = run.sitl_exit.get("min_separation_flying_m")
    print(f"{what} under {lab.loss_pct:g} % loss + {lab.delay_ms:g} ms delay ({lab.impairment}):"
          f" time to 5 % spacing {s.time_to_spacing_5pct_s} s, final spacing error "
          f"{s.final_spacing_error_pct} %, min separation (SITL truth, airborne) {sep_m} m, "
          f"sample→setpoint median {s.latency_ms_median} ms")
    assert codes == dict.fromkeys(range(1, run.drones + 1), 0), codes
    assert s.agents == run.drones
    assert s.time_to_spacing_5pct_s is not None, s
    assert s.final_spacing_error_pct is not None and s.final_spacing_error_pct < 5.0, s
    assert sep_m is not None and float(str(sep_m)) > min_sep_m, run.sitl_exit
    if run.with_router:
        assert run.router_exit == 0, (run.out / "router.out").read_text()


@pytest.mark.timeout(420)
def test_mesh_profile_flies_three_namespaced_drones_over_a_lossy_wifi(lab, tmp_path):
    run, codes = fly(lab, "field-mesh", tmp_path)
    check_and_report(run, codes, "field-mesh (peers, multicast scouting on wlan0)")


@pytest.mark.timeout(420)
def test_the_router_profile_forms_then_an_outage_and_the_operators_land_end_on_the_ground(
        lab, tmp_path):
    """Router profile, mTLS: three drones, clients of ``companion router``, form and fly 20 s
    of formation (spacing within 5 %, from their flight logs); then the router dies for 25 s
    (past the 8 s orphan timeout) and comes back. Every drone loses every other at once (a
    partition): they hold, then leave to land cut off — each comes down where it is once
    nothing is below it, or waits in the air and, hearing the swarm again, leaves by the
    layers; the operator's land ends it. Everyone on the ground, nobody closer than 1 m to
    anyone, landed or not (the drones were left in PX4 Hold, and the operator's land put one
    0.077 m from another)."""
    from tests.netns import NsProcess
    from tests.netns_swarm import NetnsSwarmRun

    run = field_swarm(lab, "field-router", tmp_path, {"safety": {"orphan_timeout_s": 8.0}})
    assert isinstance(run, NetnsSwarmRun)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 150.0), run.progress_line()
        run.wait_until(lambda: False, FORMATION_S)
        spacing = spacing_error_pct(run, time.time() - 5.0, time.time())
        assert run.router is not None
        t_cut = time.monotonic()
        run.router.stop()
        time.sleep(25.0)
        run.router = NsProcess(lab.gs, [sys.executable, "-m", "companion", "router",
                                        "--config", str(run.config_path)])
        run.router.line("router: ready", 30.0)
        time.sleep(10.0)
        up = [i for i, p in run.procs.items() if p.poll() is None]
        if up:  # (those that could come straight down during the outage have)
            land_everyone(run)
        codes = run.wait_exit(90.0)
        took_s = time.monotonic() - t_cut
    finally:
        run.stop()
    closest = run.sitl_exit.get("min_separation_flying_m")
    s = run.summary()
    print(f"field-router under {lab.loss_pct:g} % loss + {lab.delay_ms:g} ms delay: time to 5 % "
          f"spacing {s.time_to_spacing_5pct_s} s, spacing error over the 5 s before the cut "
          f"{spacing} %")
    print(f"router outage 25 s, then land: still flying when it was back: {up}; everyone down "
          f"{took_s:.0f} s after the cut; closest approach {closest} m (SITL truth, ground "
          "included)")
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    assert s.agents == DRONES and s.time_to_spacing_5pct_s is not None, s
    assert spacing is not None and spacing < 5.0, spacing
    assert closest is not None and float(str(closest)) >= 1.0, run.sitl_exit
    assert run.router_exit == 0, (run.out / "router.out").read_text()  # the one back


@pytest.mark.timeout(300)
def test_a_rehearsal_spread_over_three_hosts_flies_through_the_router(tmp_path):
    """The SITL (all four vehicles) and ``companion router`` on one host, two companions on
    each of two other hosts, dialling their vehicles over the impaired Wi-Fi (``udpout://`` to
    the SITL's address: its MAVLink ports are on every address of its host) and meeting only
    through the router (clients, mTLS): the multi-host rehearsal of docs/deploy.md on three
    namespaces. Four drones form, fly 10 s and land on the operator's ``land``."""
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"cannot make network namespaces here: {reason}")
    t0 = time.monotonic()
    with Lab(2, HOSTS_LOSS_PCT, HOSTS_DELAY_MS, tmp_path) as lab:
        run, codes = fly(lab, "field-router", tmp_path, formation_s=10.0,
                         host_of={1: 1, 2: 1, 3: 2, 4: 2})
    check_and_report(run, codes, f"three hosts, four drones ({time.monotonic() - t0:.0f} s in "
                     "all)", min_sep_m=1.0)
