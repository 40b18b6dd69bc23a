"""``python -m sitl`` / ``sitl``: run a fleet until SIGINT/SIGTERM (or ``--duration``)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Sequence

from .fleet import Fleet
from .fleet_config import ConfigError, FleetConfig, from_args

READY_PREFIX = "sitl: ready"


async def run(cfg: FleetConfig) -> dict[str, object]:
    """Run a fleet in this process until a signal or ``cfg.duration_s``; returns the summary."""
    fleet = Fleet(cfg)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await fleet.start()
    ports = fleet.local_ports()
    print(
        f"{READY_PREFIX} count={cfg.count} base_port={cfg.base_port} gcs_port={cfg.gcs_port} "
        f"sysids=1..{cfg.count} pid={os.getpid()} vehicle_local_ports="
        f"{','.join(str(p[0]) for p in ports)}",
        flush=True,
    )
    waiter = asyncio.create_task(fleet.wait())
    stopper = asyncio.create_task(stop.wait())
    try:
        await asyncio.wait({waiter, stopper}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        waiter.cancel()
        stopper.cancel()
        await fleet.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    summary = fleet.summary()
    if not cfg.quiet:
        print("sitl: exit " + json.dumps(summary), flush=True)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point. Exit status 0 on a clean stop, 2 on bad configuration."""
    try:
        cfg = from_args(argv)
    except ConfigError as e:
        for key, problem in e.problems:  # one line per problem, naming the key or flag
            print(f"sitl: error: {key}: {problem}", file=sys.stderr)
        return 2
    try:
        asyncio.run(run(cfg))
    except OSError as e:
        print(f"sitl: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
