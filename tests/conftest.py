"""Everything under ``tests/integration`` is marked ``integration`` by its folder, so
``-m "not integration"`` selects exactly the unit tests (``tests/unit``).

``make test`` runs the unit tests in two pytest-xdist workers and the integration tests but the
``solo`` ones in six (``-n 6``: three to a CPU); each worker keeps to CPUs of its own, and
everything it starts (the SITL, the companions) inherits them
(:func:`tests.workers.worker_cpus`). Ports need nothing here: the tests pick them in their
worker's own slice (:func:`tests.workers.free_udp_base`).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.workers import worker_cpus

INTEGRATION = Path(__file__).resolve().parent / "integration"


def _keep_to_own_cpus() -> None:
    if not hasattr(os, "sched_setaffinity"):
        return
    cpus = sorted(os.sched_getaffinity(0))
    mine = worker_cpus(cpus)
    if len(mine) < len(cpus):
        os.sched_setaffinity(0, mine)


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test in a file under ``tests/integration`` ``integration``."""
    for item in items:
        if INTEGRATION in item.path.parents:
            item.add_marker(pytest.mark.integration)


_keep_to_own_cpus()
