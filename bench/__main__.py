"""``python -m bench core|sitl|zenoh|profiles``: core speed, SITL CPU per vehicle, neighbour
link, the cost of the secure profile."""

from __future__ import annotations

import sys


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in ("core", "sitl", "zenoh", "profiles"):
        print("usage: python -m bench {core,sitl,zenoh,profiles} [options]", file=sys.stderr)
        return 2
    which, rest = sys.argv[1], sys.argv[2:]
    if which == "core":
        from bench.core import main as run
    elif which == "sitl":
        from swarm_sitl.bench import main as run  # type: ignore[no-redef]
    elif which == "profiles":
        from bench.profiles import main as run  # type: ignore[no-redef]
    else:
        from bench.zenoh_link import main as run  # type: ignore[no-redef]
    return run(rest)


if __name__ == "__main__":
    sys.exit(main())
