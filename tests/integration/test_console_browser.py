"""The operator console in a real browser (Debian's chromium, driven by Selenium through
chromium-driver) during one 3-drone SITL flight, then the replay of that flight's logs.

One flight serves every check, in order: every drone drawn and its row matching the SITL's
truth on the ground; a read-only console offers no command and refuses a forged POST, and the
operator's console refuses one from another origin or without its token; Start (confirmed in
the page) makes the three take off (SITL truth); Land on drone 2's row lands it (truth) and
the other two re-space, and drone 2's row greys once its companion has exited; then the
replay of the flight plays. Every process is stopped by its
PID in a ``finally``. The update latency and the costs are printed (docs/console.md).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.commands.demo import stop_console
from companion.flight.machine import State
from tests.swarm_fixtures import swarm_run, write_config
from tests.workers import on_every_cpu

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium "
           "chromium-driver; .ci/run installs them)")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1500,1100")


def start_console(*args: str) -> tuple[subprocess.Popen[str], str]:
    """``companion console ARGS --listen 127.0.0.1:0`` and the address it printed; on every
    CPU, as the browser (:func:`chromium`)."""
    p = subprocess.Popen([sys.executable, "-m", "companion", "console", *args,
                          "--listen", "127.0.0.1:0"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True,
                         preexec_fn=on_every_cpu)  # the ground station's, like the browser
    assert p.stdout is not None
    line = p.stdout.readline()
    assert line.startswith("console: http://"), line + (p.stdout.read() if p.poll() else "")
    return p, line.split()[1]


def stop(p: subprocess.Popen[Any]) -> None:
    stop_console(p)  # the demo's: SIGINT, then SIGKILL after 10 s


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def chromium(tmp_path: Path) -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM or ""
    for f in (*FLAGS, f"--user-data-dir={tmp_path / 'chromium-profile'}"):
        opts.add_argument(f)
    # the operator's browser, on a machine of its own in the field: every CPU here
    service = Service(executable_path=DRIVER or "", popen_kw={"preexec_fn": on_every_cpu})
    driver = webdriver.Chrome(service=service, options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        proc = service.process
        if proc is not None and proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def wait(what: str, ok: Callable[[], Any], timeout_s: float) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if got := ok():
            return got
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def truth_now(run: Any) -> dict[int, dict[str, str]]:
    """The newest ground-truth row per vehicle written so far (torn last line skipped)."""
    with (run.out / "truth.csv").open() as f:
        rows = [r for r in csv.DictReader(ln for ln in f if not ln.startswith("#"))
                if None not in r.values() and r.get("yaw_rad")]
    return {int(r["sysid"]): r for r in rows}


def frame(driver: Any) -> dict[str, Any]:
    return driver.execute_script("return window.consoleFrame || null") or {}


def drawn(driver: Any, drone_id: int) -> bool:
    """Whether the top view's pixel at drone ``drone_id`` has its colour (it was drawn)."""
    return bool(driver.execute_script("""
        const p = window.consolePx(arguments[0]); if (!p) return false;
        const px = document.getElementById('top').getContext('2d')
            .getImageData(Math.round(p[0]), Math.round(p[1]), 1, 1).data;
        return px[3] > 0 && !(px[0] > 240 && px[1] > 240 && px[2] > 240);""", drone_id))


def confirm(driver: Any, css: str) -> None:
    from selenium.webdriver.common.by import By

    wait(f"{css} enabled", lambda: driver.find_element(By.CSS_SELECTOR, css).is_enabled(), 20)
    driver.find_element(By.CSS_SELECTOR, css).click()
    driver.find_element(By.ID, "confirm-ok").click()


def post(url: str, body: dict[str, Any], headers: dict[str, str]) -> int:
    req = urllib.request.Request(url + "api/command", json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json", **headers})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return int(r.status)
    except urllib.error.HTTPError as e:
        e.close()
        return int(e.code)


def page_token(driver: Any) -> str:
    return str(driver.execute_script(
        "return JSON.parse(document.getElementById('console-settings').textContent).token"))


def check_read_only(driver: Any, url: str) -> None:
    from selenium.webdriver.common.by import By

    driver.get(url)
    wait("3 rows", lambda: len(driver.find_elements(By.CSS_SELECTOR, "#drones tbody tr")) == 3, 20)
    assert not driver.find_element(By.ID, "commands").is_displayed()
    assert driver.find_elements(By.CSS_SELECTOR, "#drones button") == []
    origin = url.rstrip("/")
    assert post(url, {"action": "start", "target": "all"},
                {"Origin": origin, "X-Console-Token": page_token(driver)}) == 403


def check_rows_match_truth(driver: Any, run: Any) -> None:
    from selenium.webdriver.common.by import By

    truth = truth_now(run)
    f = frame(driver)
    assert sorted(d["id"] for d in f["drones"]) == [1, 2, 3]
    for d in f["drones"]:
        t = truth[d["id"]]
        assert d["state"] == "ready" and not d["armed"] and t["armed"] == "0", (d, t)
        assert not d["in_air"] and t["landed"] == "1"
        err = max(abs(a - float(t[k])) for a, k in zip(d["pos"], ("n_m", "e_m", "d_m"),
                                                       strict=True))
        assert err < 0.3, (d["pos"], t)
        row = driver.find_element(By.ID, f"drone-{d['id']}")
        assert row.find_element(By.CLASS_NAME, "state").text == "ready"
        # the SITL without --sensing reports its truth: a 3D fix, eph = epv = 1 mm
        assert (d["eph"], d["epv"], d["guard"], d["failsafe"]) == (0.001, 0.001, False, None)
        assert row.find_element(By.CLASS_NAME, "gps").text == "3D ±0.001/0.001 m"
        assert drawn(driver, d["id"]), f"drone {d['id']} not drawn"


def check_forgeries(url: str, token: str) -> None:
    origin = url.rstrip("/")
    body = {"action": "start", "target": "all"}
    assert post(url, body, {"Origin": "http://evil.example", "X-Console-Token": token}) == 403
    assert post(url, body, {"Origin": origin}) == 403
    assert post(url, body, {"X-Console-Token": token}) == 403  # no Origin at all
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(url + "api/command?action=start", timeout=5).close()
    e.value.close()
    assert e.value.code == 405  # no command by GET


def airborne(run: Any, ids: tuple[int, ...]) -> bool:
    t = truth_now(run)
    return all(i in t and t[i]["landed"] == "0" and float(t[i]["d_m"]) < -1.0 for i in ids)


def check_replay(driver: Any, log_dir: Path, cfg: Path) -> None:
    from selenium.webdriver.common.by import By

    p, url = start_console("--replay", str(log_dir), "--config", str(cfg))
    try:
        driver.get(url)
        wait("replay loaded", lambda: driver.execute_script("return window.replayT === 0"), 20)
        driver.find_element(By.CSS_SELECTOR, "#speed option[value='8']").click()
        driver.find_element(By.ID, "play").click()
        t = wait("replay playing", lambda: driver.execute_script(
            "return window.replayT > 4 ? window.replayT : 0"), 10)
        assert len(frame(driver)["drones"]) == 3
        driver.find_element(By.ID, "play").click()  # pause: playing at 8x moves it on meanwhile
        driver.execute_script("const tl = document.getElementById('timeline'); "
                              "tl.value = tl.max / 2; tl.dispatchEvent(new Event('input'));")
        half = driver.execute_script("return window.replayT")
        assert t > 0 and abs(half - float(driver.execute_script(
            "return document.getElementById('timeline').max")) / 2) < 1.0
    finally:
        stop(p)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_console_in_chromium_during_a_3_drone_flight(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, "[flight]\nshutdown_timeout_s = 40.0\n")
    run = swarm_run(cfg, 3, tmp_path / "run", autostart=False)
    consoles: list[subprocess.Popen[str]] = []
    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.READY), 60.0), run.progress_line()
        op, op_url = start_console("--config", str(cfg), "--operator", "operator")
        ro, ro_url = start_console("--config", str(cfg))
        consoles += [op, ro]
        with chromium(tmp_path) as driver:
            check_read_only(driver, ro_url)
            driver.get(op_url)
            wait("3 drones", lambda: len(frame(driver).get("drones", [])) == 3, 20)
            time.sleep(1.0)
            check_rows_match_truth(driver, run)
            check_forgeries(op_url, page_token(driver))
            assert run.all_in(State.READY)  # nothing forged was taken
            cpu0, t0 = cpu_s(op.pid), time.monotonic()
            confirm(driver, "#commands button[data-action='start']")
            wait("take-off (truth)", lambda: airborne(run, (1, 2, 3)), 40)
            wait("start acknowledged by 1, 2, 3", lambda: driver.execute_script(
                "return [...document.querySelectorAll('#acks li')].some("
                "li => li.dataset.done && li.dataset.acked === '1,2,3')"), 10)
            assert run.wait_until(lambda: run.all_in(State.FORMATION), 90.0), run.progress_line()
            confirm(driver, "#drone-2 button")
            wait("drone 2 landed (truth)", lambda: truth_now(run)[2]["landed"] == "1"
                 and truth_now(run)[2]["armed"] == "0", 60)
            assert run.wait_until(lambda: (f := frame(driver)["figures"])["n_ring"] == 2
                                  and f["spacing_err"] is not None and f["spacing_err"] < 10.0,
                                  40.0), ("1 and 3 re-spaced", run.progress_line(),
                                          frame(driver)["figures"])
            assert airborne(run, (1, 3))
            wait("drone 2 greyed once its companion exited", lambda: "silent" in (
                driver.find_element("id", "drone-2").get_attribute("class") or ""), 30)
            report(driver, op.pid, cpu0, t0)
            assert run.command("land")
            codes = run.wait_exit(90.0)
            assert codes == {1: 0, 2: 0, 3: 0}, codes
            check_replay(driver, run.log_dir, cfg)
    finally:
        for p in consoles:
            stop(p)
        run.stop()


def report(driver: Any, pid: int, cpu0: float, t0: float) -> None:
    """The figures docs/console.md quotes: state change → drawn, message age when drawn, the
    console's CPU, the page's JS heap; the state-change latency asserted loosely."""
    stats = driver.execute_script("return window.consoleStats")
    changes = [s["ms"] for s in stats["stateLatencyMs"]]
    ages = sorted(stats["msgAgeMs"])
    heap = driver.execute_script("return performance.memory ? "
                                 "performance.memory.usedJSHeapSize : null")
    cpu = (cpu_s(pid) - cpu0) / (time.monotonic() - t0) * 100
    print(f"\nconsole figures: {len(changes)} state changes drawn after "
          f"median {statistics.median(changes):.0f} ms, max {max(changes):.0f} ms; "
          f"message age when drawn median {statistics.median(ages):.0f} ms, "
          f"p95 {ages[int(0.95 * len(ages))]:.0f} ms; frames {stats['frames']}, draws "
          f"{stats['draws']}; console process {cpu:.1f} % of a core; page JS heap "
          f"{(heap or 0) / 1e6:.1f} MB")
    assert len(changes) >= 6, stats["stateLatencyMs"]  # ready→arming→taking off→… for three
    assert statistics.median(changes) < 250.0, changes
