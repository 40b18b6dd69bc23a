"""``python -m bench core`` (controller core) · ``python -m bench sitl`` (SITL CPU per vehicle)."""

from __future__ import annotations

import sys


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in ("core", "sitl"):
        print("usage: python -m bench {core,sitl} [options]", file=sys.stderr)
        return 2
    which, rest = sys.argv[1], sys.argv[2:]
    if which == "core":
        from bench.core import main as run
    else:
        from sitl.bench import main as run  # type: ignore[no-redef]
    return run(rest)


if __name__ == "__main__":
    sys.exit(main())
