"""``make test`` runs all but the ``solo`` tests in two pytest-xdist workers (``-n 2``).

Each worker then keeps to CPUs of its own, and everything it starts (the SITL, the companions)
inherits them: a test starting its processes (a few CPU-seconds of imports and config checks
each, on every core they can get) would otherwise starve the other worker's flight of its
control ticks, and a companion whose loop is late holds (``companion/drone/overload.py``).
Ports need nothing here: each worker picks them in its own slice
(``swarm_sitl.process.worker_slice``).
"""

from __future__ import annotations

import os

from swarm_sitl.process import worker_cpus


def _keep_to_own_cpus() -> None:
    if not hasattr(os, "sched_setaffinity"):
        return
    cpus = sorted(os.sched_getaffinity(0))
    mine = worker_cpus(cpus)
    if len(mine) < len(cpus):
        os.sched_setaffinity(0, mine)


_keep_to_own_cpus()
