"""Swarms flown with each computer in its own network namespace (:mod:`tests.netns`): the
real SITL, companions, router and operator tools, as ``tests/integration/test_netns*.py`` fly
them."""

from __future__ import annotations

import re
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from companion.flight.machine import State
from companion.ground.rehearsal import SwarmRun
from tests.netns import GS_WIFI_ADDR, Lab, NsProcess, NsWatcher, cable_addrs, profile_copy
from tests.workers import on_every_cpu

LEFT = (State.LEAVING, State.LANDING, State.DONE)
SITL_BASE_PORT = 14540  # each namespace has its own ports: the defaults are free


class NetnsSwarmRun(SwarmRun):
    """:class:`SwarmRun` with each computer in its own namespace of ``lab``: the SITL, the
    router (``router=True``) and the roster watcher in the ground station's, companion *i* in
    drone *i*'s, dialling its vehicle over the MAVLink cable (``udpout://``; the SITL replies
    to whoever last sent). With ``host_of`` (drone id → the lab computer it runs on) the
    companions share computers instead, and dial their vehicles over the Wi-Fi: a rehearsal
    spread over laptops. Stopping is SwarmRun's, by PID, plus the router's."""

    def __init__(self, lab: Lab, config_path: Path, out_dir: Path, router: bool,
                 host_of: dict[int, int] | None = None) -> None:
        super().__init__(config_path, len(host_of) if host_of else lab.drones, out_dir,
                         resume_overloaded=True)  # as tests.swarm_fixtures.swarm_run's
        self.host_of = host_of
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
                              "0", "--truth-log", str(self.out / "truth.csv")],
                        preexec_fn=on_every_cpu)  # the vehicles' flight controllers
        self.sitl = sitl  # type: ignore[assignment]  # stop() and output, as SitlProcess
        found = re.search(r"vehicle_local_ports=(\S+)", sitl.line("sitl: ready", 20.0))
        sitl.ready_monotonic = time.monotonic()  # (within 50 ms) the truth log's zero
        assert found is not None
        vehicle_ports = found.group(1).split(",")
        if self.with_router:
            self.router = NsProcess(gs, [py, "-m", "companion", "router", "--config",
                                         str(self.config_path)])
            self.router.line("router: ready", 30.0)
        self.watcher = NsWatcher(gs, self.config_path)  # type: ignore[assignment]
        for i in range(1, self.drones + 1):
            if self.host_of is None:
                ns, url = self.lab.drone_ns[i], f"udpout://{cable_addrs(i)[0]}:"
            else:
                ns, url = self.lab.drone_ns[self.host_of[i]], f"udpout://{GS_WIFI_ADDR}:"
            url += vehicle_ports[i - 1]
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

    def said(self, drone_id: int) -> list[str]:
        """Companion ``drone_id``'s output so far (its file, written as it goes)."""
        return (self.out / f"companion-{drone_id}.out").read_text(errors="replace").splitlines()

    def says(self, drone_id: int, text: str, timeout_s: float, since: int = 0) -> bool:
        """Whether companion ``drone_id`` prints a line containing ``text`` (after its first
        ``since`` lines, as :meth:`said` counts them) within ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            if any(text in ln for ln in self.said(drone_id)[since:]):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.05)


def land_everyone(run: NetnsSwarmRun, rounds: int = 5) -> None:
    """``land`` to the swarm, then — as an operator would, when ``companion swarm`` reports a
    drone that did not acknowledge — ``land --id N`` to each drone still running and not leaving
    yet, or missing from the roster under the loss. (In the mesh under loss the tool's fresh
    session may put the command before it has linked to every drone, and a per-drone command
    waits for that drone's subscription.)"""
    assert run.command("land"), "nobody heard the land command"

    def not_left() -> list[int]:  # flying and not leaving, or missing from the roster now
        states = run.states()
        return [i for i, p in run.procs.items() if p.poll() is None and states.get(i) not in LEFT]

    for _ in range(rounds):
        if run.wait_until(lambda: not not_left(), 3.0):
            return
        for i in not_left():
            run.command("land", i)


def field_swarm(lab: Lab, profile: str, tmp_path: Path,
                tables: dict[str, dict[str, Any]] | None = None,
                host_of: dict[int, int] | None = None) -> NetnsSwarmRun:
    """A :class:`NetnsSwarmRun` of ``profile`` (``field-mesh`` or ``field-router``) for every
    drone of ``lab`` (or of ``host_of``: see NetnsSwarmRun), with fresh keys from ``companion
    keys`` and the keys of ``tables`` set in the profile's copy. Not started."""
    router = profile == "field-router"
    drones = len(host_of) if host_of else lab.drones
    keys = tmp_path / "keys"
    made = subprocess.run([sys.executable, "-m", "companion", "keys", "--out", str(keys),
                           "--drones", str(drones),
                           *(["--routers", "router"] if router else [])],
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    cfg = profile_copy(profile, tmp_path / "profile", swarm=f"n{uuid.uuid4().hex[:8]}",
                       drones=range(1, drones + 1), keys=keys,
                       replace={"192.168.1.10": GS_WIFI_ADDR}, tables=tables)
    return NetnsSwarmRun(lab, cfg, tmp_path / "run", router, host_of)
