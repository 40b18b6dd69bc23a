"""systemd's service notification protocol (``sd_notify``), without a dependency.

Under ``Type=notify`` systemd passes ``NOTIFY_SOCKET`` (a unix datagram socket; a leading
``@`` is the abstract namespace) and, with ``WatchdogSec=``, ``WATCHDOG_USEC``. The companion
sends ``READY=1`` once, when its drone reaches ``ready`` (connected and preflight passed), and
``WATCHDOG=1`` from the control loop at half the watchdog interval, so a control loop that
stalls gets the service restarted. Without ``NOTIFY_SOCKET`` (a terminal, the tests, the demo)
every call is a no-op. A send that fails is dropped: notifying must never stop a flight.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
from collections.abc import Mapping

#: Ping interval when systemd set no ``WATCHDOG_USEC`` (harmless: systemd ignores them).
DEFAULT_WATCHDOG_PERIOD_S = 1.0


class SdNotify:
    """One service's notifications; :meth:`from_env` reads systemd's variables."""

    def __init__(self, address: str | None, watchdog_period_s: float = DEFAULT_WATCHDOG_PERIOD_S
                 ) -> None:
        self.address = address
        self.watchdog_period_s = watchdog_period_s
        self.is_ready = False
        self.next_watchdog_s = -math.inf
        self.sent = 0

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> SdNotify:
        """From ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` (pings only if that
        is this process), as systemd sets them."""
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET") or None
        period_s = DEFAULT_WATCHDOG_PERIOD_S
        try:
            watchdog_us = int(env.get("WATCHDOG_USEC", "0"))
            watchdog_pid = int(env.get("WATCHDOG_PID", str(os.getpid())))
        except ValueError:
            watchdog_us, watchdog_pid = 0, os.getpid()
        if watchdog_us > 0 and watchdog_pid == os.getpid():
            period_s = watchdog_us / 2e6
        return cls(address, period_s)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, message: str) -> None:
        """Send one ``KEY=VALUE`` datagram (no-op without a socket; errors are dropped)."""
        if self.address is None:
            return
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        with contextlib.suppress(OSError), socket.socket(socket.AF_UNIX,
                                                         socket.SOCK_DGRAM) as sock:
            sock.sendto(message.encode(), target)
            self.sent += 1

    def ready(self) -> None:
        """``READY=1``, once: the drone is on the ground, ready, waiting for ``start``."""
        if not self.is_ready:
            self.is_ready = True
            self.notify("READY=1")

    def watchdog(self, now_s: float) -> None:
        """``WATCHDOG=1`` if the period has passed since the last one (``now_s`` monotonic)."""
        if self.address is not None and now_s >= self.next_watchdog_s:
            self.next_watchdog_s = now_s + self.watchdog_period_s
            self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        """``STOPPING=1``: the companion is ending (landed, or told to stop)."""
        self.notify("STOPPING=1")
