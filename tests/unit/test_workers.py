"""Port picking (``swarm_sitl.process``: below the kernel's ephemeral range, never handed out
twice, in the range asked for) and the pytest-xdist workers' own ports and CPUs
(``tests/workers.py``)."""

from __future__ import annotations

import socket
import subprocess
import sys

from swarm_sitl.process import ephemeral_low, free_tcp_base, free_udp_base
from tests import workers
from tests.workers import port_range, worker_cpus, worker_slice


def test_picked_ports_stay_below_the_ephemeral_range_and_are_not_handed_out_twice():
    low = ephemeral_low()
    seen: set[int] = set()
    for _ in range(20):
        for base, span in ((free_udp_base(10), 10), (free_tcp_base(17), 17),
                           (workers.free_udp_base(10), 10), (workers.free_tcp_base(17), 17)):
            ports = set(range(base, base + span))
            assert base >= 20000 and base + span <= low, (base, low)
            assert not ports & seen
            seen |= ports


def test_a_bound_port_is_never_picked():
    # in this test worker's slice of the ports (the other worker binds in its own)
    start, low = port_range()
    held = []
    try:
        for p in range(start, low):
            s = socket.socket()
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                s.close()
                continue
            held.append(s)
            if len(held) == 50:
                break
        taken = {s.getsockname()[1] for s in held}
        for _ in range(5):
            base = free_tcp_base(5, lo=min(taken), hi=max(taken) + 100)
            assert min(taken) <= base < max(taken) + 100
            assert not taken & set(range(base, base + 5))
    finally:
        for s in held:
            s.close()


def test_each_xdist_worker_picks_in_a_slice_of_its_own(monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT", raising=False)
    assert worker_slice(20000, 32000) == (20000, 32000)
    assert port_range() == (20000, ephemeral_low())
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    slices = []
    for k in (0, 1):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", f"gw{k}")
        slices.append(worker_slice(20000, 32000))
        lo, top = port_range()
        assert (lo, top) == worker_slice(20000, ephemeral_low())
        for base, span in ((workers.free_udp_base(10), 10), (workers.free_tcp_base(17), 17)):
            assert lo <= base and base + span <= top, (base, lo, top)
        sitl = workers.sitl_process(count=3, gcs_port=None)  # not started: its ports only
        assert lo <= sitl.base_port and sitl.base_port + 3 <= top
        assert lo <= sitl.gcs_port < top
    assert slices == [(20000, 26000), (26000, 32000)]


def test_each_xdist_worker_keeps_to_cpus_of_its_own(monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT", raising=False)
    assert worker_cpus([0, 1, 2, 3]) == [0, 1, 2, 3]
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw0")
    assert worker_cpus([0, 1]) == [0] and worker_cpus([0, 1, 2, 3]) == [0, 2]
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw1")
    assert worker_cpus([0, 1]) == [1] and worker_cpus([0, 1, 2, 3]) == [1, 3]
    assert worker_cpus([5]) == [5]  # fewer CPUs than workers: gw1 shares the one there is
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "3")
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw2")
    assert worker_cpus([0, 1]) == [0]  # three workers on two CPUs: gw0 and gw2 share CPU 0
    monkeypatch.setenv("PYTEST_XDIST_WORKER", "gw1")
    assert worker_cpus([0, 1]) == [1]


def test_the_tests_sitl_runs_on_every_cpu_not_its_workers_one(tmp_path):
    from tests.swarm_fixtures import swarm_run, write_config

    run = swarm_run(write_config(tmp_path), 1, tmp_path / "run")  # (nothing started)
    assert run.sitl_preexec is workers.on_every_cpu
    probe = "import os; print(sorted(os.sched_getaffinity(0)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=30, preexec_fn=workers.on_every_cpu)
    assert out.stdout.strip() == str(sorted(workers.ALL_CPUS))


def test_a_failed_flights_progress_line_names_the_failed_companion_after_stop(tmp_path):
    """The flight tests' failure message is built after ``stop()``, when the roster watcher is
    closed: it still says which companion exited and what it said last."""
    from tests.swarm_fixtures import swarm_run, write_config

    run = swarm_run(write_config(tmp_path), 2, tmp_path / "run")
    run.out.mkdir(parents=True)
    (run.out / "companion-2.out").write_text("drone 2 [failsafe] info: offboard_lost: leaving "
                                             "→ failsafe\n")
    for i, code in ((1, 0), (2, 1)):
        run.procs[i] = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])
        run.procs[i].wait(30)
    run.stop()  # (nothing else was started)
    line = run.progress_line()
    assert "2 exited" in line and "drone 2 exited 1: drone 2 [failsafe] info: offboard_lost" in line
    assert "drone 1 exited" not in line
