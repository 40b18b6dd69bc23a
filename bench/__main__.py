"""``python -m bench all|loop|cost|link|scale|convergence|analysis|batch|airframe [--quick]
[--json PATH]``: the performance benchmark (README.md, "Performance"); not part of the tests'
pass/fail. ``python -m bench fidelity|setpoints|safety [--case NAME]``: the airframe's proof
(docs/airframe.md; bench/airframe_parts.py), flights measured on the SITL's truth, not in
``all``.

``all`` runs every part in that order and prints one table; each part by name prints its rows.
Both write JSON (default ``runs/bench/bench.json``). ``--quick`` runs each part's pure code on
small or made-up inputs (the smoke test). The older commands keep their own options:
``core`` (= the batch part's detail), ``zenoh`` (one link measurement), ``sitl`` (SITL CPU per
vehicle), ``profiles`` (the mtls profile's cost), ``threads`` and ``tick`` (where a companion's
CPU goes: bench/threads.py).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.measure import Row, load_average, machine, now_utc, wait_quiet

PARTS = ("loop", "cost", "link", "scale", "convergence", "analysis", "batch", "airframe")
OLD = ("core", "sitl", "zenoh", "profiles", "threads", "tick")
PROOF = ("fidelity", "setpoints", "safety")

Part = Callable[[bool], tuple[dict[str, Any], list[Row]]]


def part(name: str, cases: list[str] | None = None) -> Part:
    if name in PROOF:
        from bench import airframe_parts as ap

        run = {"fidelity": ap.run_fidelity, "setpoints": ap.run_setpoints,
               "safety": ap.run_safety}[name]
        return lambda quick: run(quick, cases)
    if name in ("loop", "cost", "scale"):
        from bench import stack

        return {"loop": stack.run_loop, "cost": stack.run_cost, "scale": stack.run_scale}[name]
    if name == "link":
        from bench.zenoh_bench import run
    elif name == "convergence":
        from bench.convergence import run
    elif name == "analysis":
        from bench.analyze_bench import run
    elif name == "airframe":
        from bench.airframe_bench import run
    else:
        from bench.law_bench import run
    return run


def run_parts(names: list[str], quick: bool, json_path: Path | None,
              cases: list[str] | None = None) -> dict[str, Any]:
    from bench.report import print_rows, write_json

    doc: dict[str, Any] = {"machine": machine(), "date_utc": now_utc(), "quick": quick,
                           "load_average_before": list(load_average()), "parts": {}, "rows": []}
    rows: list[Row] = []
    t0 = time.monotonic()
    for name in names:
        # (the airframe's proof is measured on the SITL's truth, not the CPU: no wait)
        waited_s, idle = (0.0, 1.0) if quick or name in PROOF else wait_quiet()
        t = time.monotonic()
        print(f"[bench {time.monotonic() - t0:6.1f} s] {name} … (after {waited_s:.0f} s for a "
              f"quiet machine: {100.0 * idle:.0f} % idle)", file=sys.stderr, flush=True)
        try:
            data, part_rows = part(name, cases)(quick)
        except Exception as exc:  # one part failing (a flight that did not form…) ends no run
            data, part_rows = {"error": f"{type(exc).__name__}: {exc}"}, [
                Row(name, "FAILED", f"{type(exc).__name__}: {exc}"[:100])]
        if quick:  # made-up or tiny inputs: no figure is held against its target
            part_rows = [Row(r.part, r.what, r.value, r.target) for r in part_rows]
        data["seconds"] = round(time.monotonic() - t, 1)
        data["quiet_wait_s"], data["idle_before"] = round(waited_s, 1), round(idle, 3)
        doc["parts"][name] = data
        rows += part_rows
    doc["rows"] = [r.as_dict() for r in rows]
    doc["seconds"] = round(time.monotonic() - t0, 1)
    doc["load_average_after"] = list(load_average())
    if quick:
        print("--quick: made-up flights and tiny inputs (a smoke test), not measurements")
    print(f"machine: {doc['machine']}; {doc['date_utc']}; load average before "
          f"{doc['load_average_before'][0]:.2f}, after {doc['load_average_after'][0]:.2f}; "
          f"{doc['seconds']:.0f} s")
    print_rows(rows)
    if json_path is not None:
        write_json(json_path, doc)
        print(f"JSON: {json_path}")
    return doc


def main(argv: list[str] | None = None) -> int:
    from bench.report import DEFAULT_JSON

    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] not in ("all", *PARTS, *PROOF, *OLD):
        print(f"usage: python -m bench {{all,{','.join(PARTS)}}} [--quick] [--json PATH]\n"
              f"       python -m bench {{{','.join(PROOF)}}} [--case NAME] [--quick] "
              f"[--json PATH]\n"
              f"       python -m bench {{{','.join(OLD)}}} [options]", file=sys.stderr)
        return 2
    which, rest = args[0], args[1:]
    if which in OLD:
        return _old(which, rest)
    ap = argparse.ArgumentParser(prog=f"python -m bench {which}")
    ap.add_argument("--quick", action="store_true",
                    help="small or made-up inputs, no real-stack flight (the smoke test)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON,
                    help=f"write the results here (default {DEFAULT_JSON})")
    ap.add_argument("--case", action="append", default=None, metavar="NAME",
                    help="fidelity, setpoints: fly only this case (repeatable): paper, exact; "
                         "acceleration, velocity, pva")
    a = ap.parse_args(rest)
    run_parts(list(PARTS) if which == "all" else [which], a.quick, a.json, a.case)
    return 0


def _old(which: str, rest: list[str]) -> int:
    if which == "core":
        from bench.law_bench import main as run
    elif which == "sitl":
        from swarm_sitl.cpu_bench import main as run  # type: ignore[no-redef]
    elif which == "profiles":
        from bench.profiles import main as run  # type: ignore[no-redef]
    elif which in ("threads", "tick"):
        from bench.threads import main as threads

        return threads(rest, which)
    else:
        from bench.zenoh_bench import main as run  # type: ignore[no-redef]
    return run(rest)


def _exit_on_sigterm(signum: int, _frame: Any) -> None:
    """A terminated bench unwinds as an interrupted one does: every flight's ``finally``
    stops the SITL, the companions and the baselines it started."""
    raise SystemExit(128 + signum)


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    sys.exit(main())
