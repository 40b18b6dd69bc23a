"""Free ports and a SITL subprocess (for ``companion demo``, the benches and the tests).

    from swarm_sitl.process import SitlProcess, free_udp_base

    base = free_udp_base(3)                    # 3 consecutive free UDP ports on loopback
    with SitlProcess(count=3, base_port=base) as sitl:   # waits for "sitl: ready"
        url = sitl.url(1)                      # "udpin://127.0.0.1:<base>" for sysid 1
        ...
    # leaving the block sends SIGTERM to that PID (SIGKILL after 5 s) and reaps it

No hard-coded ports: every call picks fresh ones, so tests can run in parallel.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

READY_PREFIX = "sitl: ready"
_lock = threading.Lock()
_handed_out: set[int] = set()


def _udp_free(port: int) -> bool:
    for host in ("127.0.0.1", "0.0.0.0"):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def ephemeral_low(default: int = 32768) -> int:
    """The first port the kernel hands out to outgoing sockets (Linux's
    ``ip_local_port_range``). Ports picked for listeners stay below it: an outgoing Zenoh or
    MAVLink socket of another process could otherwise take a picked port before its listener
    binds it (a companion then exits at start with "address in use")."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return default


def _tcp_free(port: int) -> bool:
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        return False
    finally:
        s.close()
    return True


def _free_base(span: int, free: Callable[[int], bool], lo: int, hi: int | None, tries: int) -> int:
    """A random ``base`` in ``[lo, hi)`` with ``base .. base+span-1`` all ``free`` now, none
    handed out before by this process, all below the ephemeral range. Racy by nature across
    other processes, so the base is picked at random to make collisions unlikely (callers
    running side by side keep apart by passing ranges of their own: the tests' are in
    ``tests/workers.py``)."""
    top = min(hi, ephemeral_low()) if hi is not None else ephemeral_low()
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    with _lock:
        for _ in range(tries):
            base = rnd.randrange(lo, top - span)
            ports = range(base, base + span)
            if any(p in _handed_out for p in ports):
                continue
            if all(free(p) for p in ports):
                _handed_out.update(ports)
                return base
    raise RuntimeError(f"no {span} consecutive free ports found in {lo}..{top}")


def free_udp_base(n: int, lo: int = 20000, hi: int | None = None, tries: int = 200) -> int:
    """A base port in ``[lo, hi)`` such that ``base .. base+n-1`` are free UDP ports (on
    127.0.0.1 and 0.0.0.0) right now (see :func:`_free_base`)."""
    return _free_base(n, _udp_free, lo, hi, tries)


def free_tcp_base(span: int, lo: int = 20000, hi: int | None = None, tries: int = 200) -> int:
    """A base port in ``[lo, hi)`` such that ``base .. base+span-1`` are free TCP ports on
    127.0.0.1 right now (for Zenoh listeners; see :func:`_free_base`)."""
    return _free_base(span, _tcp_free, lo, hi, tries)


class SitlProcess:
    """``python -m sitl`` as a subprocess, stopped by its PID on exit.

    ``gcs_port=None`` picks a free port, ``0`` disables the ground-station link.
    ``args`` are extra command-line flags (``["--fault", "vehicle=2 at=5 link=cut for=2"]``);
    ``preexec_fn`` runs in the child before the SITL starts (``subprocess.Popen``'s).
    """

    def __init__(
        self,
        count: int = 3,
        base_port: int | None = None,
        gcs_port: int | None = 0,
        args: Sequence[str] = (),
        ready_timeout_s: float = 15.0,
        cwd: str | Path | None = None,
        preexec_fn: Callable[[], None] | None = None,
    ) -> None:
        self.count = count
        self.base_port = base_port if base_port is not None else free_udp_base(count)
        self.gcs_port = free_udp_base(1) if gcs_port is None else gcs_port
        self.args = list(args)
        self.ready_timeout_s = ready_timeout_s
        self.cwd = cwd
        self.preexec_fn = preexec_fn
        self.proc: subprocess.Popen[str] | None = None
        self.ready_line = ""
        self.ready_monotonic = 0.0  # time.monotonic() when the ready line was read
        self.output: list[str] = []
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def url(self, sysid: int, host: str = "127.0.0.1") -> str:
        """MAVSDK connection URL for vehicle ``sysid`` (1-based)."""
        return f"udpin://{host}:{self.base_port + sysid - 1}"

    def gcs_url(self, host: str = "127.0.0.1") -> str:
        return f"udpin://{host}:{self.gcs_port}"

    def start(self) -> SitlProcess:
        cmd = [sys.executable, "-m", "swarm_sitl", "--count", str(self.count), "--base-port",
               str(self.base_port), "--gcs-port", str(self.gcs_port), *self.args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=self.cwd, env=env,
                                     preexec_fn=self.preexec_fn)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(self.ready_timeout_s):
            self.stop()
            raise RuntimeError("sitl did not become ready:\n" + "".join(self.output))
        if not self.ready_line:
            self.stop()
            raise RuntimeError("sitl exited before ready:\n" + "".join(self.output))
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            if line.startswith(READY_PREFIX) and not self.ready_line:
                self.ready_line = line.strip()
                self.ready_monotonic = time.monotonic()
                self._ready.set()
        self._ready.set()  # EOF: unblock a waiting start()

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM this PID, SIGKILL it after ``timeout_s``; returns the exit status."""
        p = self.proc
        if p is None:
            return 0
        stop_process(p, timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)
        if p.stdout is not None:
            p.stdout.close()
        return p.returncode

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def stop_process(p: subprocess.Popen[Any], timeout_s: float) -> int | None:
    """SIGTERM ``p`` by its PID, SIGKILL it after ``timeout_s``; its exit status."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout_s)
    return p.returncode
