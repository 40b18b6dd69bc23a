"""``python -m bench threads`` / ``tick``: the per-thread sums and the py-spy reading."""

from __future__ import annotations

import os
import threading

from bench.threads import main_thread_busy, per_thread_pct, thread_kind, thread_times


def test_thread_times_reads_every_thread_of_a_live_process():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="helper")
    t.start()
    try:
        threads = thread_times(os.getpid())
    finally:
        stop.set()
        t.join()
    assert str(os.getpid()) in threads and len(threads) >= 2
    assert all(user >= 0 and system >= 0 for _, user, system in threads.values())


def test_threads_are_grouped_by_kind_and_summed_as_a_mean_per_process():
    hz = os.sysconf("SC_CLK_TCK")
    assert thread_kind(10, "10", "companion") == "main"
    assert thread_kind(10, "11", "rx-3") == "zenoh rx" and thread_kind(10, "12", "net-0") == (
        "zenoh net")
    assert thread_kind(10, "13", "python") == "python"
    before = {10: {"10": ("companion", 0, 0), "11": ("rx-0", 0, 0)},
              20: {"20": ("companion", 0, 0), "21": ("rx-0", 0, 0)}}
    after = {10: {"10": ("companion", 2 * hz, 0), "11": ("rx-0", 0, hz),
                  "99": ("new", 5 * hz, 0)},  # started in the window: left out
             20: {"20": ("companion", 4 * hz, 0), "21": ("rx-0", hz, hz)}}
    pct = per_thread_pct(before, after, seconds=10.0)
    assert pct == {"main": (30.0, 0.0), "zenoh rx": (5.0, 10.0)}


def test_the_main_threads_busy_samples_are_split_by_the_ticks_calls(tmp_path):
    raw = tmp_path / "spy.txt"
    loop = "thread (1): MainThread;run (a.py:1);Handle._run (asyncio/events.py:80)"
    raw.write_text("\n".join([
        f"{loop};DroneApp.control_loop (app.py:291);DroneApp.tick (app.py:229);"
        "DroneCore.tick (tick.py:201) 6",
        f"{loop};DroneApp.control_loop (app.py:291);DroneApp.tick (app.py:234);"
        "DroneApp._stream (app.py:254) 2",
        f"{loop};_SelectorDatagramTransport._read_ready (selector_events.py:1169) 2",
        "thread (1): MainThread;run (a.py:1);select (selectors.py:469);epoll_wait (libc) 50",
        "thread (2): Thread-1;run (b.py:1) 9",
    ]) + "\n")
    assert main_thread_busy(raw) == [(60.0, "tick: DroneCore.tick"),
                                     (20.0, "tick: DroneApp._stream"),
                                     (20.0, "_SelectorDatagramTransport._read_ready")]
