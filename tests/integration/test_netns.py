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
than 0.5 m apart in the air. Skipped where namespaces cannot be made (not root, no ``ip``).
"""

from __future__ import annotations

import re
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from companion.demo import SwarmRun
from companion.flight.machine import State
from tests.netns import (
    GS_WIFI_ADDR,
    Lab,
    NsProcess,
    NsWatcher,
    cable_addrs,
    profile_copy,
    unavailable_reason,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

DRONES = 3
LOSS_PCT, DELAY_MS = 10.0, 20.0
FORMATION_S = 20.0
LEFT = (State.LEAVING, State.LANDING, State.DONE)
SITL_BASE_PORT = 14540  # each namespace has its own ports: the defaults are free


@pytest.fixture
def lab(tmp_path: Path):
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"cannot make network namespaces here: {reason}")
    with Lab(DRONES, LOSS_PCT, DELAY_MS, tmp_path) as made:
        print(f"netns lab: {made.impairment}")
        yield made


class NetnsSwarmRun(SwarmRun):
    """:class:`SwarmRun` with each computer in its own namespace of ``lab``: the SITL, the
    router (``router=True``) and the roster watcher in the ground station's, companion *i* in
    drone *i*'s, dialling its vehicle over the MAVLink cable (``udpout://``; the SITL replies
    to whoever last sent). Stopping is SwarmRun's, by PID, plus the router's."""

    def __init__(self, lab: Lab, config_path: Path, out_dir: Path, router: bool) -> None:
        super().__init__(config_path, lab.drones, out_dir)
        self.lab = lab
        self.with_router = router
        self.router: NsProcess | None = None
        self.router_exit: int | None = None
        self._outputs: list[NsProcess] = []

    def start(self) -> NetnsSwarmRun:
        py, gs = sys.executable, self.lab.gs
        self.out.mkdir(parents=True, exist_ok=True)
        sitl = NsProcess(gs, [py, "-m", "swarm_sitl", "--count", str(self.drones), "--host",
                              GS_WIFI_ADDR, "--base-port", str(SITL_BASE_PORT), "--gcs-port",
                              "0", "--truth-log", str(self.out / "truth.csv")])
        self.sitl = sitl  # type: ignore[assignment]  # stop() and output, as SitlProcess
        found = re.search(r"vehicle_local_ports=(\S+)", sitl.line("sitl: ready", 20.0))
        assert found is not None
        vehicle_ports = found.group(1).split(",")
        if self.with_router:
            self.router = NsProcess(gs, [py, "-m", "companion", "router", "--config",
                                         str(self.config_path)])
            self.router.line("router: ready", 30.0)
        self.watcher = NsWatcher(gs, self.config_path)  # type: ignore[assignment]
        for i, ns in self.lab.drone_ns.items():
            url = f"udpout://{cable_addrs(i)[0]}:{vehicle_ports[i - 1]}"
            proc = NsProcess(ns, [py, "-m", "companion", "run", "--config",
                                  str(self.config_path), "--id", str(i), "--connect", url,
                                  "--log-dir", str(self.log_dir), "--autostart"],
                             out=self.out / f"companion-{i}.out")
            self._outputs.append(proc)
            self.procs[i] = proc.proc
        return self

    def command(self, name: str, target_id: int | None = None) -> bool:
        """``companion swarm NAME`` from the ground station's namespace; whether it was heard."""
        cmd = ["ip", "netns", "exec", self.lab.gs, sys.executable, "-m", "companion", "swarm",
               name, "--config", str(self.config_path),
               *(["--id", str(target_id)] if target_id else [])]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        with (self.out / "operator.out").open("a") as log:
            log.write(done.stdout + done.stderr)
        return f"sent '{name}'" in done.stdout

    def stop(self) -> None:
        super().stop()
        if self.router is not None:
            self.router_exit = self.router.stop()
            (self.out / "router.out").write_text("\n".join(self.router.lines) + "\n")
            self.router = None
        for proc in self._outputs:
            proc.stop()


def land_everyone(run: NetnsSwarmRun, rounds: int = 5) -> None:
    """``land`` to the swarm, then — as an operator would, when ``companion swarm`` reports a
    drone that did not acknowledge — ``land --id N`` to each drone not leaving yet. (In the
    mesh under loss the tool's fresh session may put the command before it has linked to every
    drone, and a per-drone command waits for that drone's subscription.)"""
    assert run.command("land"), "nobody heard the land command"
    for _ in range(rounds):
        if run.wait_until(lambda: all(s in LEFT for s in run.states().values()), 3.0):
            return
        for i, state in run.states().items():
            if state not in LEFT:
                run.command("land", i)


def fly(lab: Lab, profile: str, tmp_path: Path) -> tuple[NetnsSwarmRun, dict[int, int | None]]:
    router = profile == "field-router"
    keys = tmp_path / "keys"
    made = subprocess.run([sys.executable, "-m", "companion", "keys", "--out", str(keys),
                           "--drones", str(DRONES), *(["--routers", "router"] if router else [])],
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    cfg = profile_copy(profile, tmp_path / "profile", swarm=f"n{uuid.uuid4().hex[:8]}",
                       drones=range(1, DRONES + 1), keys=keys,
                       replace={"192.168.1.10": GS_WIFI_ADDR})
    run = NetnsSwarmRun(lab, cfg, tmp_path / "run", router)
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 150.0), run.progress_line()
        run.wait_until(lambda: False, FORMATION_S)
        land_everyone(run)
        codes = run.wait_exit(90.0)
    finally:
        run.stop()
    return run, codes


def check_and_report(run: NetnsSwarmRun, codes: dict[int, int | None], what: str) -> None:
    s = run.summary()
    sep_m = run.sitl_exit.get("min_separation_airborne_m")
    print(f"{what} under {LOSS_PCT:g} % loss + {DELAY_MS:g} ms delay ({run.lab.impairment}): "
          f"time to 5 % spacing {s.time_to_spacing_5pct_s} s, final spacing error "
          f"{s.final_spacing_error_pct} %, min separation (SITL truth, airborne) {sep_m} m, "
          f"sample→setpoint median {s.latency_ms_median} ms")
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    assert s.agents == DRONES
    assert s.time_to_spacing_5pct_s is not None, s
    assert s.final_spacing_error_pct is not None and s.final_spacing_error_pct < 5.0, s
    assert sep_m is not None and float(str(sep_m)) > 0.5, run.sitl_exit
    if run.with_router:
        assert run.router_exit == 0, (run.out / "router.out").read_text()


@pytest.mark.timeout(420)
def test_mesh_profile_flies_three_namespaced_drones_over_a_lossy_wifi(lab, tmp_path):
    run, codes = fly(lab, "field-mesh", tmp_path)
    check_and_report(run, codes, "field-mesh (peers, multicast scouting on wlan0)")


@pytest.mark.timeout(420)
def test_router_profile_flies_three_namespaced_drones_through_the_router(lab, tmp_path):
    run, codes = fly(lab, "field-router", tmp_path)
    check_and_report(run, codes, "field-router (clients of companion router)")
