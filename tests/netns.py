"""Linux network namespaces as separate computers, for ``tests/integration/test_netns*.py``.

Theory of operation
-------------------
:class:`Lab` builds, for one test run, a ground-station namespace (``gs``), one namespace per
drone and a "Wi-Fi" namespace (``sw``) that joins them. Every name ends in the test process's
PID, so runs never collide; nothing is created in the root namespace (every ``ip`` command runs
with ``-n NS``, veth ends are created directly inside their namespaces) and :meth:`Lab.down`
deletes every namespace it made, which deletes their links with them::

      gs (10.77.0.1)      drone i (10.77.0.10+i)          "Wi-Fi": each computer's ``wlan0`` is
        wlan0 ──┐           wlan0 ──┐                     one end of a veth pair whose other end
                └─ sw: p0 ─── pI ───┘                     (``p0``, ``p1`` …) is a port in ``sw``
        mavI ─────────────── mav0                         the autopilot's "cable": a veth pair
      (10.78.i.1)          (10.78.i.2)                    straight from gs to drone i

The Wi-Fi ports are joined either by a kernel bridge (``br0``) with ``tc netem`` loss and delay
on the drones' ports — where the kernel has netem — or, where it does not (this project's
machines: ``CONFIG_NET_SCH_NETEM`` is not set), by :func:`run_switch`, a userspace bridge in
``sw`` that reads and writes the ports through ``AF_PACKET`` sockets and applies the same
impairment on the same ports: a frame leaving towards a drone is dropped with probability
``loss_pct`` % and otherwise sent ``delay_ms`` later. Either way a message between two drones
crosses one impaired port (like netem on the bridge-side veths); traffic to the ground station
crosses none. For the userspace bridge, checksum and segmentation offloads are switched off on
every ``wlan0`` (``ethtool``), so the frames it forwards are complete.

The MAVLink "cable" stays unimpaired: on a real drone the autopilot is on a serial line or
loopback. The SITL runs in ``gs`` (``--host 10.77.0.1`` binds it to every address there) and each
companion dials its vehicle with ``udpout://10.78.<i>.1:<the vehicle's local port>``: the SITL
replies to whichever address last sent to it.

Processes run as ``ip netns exec NS …`` (:class:`NsProcess`, which execs, so the PID kept is
the program's own) and are stopped by that PID. ``python -m tests.netns switch|watch …`` are
the two helpers that run inside namespaces: the userspace bridge and a roster watcher printing
one JSON line per half second (the test reads it, as ``SwarmRun`` reads its in-process watcher).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

REPO = Path(__file__).resolve().parents[1]
WIFI_IF = "wlan0"
CABLE_IF = "mav0"
GS_WIFI_ADDR = "10.77.0.1"
ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
OFFLOADS = ("rx", "tx", "sg", "tso", "gso", "gro")
_LABS = itertools.count(1)


def wifi_addr(drone_id: int) -> str:
    return f"10.77.0.{10 + drone_id}"


def cable_addrs(drone_id: int) -> tuple[str, str]:
    """(ground-station end, drone end) of drone ``drone_id``'s MAVLink cable."""
    return f"10.78.{drone_id}.1", f"10.78.{drone_id}.2"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


def unavailable_reason() -> str | None:
    """Why the lab cannot be made here (``None`` if it can): root, ``ip``, ``ip netns add``,
    and either ``tc netem`` or ``ethtool`` (for the userspace bridge)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no 'ip' command (apt-get install iproute2)"
    probe = f"swprobe{os.getpid()}"
    made = ip("netns", "add", probe, check=False)
    try:
        if made.returncode != 0:
            return f"'ip netns add' failed: {made.stderr.strip()}"
        if shutil.which("ethtool") is None and not _has_netem(probe):
            return "no tc netem in this kernel and no 'ethtool' (apt-get install ethtool)"
    finally:
        ip("netns", "del", probe, check=False)
    return None


def _has_netem(ns: str) -> bool:
    ip("-n", ns, "link", "add", "a0", "type", "veth", "peer", "name", "b0")
    tc = subprocess.run(["tc", "-n", ns, "qdisc", "add", "dev", "a0", "root", "netem", "loss",
                         "1%"], capture_output=True, text=True, timeout=30)
    return tc.returncode == 0


class NsProcess:
    """``ip netns exec NS CMD`` with its output in ``out`` (a file) or kept line by line."""

    def __init__(self, ns: str, cmd: Sequence[str], out: Path | None = None,
                 preexec_fn: Callable[[], None] | None = None) -> None:
        path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=path)
        self.lines: list[str] = []
        self.ready_monotonic = 0.0  # set by who reads its ready line (a SITL's truth-log zero)
        self._file: IO[bytes] | None = out.open("wb") if out is not None else None
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, *cmd], env=env,
                                     stdout=self._file or subprocess.PIPE,
                                     stderr=subprocess.STDOUT, preexec_fn=preexec_fn)
        self._reader: threading.Thread | None = None
        if self._file is None:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def line(self, prefix: str, timeout_s: float) -> str:
        """The first output line starting with ``prefix``; RuntimeError on timeout or exit."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            found = next((ln for ln in self.lines if ln.startswith(prefix)), None)
            if found is not None:
                return found
            if self.proc.poll() is not None and (self._reader is None
                                                 or not self._reader.is_alive()):
                break
            time.sleep(0.05)
        raise RuntimeError(f"no '{prefix}' line from {self.proc.args}:\n" + "\n".join(self.lines))

    @property
    def output(self) -> list[str]:
        return self.lines

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        """``sig`` to this PID (then SIGKILL after ``timeout_s``); the exit status."""
        p = self.proc
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, sig)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                p.wait()
        if self._reader is not None:
            self._reader.join(5.0)
        for f in (self._file, p.stdout):
            if f is not None:
                f.close()
        return p.returncode


class NsWatcher:
    """The swarm seen from namespace ``ns``: ``python -m tests.netns watch`` there, read back.

    Offers what :class:`companion.ground.rehearsal.SwarmRun` asks of its in-process
    ``RosterWatcher``.
    """

    def __init__(self, ns: str, config: Path) -> None:
        self.proc = NsProcess(ns, [sys.executable, "-m", "tests.netns", "watch", "--config",
                                   str(config)])
        self.proc.line("watch: ready", 30.0)

    def _latest(self) -> dict[str, Any]:
        line = next((ln for ln in reversed(self.proc.lines) if ln.startswith("watch: {")), "")
        return json.loads(line[len("watch: "):]) if line else {"live": [], "roster": {}}

    def live_ids(self) -> frozenset[int]:
        return frozenset(self._latest()["live"])

    def roster_received(self) -> dict[int, Any]:
        from companion.link.swarm.store import Received
        from companion.link.swarm.wire import decode_state

        now = time.monotonic()
        return {int(i): Received(decode_state(bytes.fromhex(state)), now - age_s)
                for i, (state, age_s) in self._latest()["roster"].items()}

    def roster(self) -> dict[int, Any]:
        return {i: r.state for i, r in self.roster_received().items()}

    def close(self) -> None:
        self.proc.stop()


def profile_copy(name: str, out: Path, *, swarm: str, drones: Sequence[int], keys: Path,
                 replace: dict[str, str], tables: dict[str, dict[str, Any]] | None = None
                 ) -> Path:
    """A per-test copy of ``configs/<name>.toml`` and of the Zenoh JSON5 files it names, in
    ``out``: each JSON5 text with ``replace`` applied (interface names, addresses), the swarm
    renamed, its drones and keys set, and the keys of ``tables`` set; the TOML's path."""
    import tomli_w

    from companion.config.load import resolve_relative_paths

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python 3.10: the same parser, as a package
        import tomli as tomllib

    src = REPO / "configs" / f"{name}.toml"
    data = tomllib.loads(src.read_text(encoding="utf-8"))
    resolve_relative_paths(data, src.parent)
    out.mkdir(parents=True, exist_ok=True)
    zenoh = data["zenoh"]
    for key in ("config_file", "router_config_file"):
        if key in zenoh:
            text = Path(zenoh[key]).read_text(encoding="utf-8")
            for old, new in replace.items():
                text = text.replace(old, new)
            zenoh[key] = str(out / Path(zenoh[key]).name)
            Path(zenoh[key]).write_text(text, encoding="utf-8")
    data["swarm"].update(name=swarm, drones=list(drones))
    data["security"]["keys_dir"] = str(keys)
    for table, keys_set in (tables or {}).items():
        data.setdefault(table, {}).update(keys_set)
    path = out / f"{name}.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


class Lab:
    """The namespaces of one test run (see the module docstring); ``with Lab(...) as lab``."""

    def __init__(self, drones: int, loss_pct: float, delay_ms: float, out: Path,
                 partitions: bool = False) -> None:
        tag = f"{os.getpid()}x{next(_LABS)}"  # unique per run and per lab
        self.drones = drones
        self.loss_pct, self.delay_ms = loss_pct, delay_ms
        self.out = out
        self.sw, self.gs = f"swsw{tag}", f"swgs{tag}"
        self.drone_ns = {i: f"swd{i}-{tag}" for i in range(1, drones + 1)}
        self.made: list[str] = []
        self.switch: NsProcess | None = None
        self.impairment = ""
        #: the userspace bridge even where netem exists: only it can split the Wi-Fi
        self.partitions = partitions
        self.rules = out / "switch-rules.json"

    def namespaces(self) -> list[str]:
        return [self.sw, self.gs, *self.drone_ns.values()]

    def __enter__(self) -> Lab:
        try:
            self.up()
        except BaseException:
            self.down()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.down()

    def up(self) -> None:
        for ns in self.namespaces():
            ip("netns", "add", ns)
            self.made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        self._wifi_port("p0", self.gs, GS_WIFI_ADDR)
        for i, ns in self.drone_ns.items():
            self._wifi_port(f"p{i}", ns, wifi_addr(i))
            gs_end, drone_end = cable_addrs(i)
            ip("-n", self.gs, "link", "add", f"mav{i}", "type", "veth", "peer", "name", CABLE_IF,
               "netns", ns)
            for where, dev, addr in ((self.gs, f"mav{i}", gs_end), (ns, CABLE_IF, drone_end)):
                ip("-n", where, "addr", "add", f"{addr}/24", "dev", dev)
                ip("-n", where, "link", "set", dev, "up")
        if self.partitions or not self._kernel_bridge():
            self._userspace_bridge()

    def _wifi_port(self, port: str, ns: str, addr: str) -> None:
        ip("-n", self.sw, "link", "add", port, "type", "veth", "peer", "name", WIFI_IF,
           "netns", ns)
        ip("-n", ns, "addr", "add", f"{addr}/24", "dev", WIFI_IF)
        ip("-n", ns, "link", "set", WIFI_IF, "up")
        ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", WIFI_IF)
        ip("-n", self.sw, "link", "set", port, "up")

    def drone_ports(self) -> list[str]:
        return [f"p{i}" for i in self.drone_ns]

    def _netem(self) -> list[str]:
        return ["netem", "loss", f"{self.loss_pct:g}%", "delay", f"{self.delay_ms:g}ms"]

    def _kernel_bridge(self) -> bool:
        """``br0`` with netem on the drones' ports; False (nothing left behind) without netem."""
        probe = subprocess.run(["tc", "-n", self.sw, "qdisc", "add", "dev", "p1", "root",
                                *self._netem()], capture_output=True, text=True)
        if probe.returncode != 0:
            return False
        for port in self.drone_ports()[1:]:
            subprocess.run(["tc", "-n", self.sw, "qdisc", "add", "dev", port, "root",
                            *self._netem()], check=True, capture_output=True)
        ip("-n", self.sw, "link", "add", "br0", "type", "bridge")
        for port in ["p0", *self.drone_ports()]:
            ip("-n", self.sw, "link", "set", port, "master", "br0")
        ip("-n", self.sw, "link", "set", "br0", "up")
        self.impairment = f"kernel bridge, tc {' '.join(self._netem())}"
        return True

    def _userspace_bridge(self) -> None:
        for ns in [self.gs, *self.drone_ns.values()]:
            subprocess.run(["ip", "netns", "exec", ns, "ethtool", "-K", WIFI_IF,
                            *(x for o in OFFLOADS for x in (o, "off"))],
                           check=True, capture_output=True, timeout=30)
        ports = ",".join(["p0", *self.drone_ports()])
        self.switch = NsProcess(self.sw, [
            sys.executable, "-m", "tests.netns", "switch", "--ports", ports,
            "--impair", ",".join(self.drone_ports()), "--loss-pct", f"{self.loss_pct:g}",
            "--delay-ms", f"{self.delay_ms:g}", "--rules", str(self.rules)])
        self.switch.line("switch: ready", 15.0)
        self.impairment = (f"userspace bridge (no netem in this kernel): loss "
                           f"{self.loss_pct:g} %, delay {self.delay_ms:g} ms")

    def split(self, *sides: Sequence[int]) -> None:
        """Cut the Wi-Fi between groups of computers (drone ids; 0 is the ground station):
        ``split([0, 1, 2, 3], [4, 5, 6])``; ``split()`` heals. Needs ``partitions=True``."""
        assert self.switch is not None and self.partitions, "Lab(..., partitions=True)"
        self.rules.write_text(json.dumps({"groups": [[f"p{i}" for i in side] for side in sides]}))
        seen = len([ln for ln in self.switch.lines if ln.startswith("switch: groups")])
        os.kill(self.switch.pid, signal.SIGUSR1)
        end = time.monotonic() + 5.0
        while len([ln for ln in self.switch.lines if ln.startswith("switch: groups")]) == seen:
            if time.monotonic() > end:
                raise RuntimeError("the switch did not take its new rules")
            time.sleep(0.02)

    def down(self) -> None:
        """Stop the userspace bridge and delete every namespace made (their links go too)."""
        if self.switch is not None:
            self.switch.stop()
            (self.out / "switch.out").write_text("\n".join(self.switch.lines) + "\n")
            self.switch = None
        for ns in reversed(self.made):
            ip("netns", "del", ns, check=False)
        self.made.clear()


# --- helpers that run inside a namespace (python -m tests.netns …) -----------------------------

def run_switch(ports: list[str], impaired: set[str], loss_pct: float, delay_ms: float,
               seed: int = 1, rules: Path | None = None) -> dict[str, int]:
    """The userspace bridge: learn source MACs, forward (or flood) frames between ``ports``;
    a frame leaving through an ``impaired`` port is dropped with ``loss_pct`` % probability and
    otherwise sent ``delay_ms`` later. On SIGUSR1 it reads ``rules`` (JSON: ``{"groups":
    [[port, …], …]}``) and from then on drops every frame between ports of different groups
    (a partition; ``[]`` heals it). Runs until SIGTERM/SIGINT; returns its counters."""
    socks = {}
    for port in ports:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        s.bind((port, 0))
        s.setblocking(False)
        socks[port] = s
    loop = asyncio.new_event_loop()
    rng = random.Random(seed)
    where: dict[bytes, str] = {}
    stats = {"frames": 0, "dropped": 0, "delayed": 0, "late_5ms": 0, "max_late_ms": 0,
             "cut": 0}
    group_of: dict[str, int] = {}

    def reload_rules() -> None:
        assert rules is not None
        groups = json.loads(rules.read_text())["groups"]
        group_of.clear()
        group_of.update({port: g for g, members in enumerate(groups) for port in members})
        print(f"switch: groups {groups}", flush=True)

    def tx(port: str, frame: bytes, due_s: float | None = None) -> None:
        if due_s is not None:  # how late the event loop delivers (CPU starvation shows here)
            late_ms = round((loop.time() - due_s) * 1000.0)
            stats["late_5ms"] += late_ms > 5
            stats["max_late_ms"] = max(stats["max_late_ms"], late_ms)
        with contextlib.suppress(OSError):
            socks[port].send(frame)

    def on_readable(port: str) -> None:
        while True:
            try:
                frame, addr = socks[port].recvfrom(65535)
            except BlockingIOError:
                return
            if addr[2] == PACKET_OUTGOING:
                continue
            stats["frames"] += 1
            where[frame[6:12]] = port
            dst = where.get(frame[0:6]) if not frame[0] & 1 else None
            for out in [dst] if dst is not None else [p for p in ports if p != port]:
                if group_of.get(out, -1) != group_of.get(port, -1):
                    stats["cut"] += 1
                elif out not in impaired:
                    tx(out, frame)
                elif rng.random() * 100.0 < loss_pct:
                    stats["dropped"] += 1
                else:
                    stats["delayed"] += 1
                    due_s = loop.time() + delay_ms / 1000.0
                    loop.call_at(due_s, tx, out, frame, due_s)

    stop = asyncio.Event()
    for port in ports:
        loop.add_reader(socks[port], on_readable, port)
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    if rules is not None:
        loop.add_signal_handler(signal.SIGUSR1, reload_rules)
    print("switch: ready " + ",".join(ports), flush=True)
    loop.run_until_complete(stop.wait())
    loop.close()
    for s in socks.values():
        s.close()
    return stats


def run_watch(config: Path, every_s: float = 0.5) -> None:
    """Print the swarm as seen from here, one JSON line per ``every_s``, until SIGTERM."""
    from companion.config.load import load_config
    from companion.link.swarm.session import zenoh_json5
    from companion.link.swarm.wire import encode_state
    from companion.link.swarm.zenoh_link import RosterWatcher

    cfg = load_config(config)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with RosterWatcher(zenoh_json5(cfg, None), cfg.swarm.name) as watcher:
        print("watch: ready", flush=True)
        while not stop.wait(every_s):
            now = time.monotonic()
            roster = {str(i): [encode_state(r.state).hex(), round(now - r.rx_mono_s, 3)]
                      for i, r in watcher.roster_received().items()}
            print("watch: " + json.dumps({"live": sorted(watcher.live_ids()),
                                          "roster": roster}), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.netns")
    sub = parser.add_subparsers(dest="what", required=True)
    sw = sub.add_parser("switch")
    sw.add_argument("--ports", required=True)
    sw.add_argument("--impair", default="")
    sw.add_argument("--loss-pct", type=float, default=0.0)
    sw.add_argument("--delay-ms", type=float, default=0.0)
    sw.add_argument("--rules", type=Path, default=None)
    watch = sub.add_parser("watch")
    watch.add_argument("--config", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.what == "switch":
        stats = run_switch(args.ports.split(","), set(filter(None, args.impair.split(","))),
                           args.loss_pct, args.delay_ms, rules=args.rules)
        print("switch: exit " + json.dumps(stats), flush=True)
    else:
        run_watch(args.config)
    return 0


if __name__ == "__main__":
    sys.exit(main())
