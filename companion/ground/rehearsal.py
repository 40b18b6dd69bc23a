"""A rehearsal on one machine: the bundled SITL fleet plus one ``companion run`` process per
vehicle, on loopback ports, watched through the swarm's roster; with ``zenoh.topology =
"router"`` (the loopback recipe) it starts the swarm's ``companion router`` processes first.
Every process it starts is stopped by its PID (SIGINT first: the companions land; the routers
last)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from companion.analysis.summary import Summary, summarize
from companion.config.load import load_config
from companion.config.schema import SwarmConfig
from companion.drone.air_hold import HoldWhy
from companion.flight.machine import State
from companion.ground.status_table import swarm_rows
from companion.link.swarm.session import loopback_routers, zenoh_json5
from companion.link.swarm.wire import AgentState
from companion.logs.reading import read_flight_logs

if TYPE_CHECKING:
    from companion.link.swarm.zenoh_link import RosterWatcher
    from swarm_sitl.process import SitlProcess

#: :meth:`SwarmRun.resume_overloaded` resumes a drone at most this many times in a run…
MAX_OVERLOAD_RESUMES = 2
#: …and not again within this long, s.
RESUME_AGAIN_S = 5.0


class SwarmRun:
    """SITL with ``drones`` vehicles plus one ``companion run`` per vehicle."""

    def __init__(self, config_path: Path, drones: int, out_dir: Path, *,
                 base_port: int | None = None, autostart: bool = True,
                 sitl_args: Sequence[str] = (), companion_args: Sequence[str] = (),
                 env: Callable[[int], dict[str, str]] | None = None,
                 sitl_preexec: Callable[[], None] | None = None,
                 resume_overloaded: bool = False) -> None:
        self.config_path = Path(config_path)
        self.cfg: SwarmConfig = load_config(self.config_path)
        self.drones = drones
        self.out = Path(out_dir)
        self.base_port = base_port
        self.autostart = autostart
        self.sitl_args = list(sitl_args)
        self.companion_args = list(companion_args)
        # per drone id: variables added to the companion's environment (libfaketime's…); the
        # companion itself is the process started, so stop() reaches it by its PID
        self.env = env
        self.sitl_preexec = sitl_preexec  # run in the SITL's child before it starts
        self.sitl: SitlProcess | None = None
        self.procs: dict[int, subprocess.Popen[bytes]] = {}
        self.watcher: RosterWatcher | None = None
        #: The loopback routers' processes by index (``zenoh.topology = "router"``).
        self.routers: dict[int, subprocess.Popen[bytes]] = {}
        self.router_exits: dict[int, int] = {}
        self.sitl_exit: dict[str, object] = {}
        #: Act as the operator on an overload hold (:meth:`resume_overloaded`), while waiting.
        self.resume_overloaded_holds = resume_overloaded
        #: The ``start`` sent to each drone held for an overloaded loop, by drone id.
        self.overload_resumes: Counter[int] = Counter()
        self._resumed_at_s: dict[int, float] = {}

    @property
    def log_dir(self) -> Path:
        return self.out / "logs"

    def start(self) -> SwarmRun:
        from companion.link.swarm.zenoh_link import RosterWatcher
        from swarm_sitl.process import SitlProcess, free_udp_base

        self.out.mkdir(parents=True, exist_ok=True)
        for old in self.log_dir.glob("agent-*.csv"):
            old.unlink()
        self.start_routers()
        base = self.base_port or free_udp_base(self.drones)
        sitl = SitlProcess(count=self.drones, base_port=base, gcs_port=0,
                           args=["--truth-log", str(self.out / "truth.csv"), *self.sitl_args],
                           preexec_fn=self.sitl_preexec)
        self.sitl = sitl.start()
        self.watcher = RosterWatcher(zenoh_json5(self.cfg, None), self.cfg.swarm.name)
        for i in range(1, self.drones + 1):
            self.spawn(i)
        return self

    def spawn(self, i: int) -> subprocess.Popen[bytes]:
        """Start drone ``i``'s companion (again: a restart appends to its output file)."""
        assert self.sitl is not None
        tmp = self.out / "tmp"  # a companion killed leaves MAVSDK's directory in its TMPDIR
        tmp.mkdir(exist_ok=True)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "TMPDIR": str(tmp),
               **(self.env(i) if self.env else {})}
        cmd = [sys.executable, "-m", "companion", "run", "--config", str(self.config_path),
               "--id", str(i), "--connect", self.sitl.url(i), "--log-dir", str(self.log_dir),
               *(["--autostart"] if self.autostart else []), *self.companion_args]
        with (self.out / f"companion-{i}.out").open("ab" if i in self.procs else "wb") as f:
            self.procs[i] = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        return self.procs[i]

    def start_routers(self) -> None:
        """Every loopback router the config needs and that is not running, each up (its ready
        line) before this returns."""
        for k in range(loopback_routers(self.cfg)):
            if k not in self.routers or self.routers[k].poll() is not None:
                self.start_router(k)

    def start_router(self, k: int, timeout_s: float = 20.0) -> subprocess.Popen[bytes]:
        """``companion router --index k`` (again: its output file is appended to); raises
        ``RuntimeError`` if it is not ready within ``timeout_s``."""
        from companion.ground.router_node import READY_PREFIX

        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / f"router-{k}.out"
        with path.open("ab") as f:
            start = f.tell()
            p = subprocess.Popen([sys.executable, "-m", "companion", "router", "--config",
                                  str(self.config_path), "--index", str(k)],
                                 stdout=f, stderr=subprocess.STDOUT,
                                 env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.routers[k] = p
        end = time.monotonic() + timeout_s
        while READY_PREFIX.encode() not in path.read_bytes()[start:]:
            if p.poll() is not None or time.monotonic() > end:
                self.stop_router(k)
                raise RuntimeError(f"router {k} did not start: "
                                   f"{path.read_text(errors='replace')[start:].strip()}")
            time.sleep(0.05)
        return p

    def stop_router(self, k: int, sig: int = signal.SIGINT) -> int | None:
        """Stop loopback router ``k`` (``sig``: SIGINT is a clean stop, SIGKILL a crash); its
        exit code, also kept in ``router_exits``."""
        p = self.routers.pop(k, None)
        if p is None:
            return None
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, sig)
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.router_exits[k] = p.returncode
        return p.returncode

    # --- watching ----------------------------------------------------------------------
    def roster(self) -> dict[int, AgentState]:
        assert self.watcher is not None
        return self.watcher.roster()

    def states(self) -> dict[int, State]:
        out = {}
        for i, s in self.roster().items():
            with contextlib.suppress(ValueError):
                out[i] = State(s.flight_state)
        return out

    def progress_line(self) -> str:
        """Who is live in which state, and why any companion that failed did (after ``stop``
        too: then only the exits)."""
        rows = [] if self.watcher is None else swarm_rows(
            self.watcher.roster_received(), self.watcher.live_ids(), time.monotonic())
        counts = Counter(r.state for r in rows)
        errs = [r.spacing_error_pct for r in rows if r.spacing_error_pct is not None]
        spacing = f", spacing error {max(errs):.1f} %" if errs else ""
        exited = {i: p.poll() for i, p in self.procs.items() if p.poll() is not None}
        why = "".join(f"; drone {i} exited {code}: {self.last_words(i)}"
                      for i, code in sorted(exited.items()) if code != 0)
        resumed = sum(self.overload_resumes.values())
        return (f"{len(rows)} live ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))})"
                f"{spacing}" + (f", {len(exited)} exited" if exited else "") + why
                + (f", {resumed} overload holds resumed" if resumed else ""))

    def last_words(self, i: int) -> str:
        """The last line drone ``i``'s companion printed itself (MAVSDK's own log skipped)."""
        path = self.out / f"companion-{i}.out"
        try:
            lines = path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no output)"
        own = [ln for ln in lines if ln.strip() and not ln.startswith("\x1b[")]
        return own[-1].strip() if own else "(no output)"

    def wait_until(self, done: Callable[[], bool], timeout_s: float,
                   say: Callable[[str], None] | None = None, every_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        last = 0.0
        while time.monotonic() < end:
            if done():
                return True
            if any(p.poll() not in (None, 0) for p in self.procs.values()):
                return False  # a companion failed: no point waiting
            if self.resume_overloaded_holds:
                self.resume_overloaded()
            if say is not None and time.monotonic() - last >= every_s:
                say(self.progress_line())
                last = time.monotonic()
            time.sleep(0.25)
        return done()

    def resume_overloaded(self) -> list[int]:
        """Send ``start`` to each drone the roster shows holding for an overloaded control loop
        (``control loop overloaded``: it waits for the operator's start; companion/drone/
        overload.py), as an operator rehearsing on a shared machine would: at most
        :data:`MAX_OVERLOAD_RESUMES` times a drone, :data:`RESUME_AGAIN_S` apart (its roster
        says the hold a while after the start). The drones sent one, by id."""
        now, sent = time.monotonic(), []
        for i, s in self.roster().items():
            if (s.hold_why != HoldWhy.OVERLOAD or self.overload_resumes[i] >= MAX_OVERLOAD_RESUMES
                    or now - self._resumed_at_s.get(i, -math.inf) < RESUME_AGAIN_S):
                continue
            self._resumed_at_s[i] = now
            self.overload_resumes[i] += 1
            if self.command("start", i):
                sent.append(i)
        return sent

    def all_in(self, state: State) -> bool:
        st = self.states()
        return len(st) == self.drones and all(s is state for s in st.values())

    def command(self, name: str, target_id: int | None = None) -> bool:
        from companion.ground.operator_link import send_command

        return send_command(self.cfg, name, target_id).heard

    def wait_exit(self, timeout_s: float) -> dict[int, int | None]:
        end = time.monotonic() + timeout_s
        for p in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, end - time.monotonic()))
        return {i: p.poll() for i, p in self.procs.items()}

    def summary(self) -> Summary:
        return summarize(read_flight_logs(self.log_dir))

    # --- stopping ------------------------------------------------------------------------
    def stop(self) -> None:
        """SIGINT the companions still running (they land), then SIGKILL; then the SITL."""
        live = [p for p in self.procs.values() if p.poll() is None]
        for p in live:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGINT)
        deadline = time.monotonic() + 20.0
        for p in live:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                p.wait()
        if self.watcher is not None:
            self.watcher.close()
            self.watcher = None
        for k in list(self.routers):
            self.stop_router(k)
        if self.sitl is not None:
            sitl, self.sitl = self.sitl, None
            sitl.stop()
            for line in sitl.output:
                if line.startswith("sitl: exit "):
                    self.sitl_exit = json.loads(line[len("sitl: exit "):])

    def __enter__(self) -> SwarmRun:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
