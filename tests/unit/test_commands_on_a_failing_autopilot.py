"""Each command that talks to the autopilot (``run``, ``preflight``), driven in-process against
the fake autopilot's failure modes — no heartbeat, a heartbeat only, slow answers, a port
another program holds — ends with its exit code and says the cause in one line, never a
traceback, never a hang (hypothesis draws the command, the mode, the drone and ``--json``)."""

from __future__ import annotations

import contextlib
import io
import logging
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion import cli
from companion.checklist import facts
from companion.commands import preflight as preflight_cmd
from companion.commands import run as run_cmd
from companion.drone import identity
from companion.link.swarm.store import LinkCounters
from companion.shell import app as app_module
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_bus import InMemoryBus

#: Each mode: the fake's settings.
MODES: dict[str, dict[str, object]] = {
    "no heartbeat": {"link_up": False},
    "heartbeat only": {"answers": False, "position_frozen": True},
    "slow answers": {"answer_delay_s": 0.5},  # beyond the checklist's reads (0.2 s here)
    "port taken": {"port_taken": True},
}
#: (command, mode) → the exit code, and what the one line that says why holds. Slow answers
#: are warnings to preflight (PX4's parameters not read), and a fence that ``run`` could not
#: upload: it does not arm without it.
EXPECTED: dict[tuple[str, str], tuple[int, str]] = {
    ("run", "no heartbeat"): (1, "cannot connect: no autopilot heartbeat within 0.3 s"),
    ("preflight", "no heartbeat"): (1, "cannot connect: no autopilot heartbeat within 0.3 s"),
    ("run", "heartbeat only"): (1, "preflight: fail px4.ekf: no position received"),
    ("preflight", "heartbeat only"): (1, "no position received"),
    ("run", "slow answers"): (1, "preflight: fail px4.geofence: not uploaded, PX4 cannot "
                              "enforce it: no answer within 0.2 s"),
    ("preflight", "slow answers"): (0, "8 warn, 0 fail"),
    ("run", "port taken"): (1, "cannot connect: cannot open MAVLink connection fake://: "
                            "[Errno 98] Address already in use"),
    ("preflight", "port taken"): (1, "cannot connect: cannot open MAVLink connection "
                                  "fake://: [Errno 98] Address already in use"),
}
#: Every command ends within this (its waits are 0.3 s here; the checklist's reads 0.2 s).
END_WITHIN_S = 8.0


class Roster:
    """A read-only swarm view that sees drone ``me`` alone."""

    def __init__(self, me: int) -> None:
        self.me = me

    def live_ids(self) -> frozenset[int]:
        return frozenset({self.me})

    def roster_received(self) -> dict:
        return {}

    def roster(self) -> dict:
        return {}

    def counters(self) -> LinkCounters:
        return LinkCounters()

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def config(tmp_path_factory: pytest.TempPathFactory) -> str:
    folder = tmp_path_factory.mktemp("failing")
    path = folder / "swarm.toml"
    path.write_text(f'[swarm]\ndrones = [1, 2, 3]\n[mavlink]\nconnect_timeout_s = 0.3\n'
                    f'[log]\ndir = "{folder / "logs"}"\n', encoding="utf-8")
    return str(path)


def fake(mode: str) -> FakeAutopilot:
    return FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), now_s=time.monotonic(),
                         **MODES[mode])  # type: ignore[arg-type]


def drive(monkeypatch: pytest.MonkeyPatch, argv: list[str], mode: str) -> tuple[int, str]:
    """``companion ARGV`` on the fake in ``mode``; the exit code and everything it said."""
    ap = fake(mode)
    for module in (run_cmd, preflight_cmd):
        monkeypatch.setattr(module, "real_autopilot", lambda *a, **k: ap)
        monkeypatch.setattr(module, "check_sessions", lambda *a, **k: None)  # (its sockets)
    bus = InMemoryBus()
    monkeypatch.setattr(run_cmd, "ZenohNeighbourLink", lambda json5, swarm, i: bus.link(swarm, i))
    monkeypatch.setattr(preflight_cmd, "_watcher", lambda cfg, i: (Roster(i), None))
    monkeypatch.setattr(preflight_cmd, "ROSTER_LISTEN_S", 0.0)
    monkeypatch.setattr(facts, "READ_TIMEOUT_S", 0.2)
    monkeypatch.setattr(app_module, "RUN_CHECKLIST_WAIT_S", 0.3)
    monkeypatch.setattr(identity, "LISTEN_BEFORE_START_S", 0.1)
    out, err = io.StringIO(), io.StringIO()
    start = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
        logging.getLogger("companion").handlers.clear()  # configure() wrote to our stdout
    assert time.monotonic() - start < END_WITHIN_S, (argv, mode)
    return code, out.getvalue() + err.getvalue()


@pytest.mark.parametrize(("command", "mode"), sorted(EXPECTED))
@settings(max_examples=2, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(drone_id=st.integers(1, 3), as_json=st.booleans())
def test_every_command_ends_with_its_code_and_the_cause_in_one_line(
        monkeypatch, config, command, mode, drone_id, as_json):
    argv = [command, "--config", config, "--id", str(drone_id)]
    if command == "preflight":
        argv += ["--wait", "0.3"] + (["--json"] if as_json else [])
    else:
        argv += ["--log-dir", str(Path(config).parent / "logs" / f"d{drone_id}")]
    with monkeypatch.context() as m:
        code, said = drive(m, argv, mode)
    want_code, why = EXPECTED[command, mode]
    if command == "preflight" and as_json and mode == "slow answers":
        why = '"exit": 0'
    assert code == want_code, (argv, mode, said)
    assert "Traceback" not in said, said
    lines = [ln for ln in said.splitlines() if why in ln]
    assert len(lines) == 1, (argv, mode, said)
