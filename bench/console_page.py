"""The console page's cost in a real browser: ``python -m bench.console_page [--drones N]
[--seconds S]`` serves the real console (its server, FrameBuilder and page) on a made-up swarm
of N drones flying the default curve in formation, opens it in Debian's headless chromium
(Selenium, chromium-driver) and prints the page's main-thread CPU (DevTools TaskDuration),
every chromium process's CPU, the JS heap, the frames drawn per second, and this process's
own CPU (the server making and pushing frames; no Zenoh). ``--url URL --shot FILE`` instead
saves a screenshot of a console already running (docs/img/console.png, during ``make demo``).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from companion.config.load import load_config
from companion.console.feed import FrameBuilder
from companion.console.page import page_settings
from companion.console.server import Console, make_app
from companion.flight.machine import State
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AP_ARMED, AP_IN_AIR, AP_LOCAL_OK, AgentState

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1500,1100")


class MadeUpSwarm:
    """N drones evenly spaced on the default curve, phases advancing at φ̇_d."""

    operator = "operator"

    def __init__(self, n: int) -> None:
        self.cfg = load_config()
        self.curve, self.frame_ = self.cfg.make_curve(), self.cfg.curve_frame()
        self.n, self.t0, self.seq = n, time.monotonic(), 0
        self.builder = FrameBuilder(tuple(range(1, n + 1)), 1)

    def _state(self, i: int, now: float) -> Received:
        phase = (2 * math.pi * (i - 1) / self.n + 0.2 * (now - self.t0)) % (2 * math.pi)
        p = self.curve.points([phase])[0]
        n, e, d = self.frame_.to_ned(float(p[0]), float(p[1]), float(p[2]))
        s = AgentState(agent_id=i, seq=self.seq, time_s=time.time(), phase_rad=phase,
                       phase_rate_rad_s=0.2, flight_state=int(State.FORMATION), n_live=self.n,
                       pos_error_m=0.02, pos_ned_m=(n, e, d), battery_pct=90, gps_fix=3,
                       autopilot_flags=AP_ARMED | AP_IN_AIR | AP_LOCAL_OK, flight_mode=7)
        return Received(s, now)

    def frame(self) -> dict[str, Any]:
        now = time.monotonic()
        self.seq += 1
        latest = {i: self._state(i, now) for i in range(1, self.n + 1)}
        return self.builder.frame(now, frozenset(latest), {}, latest,
                                  {i: self.seq for i in latest})

    def history(self) -> list[dict[str, Any]]:
        return []

    def send(self, *_args: Any) -> dict[str, Any]:
        raise PermissionError("a made-up swarm takes no command")


def serve_in_thread(console: Console) -> tuple[str, threading.Event]:
    """Serve ``console`` on a free loopback port from a thread; its URL and a stop event."""
    from aiohttp import web

    ready, stop, url = threading.Event(), threading.Event(), []

    async def main() -> None:
        runner = web.AppRunner(make_app(console), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        url.append(f"http://127.0.0.1:{runner.addresses[0][1]}/")
        ready.set()
        while not stop.is_set():
            await asyncio.sleep(0.1)
        await runner.cleanup()

    threading.Thread(target=lambda: asyncio.run(main()), daemon=True).start()
    ready.wait(10)
    return url[0], stop


def chromium(profile: str) -> Any:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for f in (*FLAGS, f"--user-data-dir={profile}"):
        opts.add_argument(f)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver") or ""), options=opts)


def tree_cpu_s(root: int) -> float:
    """CPU seconds (user + system) of ``root`` and every process below it."""
    tick = os.sysconf("SC_CLK_TCK")
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parent[int(d.name)] = int(f[1])
            cpu[int(d.name)] = (int(f[11]) + int(f[12])) / tick
    below = {root}
    for _ in range(6):
        below |= {p for p, pp in parent.items() if pp in below}
    return sum(cpu.get(p, 0.0) for p in below)


def measure(n: int, seconds: float) -> None:
    console = Console(source=MadeUpSwarm(n), page=page_settings(load_config()))
    url, stop = serve_in_thread(console)
    with tempfile.TemporaryDirectory() as profile:
        driver = chromium(profile)
        try:
            driver.get(url)
            time.sleep(3.0)
            root = driver.service.process.pid

            def sample() -> tuple[float, float, float, float, int]:
                m = {x["name"]: x["value"] for x in
                     driver.execute_cdp_cmd("Performance.getMetrics", {})["metrics"]}
                draws = driver.execute_script("return window.consoleStats.draws")
                return (time.monotonic(), m["TaskDuration"], tree_cpu_s(root),
                        time.process_time(), draws)

            driver.execute_cdp_cmd("Performance.enable", {})
            a = sample()
            time.sleep(seconds)
            b = sample()
            heap = driver.execute_script("return performance.memory.usedJSHeapSize")
            wall = b[0] - a[0]
            print(f"{n} drones, {wall:.0f} s: page main thread {100 * (b[1] - a[1]) / wall:.1f} %"
                  f" of a core, all chromium processes {100 * (b[2] - a[2]) / wall:.1f} %, "
                  f"JS heap {heap / 1e6:.1f} MB, {(b[4] - a[4]) / wall:.1f} draws/s; "
                  f"console server (this process) {100 * (b[3] - a[3]) / wall:.1f} %")
        finally:
            driver.quit()
            stop.set()


def shot(url: str, path: Path) -> None:
    with tempfile.TemporaryDirectory() as profile:
        driver = chromium(profile)
        try:
            driver.get(url)
            time.sleep(4.0)
            path.parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(path))
            print(f"screenshot: {path}")
        finally:
            driver.quit()


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m bench.console_page")
    p.add_argument("--drones", type=int, default=30)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--url", help="screenshot this running console instead")
    p.add_argument("--shot", type=Path, default=Path("docs/img/console.png"))
    args = p.parse_args()
    if args.url:
        shot(args.url, args.shot)
    else:
        measure(args.drones, args.seconds)


if __name__ == "__main__":
    main()
