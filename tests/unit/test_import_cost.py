"""What the two paths a user waits on import: ``companion analyze`` of CSV logs (no config
model, controller or ULog reader: 0.3 s of start-up) and ``companion run`` (no MAVLink dialect of
its own: MAVSDK parses the autopilot's messages). Each in a fresh interpreter."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from companion.analysis.batch_sim import simulate, write_sim_log
from companion.config.load import load_config


def imported_after(code: str) -> set[str]:
    probe = f"{code}\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=60)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_analyze_of_csv_logs_needs_no_config_controller_or_ulog_reader(tmp_path: Path) -> None:
    cfg = load_config(None, overrides={"sim": {"agents": 3, "duration_s": 5.0}})
    log = simulate(cfg)
    assert log is not None
    write_sim_log(log, tmp_path)
    mods = imported_after(
        "import contextlib, io, json\nfrom companion.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        f"    assert main(['analyze', {str(tmp_path)!r}, '--json']) == 0\n"
        "assert json.loads(out.getvalue())['final_spacing_error_pct'] >= 0.0")
    # it did analyze
    assert "companion.logs.flight_log" in mods and "companion.analysis.summary" in mods
    heavy = {"pydantic", "companion.config.schema", "companion.law.control",
             "companion.logs.ulog_reader", "companion.checklist.facts", "companion.drone",
             "pandas"}  # (pyarrow's to_numpy imports it where it is installed: 50 MB)
    assert not heavy & mods, sorted(heavy & mods)


def test_the_companion_run_path_has_no_mavlink_dialect_of_its_own() -> None:
    mods = imported_after("import companion.shell.app, companion.link.autopilot.mavsdk_autopilot, "
                          "companion.link.autopilot.pin, companion.link.swarm.zenoh_link")
    assert "companion.link.autopilot.pin" in mods and "mavsdk" in mods
    assert not {m for m in mods if m.startswith("pymavlink")}


#: What ``companion run`` (loopback Zenoh, ``security.profile = "none"``, a local frame) may
#: import beyond the standard library: MAVSDK and Zenoh, and pydantic (the config model).
RUN_PATH_PACKAGES = {"companion", "mavsdk", "zenoh", "pydantic", "pydantic_core",
                     "annotated_types", "typing_extensions", "typing_inspection"}


def test_the_run_path_imports_only_what_it_uses_at_run_time() -> None:
    """Up to connecting, as ``companion.commands.run.run_drone`` does: the config loaded and
    checked, the Zenoh config made, the autopilot and the shell built. No numpy (13 MB: the
    law and its load-time checks run on floats), no cryptography (only under ``mtls``: 12 MB),
    no pymap3d (only in a geodetic frame), no analysis, plots, console, ULog or CSV reader,
    and nothing else from outside the standard library."""
    mods = imported_after(
        "from companion.commands.run import *\n"
        "from companion.config.load import load_config\n"
        "from companion.link.autopilot.connect import real_autopilot\n"
        "from companion.link.swarm.session import zenoh_json5\n"
        "from companion.testing.fake_bus import FakeNeighbourLink, InMemoryBus\n"
        "cfg = load_config(None, drone_id=1)\n"
        "zenoh_json5(cfg, 1)\n"
        "ap = real_autopilot(cfg, 1, None, print)\n"
        # (the fake link stands in for Zenoh's, which would connect; zenoh_link imports zenoh)
        "app = DroneApp(cfg, 1, ap, FakeNeighbourLink(InMemoryBus(), 'x', 1), None)")
    outside = {m.split(".")[0] for m in mods} - set(sys.stdlib_module_names)
    outside -= {m for m in outside if m.startswith("_")}  # (the editable install's finder)
    assert outside == RUN_PATH_PACKAGES, sorted(outside ^ RUN_PATH_PACKAGES)
    assert not {m for m in mods if m.startswith(("companion.analysis", "companion.console",
                                                 "companion.logs.reading",
                                                 "companion.logs.ulog_reader"))}
