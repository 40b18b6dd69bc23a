"""``companion preflight`` in-process: the real command and checklist on a fake autopilot and a
stub roster (no sockets); exit codes 0 / 1 / 2 and the JSON form."""

from __future__ import annotations

import json
import time

import pytest

from companion import cli
from companion.commands import preflight
from companion.link.swarm.store import LinkCounters
from companion.testing.fake_autopilot import FakeAutopilot

NAMES = ["config.gains", "config.fence", "config.altitude", "config.separation", "config.join",
         "mavlink.link", "px4.health", "px4.battery", "px4.gps", "px4.positioning", "px4.ekf",
         "px4.COM_OF_LOSS_T", "px4.COM_OBL_RC_ACT", "px4.MPC_XY_VEL_MAX", "px4.MPC_Z_VEL_MAX_UP",
         "px4.MPC_Z_VEL_MAX_DN", "px4.MPC_ACC_HOR_MAX", "px4.GF_ACTION", "swarm.zenoh",
         "swarm.clock", "log.dir"]


class Roster:
    """A read-only swarm view that sees drones ``live`` and no roster entries."""

    def __init__(self, live: set[int]) -> None:
        self.live, self.closed = frozenset(live), False

    def live_ids(self) -> frozenset[int]:
        return self.live

    def roster_received(self) -> dict:
        return {}

    def roster(self) -> dict:
        return {}

    def counters(self) -> LinkCounters:
        return LinkCounters()

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def ap(monkeypatch) -> FakeAutopilot:
    fake = FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), now_s=time.monotonic())
    monkeypatch.setattr("companion.commands.preflight.real_autopilot",
                        lambda cfg, drone_id, url, say, forward=True: fake)
    monkeypatch.setattr(preflight, "_watcher", lambda cfg, drone_id: (Roster({2}), None))
    monkeypatch.setattr(preflight, "ROSTER_LISTEN_S", 0.0)
    monkeypatch.setattr(preflight, "check_sessions", lambda *a, **k: None)  # (its port probe)
    return fake


@pytest.fixture
def config(tmp_path) -> str:
    path = tmp_path / "swarm.toml"
    path.write_text(f'[swarm]\ndrones = [1, 2]\n[log]\ndir = "{tmp_path / "logs"}"\n')
    return str(path)


def run(*args: str) -> int:
    return cli.main(["preflight", *args])


def test_a_ready_drone_passes_with_every_line(ap, config, capsys):
    assert run("--config", config, "--id", "1", "--wait", "2") == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[1] for ln in out[:-1]] == NAMES
    assert out[-1].startswith("preflight of drone 1: ") and out[-1].endswith(" 0 fail")
    assert "pass  swarm.zenoh" in "\n".join(out) and not ap.fences  # the command only reads


def test_json_and_a_low_battery_exit_1(ap, config, capsys):
    ap.battery_pct = 12.0
    assert run("--config", config, "--id", "1", "--json") == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["exit"] == 1 and doc["drone"] == 1
    assert [x["name"] for x in doc["lines"]] == NAMES
    (battery,) = [x for x in doc["lines"] if x["name"] == "px4.battery"]
    assert battery == {"name": "px4.battery", "verdict": "fail", "text": "12 %, below 25 %"}


def test_a_bad_px4_parameter_warns_but_passes(ap, config, capsys):
    ap.param_values["COM_OBL_RC_ACT"] = 0.0
    assert run("--config", config, "--id", "1") == 0
    assert "warn  px4.COM_OBL_RC_ACT" in capsys.readouterr().out


def test_no_autopilot_fails_the_link_and_says_why(ap, config, capsys):
    ap.link_up = False
    assert run("--config", config, "--id", "1", "--wait", "0.5") == 1
    captured = capsys.readouterr()
    assert "fail  mavlink.link" in captured.out and "cannot connect" in captured.err


def test_no_swarm_network_fails_its_line(ap, config, capsys, monkeypatch):
    monkeypatch.setattr(preflight, "_watcher", lambda cfg, drone_id: (None, "no route"))
    assert run("--config", config, "--id", "1") == 1
    assert "cannot open the swarm network: no route" in capsys.readouterr().out


@pytest.mark.parametrize("args", [["--config", "/nonexistent.toml", "--id", "1"],
                                  ["--id", "0"], ["--id", "1", "--wait", "-1"]])
def test_config_errors_exit_2(ap, config, capsys, args):
    if "--config" not in args:
        args = ["--config", config, *args]
    assert run(*args) == 2
    assert capsys.readouterr().err.startswith("config error: ")
