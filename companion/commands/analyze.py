"""``companion analyze LOG_OR_DIR``: summarise a flight (sim or real) from its logs — the
companion's CSVs or PX4's ULogs — as a table or JSON, with figures on request."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.analysis.summary import SUMMARY_COLUMNS, format_summary, summarize
from companion.commands.args import EXIT_OK, write_figures
from companion.errors import ConfigError
from companion.logs.reading import list_runs, read_flight


def ulog_id(text: str) -> tuple[str, int]:
    """An argparse ``type=`` for ``--ulog-id NAME=ID`` (a .ulg file's name → its drone id)."""
    name, sep, value = text.rpartition("=")
    try:
        drone_id = int(value)
    except ValueError:
        drone_id = 0
    if not sep or not name or drone_id < 1:
        raise ConfigError("--ulog-id", f"expected NAME=ID (e.g. log_3.ulg=2), got {text!r}")
    return name, drone_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path,
                   help="a flight-log .csv, a PX4 .ulg, or a folder of either")
    p.add_argument("--source", choices=("auto", "csv", "ulog"), default="auto",
                   help="read the companion's CSVs or PX4 ULogs (auto: CSVs if any, else ULogs)")
    p.add_argument("--config", type=Path, default=None,
                   help="swarm TOML whose curve ULogs are analysed on (default configs/sitl.toml)")
    p.add_argument("--ulog-id", type=ulog_id, action="append", default=[], metavar="NAME=ID",
                   help="drone id of a .ulg file not named vehicle-<id>.ulg (repeatable)")
    p.add_argument("--run", metavar="NAME",
                   help="the run to analyse in a folder of companion logs (default: the newest)")
    p.add_argument("--list-runs", action="store_true",
                   help="list the runs in the folder (name, files, span) and exit")
    p.add_argument("--plots", action="store_true", help="write PNG figures beside the logs")
    p.add_argument("--plots-dir", type=Path, help="where to write the figures")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    if args.list_runs:
        for r in list_runs(args.log):
            print(f"{r.name}  {len(r.files)} files  {r.end_s - r.start_s:7.1f} s  "
                  + " ".join(f.name for f in r.files))
        return EXIT_OK
    log = read_flight(args.log, args.source, args.config, dict(args.ulog_id), args.run,
                      None if args.plots else SUMMARY_COLUMNS)
    summary = summarize(log)
    if args.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(format_summary(summary))
    if args.plots:
        out = args.plots_dir or (args.log if args.log.is_dir() else args.log.parent)
        write_figures(log, out, "--plots-dir", args.json)
    return EXIT_OK
