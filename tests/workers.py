"""pytest-xdist workers side by side: each keeps to its own CPUs and its own ports.

``make test`` runs the tests in pytest-xdist workers (``-n 2``, and ``-n 6`` for the flights).
A test starting its processes (the SITL, the companions: a few CPU-seconds of imports and
config checks each, on every core they can get) would otherwise starve the other worker's
flight of its control ticks, and a companion whose loop is late holds
(``companion/drone/overload.py``); two tests picking ports at once in two workers could
otherwise pick the same ones. ``tests/conftest.py`` applies
:func:`worker_cpus`; tests pick their ports with :func:`free_udp_base` and
:func:`free_tcp_base` here (in :func:`port_range`), and start a SITL with :func:`sitl_process`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from swarm_sitl import process

#: The lowest port tests pick (the product's pickers' default too).
PORTS_LO = 20000
#: The CPUs this process could use before it kept to its worker's (tests/conftest.py).
ALL_CPUS: frozenset[int] = frozenset(os.sched_getaffinity(0)) if hasattr(
    os, "sched_getaffinity") else frozenset()


def on_every_cpu() -> None:
    """A ``preexec_fn``: the child runs on every CPU of :data:`ALL_CPUS`, not its worker's.
    For what stands in for a machine of its own beside the companions: the operator's (the
    browser driving the console: kept to one CPU with two other workers' flights, its renderer
    drew a third of the console's frames, a quarter of a second late) and the vehicles'
    flight controllers (the SITL: the multirotor model kept to one CPU fell behind its
    position stream, and a companion lost its position while joining)."""
    if ALL_CPUS:
        os.sched_setaffinity(0, ALL_CPUS)


def xdist_worker() -> tuple[int, int] | None:
    """``(K, W)`` inside pytest-xdist worker ``gwK`` of ``W`` workers; ``None`` outside one or
    with a single worker."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or "1")
    if count <= 1 or not worker.startswith("gw"):
        return None
    return int(worker[2:]) % count, count


def worker_slice(lo: int, top: int) -> tuple[int, int]:
    """``[lo, top)``, or in pytest-xdist worker ``gwK`` of ``W`` the K-th of W equal slices
    of it: tests running at once in different workers then never pick the same ports."""
    worker = xdist_worker()
    if worker is None:
        return lo, top
    k, count = worker
    width = (top - lo) // count
    return lo + k * width, lo + (k + 1) * width


def worker_cpus(cpus: Sequence[int]) -> list[int]:
    """``cpus``, or in pytest-xdist worker ``gwK`` of ``W`` every W-th of them from the K-th:
    the CPUs this worker keeps to. With more workers than CPUs, worker K keeps to CPU K mod C:
    the workers share the CPUs evenly, none of them spreading over all."""
    worker = xdist_worker()
    if worker is None:
        return list(cpus)
    k, count = worker
    return list(cpus)[k::count] or [list(cpus)[k % len(cpus)]]


def port_range() -> tuple[int, int]:
    """``(lo, hi)``: this worker's slice of the ports below the kernel's ephemeral range."""
    return worker_slice(PORTS_LO, process.ephemeral_low())


def free_udp_base(n: int) -> int:
    """:func:`swarm_sitl.process.free_udp_base` in this worker's :func:`port_range`."""
    lo, hi = port_range()
    return process.free_udp_base(n, lo=lo, hi=hi)


def free_tcp_base(span: int) -> int:
    """:func:`swarm_sitl.process.free_tcp_base` in this worker's :func:`port_range`."""
    lo, hi = port_range()
    return process.free_tcp_base(span, lo=lo, hi=hi)


def sitl_process(count: int = 3, gcs_port: int | None = 0, **kwargs: Any) -> process.SitlProcess:
    """A :class:`~swarm_sitl.process.SitlProcess` on ports of this worker's own (``gcs_port``
    ``None``: a free one of them, ``0``: no ground-station link), on every CPU unless
    ``preexec_fn`` is given (:func:`on_every_cpu`)."""
    kwargs.setdefault("preexec_fn", on_every_cpu)
    return process.SitlProcess(count=count, base_port=free_udp_base(count),
                               gcs_port=free_udp_base(1) if gcs_port is None else gcs_port,
                               **kwargs)
