"""Bad command-line input: each case is one ``config error: FLAG: …`` line and exit 2, never a
traceback, and nothing is started or connected (in-process, ``companion.cli.main``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.cli import main
from companion.commands import demo, operate, status
from companion.commands import run as run_cmd
from companion.config.load import DEFAULT_CONFIG
from companion.errors import ConfigError
from companion.link.autopilot import mavsdk_autopilot

REAL_OPERATE_RUN = operate.run


def never(*args: object, **kwargs: object) -> None:
    raise AssertionError("bad input must be refused before anything runs or connects")


@pytest.fixture(autouse=True)
def nothing_flies(monkeypatch):
    """A check that fails to refuse would fly, send or listen: make that fail the test."""
    monkeypatch.setattr(run_cmd, "main_run", never)
    for verb in (operate, status, demo):
        monkeypatch.setattr(verb, "run", never)


def one_config_error(capsys, argv: list[str], flag: str) -> str:
    code = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, (argv, captured)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"config error: {flag}: "), lines
    assert "Traceback" not in captured.err + captured.out
    return lines[0]


def toml(tmp_path: Path, text: str) -> str:
    path = tmp_path / "swarm.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


RUN = ["run", "--config", str(DEFAULT_CONFIG)]


@pytest.mark.parametrize("drone_id", ["70000", "65535", "0", "-1", "abc", "1.5"])
def test_run_refuses_ids_outside_1_to_65534(capsys, drone_id):
    line = one_config_error(capsys, [*RUN, "--id", drone_id], "--id")
    assert "1..65534" in line or "integer" in line


def test_run_refuses_an_id_whose_mavlink_port_passes_65535(tmp_path, capsys):
    cfg = toml(tmp_path, "[mavlink]\nbase_port = 65000\n")
    line = one_config_error(capsys, ["run", "--config", cfg, "--id", "600"], "--id")
    assert "mavlink.base_port" in line and "65599" in line


def test_an_explicit_connect_url_needs_no_mavlink_port(tmp_path, monkeypatch):
    cfg = toml(tmp_path, "[mavlink]\nbase_port = 65000\n")
    monkeypatch.setattr(run_cmd, "main_run", lambda *a: 0)
    monkeypatch.setattr(run_cmd, "check_sessions", lambda *a, **k: None)  # (its port probe)
    assert main(["run", "--config", cfg, "--id", "600",
                 "--connect", "serial:///dev/ttyAMA0:921600"]) == 0


def test_run_refuses_an_id_whose_loopback_zenoh_port_passes_65535(tmp_path, capsys):
    cfg = toml(tmp_path, "[zenoh]\nport_base = 65000\n")
    line = one_config_error(capsys, ["run", "--config", cfg, "--id", "600"], "--id")
    assert "zenoh.port_base" in line and "65600" in line


@pytest.mark.parametrize("log_dir", ["/proc/x", "FILE/sub"])
def test_run_refuses_an_unwritable_log_dir_before_connecting(tmp_path, capsys, monkeypatch,
                                                              log_dir):
    monkeypatch.undo()  # the real main_run, with links that must never be opened
    monkeypatch.setattr(run_cmd, "ZenohNeighbourLink", never)
    monkeypatch.setattr(mavsdk_autopilot, "MavsdkAutopilot", never)
    monkeypatch.setattr(run_cmd, "check_sessions", lambda *a, **k: None)  # (its port probe)
    blocker = tmp_path / "FILE"
    blocker.write_text("a file, not a folder")
    log_dir = log_dir.replace("FILE", str(blocker))
    line = one_config_error(capsys, [*RUN, "--id", "1", "--log-dir", log_dir], "log.dir")
    assert f"cannot write {log_dir}/agent-001-" in line  # agent-001-<UTC start>.csv


@pytest.mark.parametrize("drone_id", ["-1", "0", "70000"])
def test_swarm_refuses_bad_ids(capsys, drone_id):
    argv = ["swarm", "land", "--config", str(DEFAULT_CONFIG), "--id", drone_id]
    one_config_error(capsys, argv, "--id")


@pytest.mark.parametrize("verb", [["run"], ["preflight"], ["swarm", "land"],
                                  ["service", "install"]])
def test_an_id_outside_swarm_drones_is_named_as_not_a_member(tmp_path, capsys, monkeypatch,
                                                             verb):
    monkeypatch.setattr(operate, "run", REAL_OPERATE_RUN)  # the check is in it, before sending
    monkeypatch.setattr(operate, "send_command", never)
    cfg = toml(tmp_path, "[swarm]\ndrones = [1, 2, 3]\n")
    line = one_config_error(capsys, [*verb, "--config", cfg, "--id", "4"], "--id")
    assert line == ("config error: --id: drone 4 is not in the swarm: not in "
                    "swarm.drones = [1, 2, 3]")


def test_under_mtls_an_id_outside_the_access_rules_is_not_a_member(tmp_path, capsys):
    cfg = toml(tmp_path, '[security]\nprofile = "mtls"\n')
    line = one_config_error(capsys, ["run", "--config", cfg, "--id", "17"], "--id")
    assert "drone 17 is not in the swarm" in line and "drones 1..16" in line


def test_a_member_or_an_open_swarm_passes_the_membership_check(tmp_path, monkeypatch):
    monkeypatch.setattr(run_cmd, "main_run", lambda *a: 0)
    monkeypatch.setattr(run_cmd, "check_sessions", lambda *a, **k: None)  # (its port probe)
    listed = toml(tmp_path, "[swarm]\ndrones = [1, 2, 3]\n")
    assert main(["run", "--config", listed, "--id", "3"]) == 0
    assert main(["run", "--config", str(DEFAULT_CONFIG), "--id", "40"]) == 0  # profile none


@pytest.mark.parametrize("wait", ["-1", "nan", "inf", "-inf", "601", "soon"])
def test_status_wait_must_be_finite_seconds_up_to_600(capsys, wait):
    argv = ["status", "--config", str(DEFAULT_CONFIG), "--once", f"--wait={wait}"]
    one_config_error(capsys, argv, "--wait")


@pytest.mark.parametrize("drones", ["0", "-3", "101", "100000", "many"])
def test_demo_drones_must_be_1_to_100(capsys, drones):
    one_config_error(capsys, ["demo", "--drones", drones], "--drones")


def test_a_demo_of_a_config_that_lists_other_drones_is_refused_before_it_starts(
        monkeypatch, tmp_path):
    thirty = Path(__file__).resolve().parents[2] / "configs" / "sitl-30.toml"
    monkeypatch.setattr(demo, "SwarmRun", never)
    with pytest.raises(ConfigError) as err:
        demo.run_demo(thirty, 5, 10.0, tmp_path)
    assert [key for key, _ in err.value.problems] == ["swarm.drones"]
    assert "lists drones 1 … 30: pass --drones 30" in str(err.value)
    odd = tmp_path / "odd.toml"
    odd.write_text('[swarm]\ndrones = [2, 4]\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="lists drones 2, 4: the demo flies ids 1 … N only"):
        demo.check_listed_drones(odd, 2)
    demo.check_listed_drones(thirty, 30)  # the ids it lists: flown
    demo.check_listed_drones(DEFAULT_CONFIG, 7)  # none listed: any number


def test_the_demo_waits_longer_for_a_larger_swarm_to_join_and_to_land():
    assert demo.join_timeout_s(5) == 120.0 and demo.land_timeout_s(5) == 90.0
    # 30 drones on configs/sitl-30.toml: in formation 84 s after the start, the last one
    # landed 98 s after the land command (2026-12-24)
    assert demo.join_timeout_s(30) >= 1.5 * 84.0 and demo.land_timeout_s(30) >= 1.5 * 98.0


@pytest.mark.parametrize("seconds", ["-1", "nan", "inf", "1e9"])
def test_demo_formation_seconds_must_be_finite_and_bounded(capsys, seconds):
    one_config_error(capsys, ["demo", "--formation-s", seconds], "--formation-s")


@pytest.mark.parametrize("argv", [["--wind", "-1"], ["--wind", "nan"],
                                  ["--model", "multirotor", "--wind", "21"]])
def test_demo_wind_must_be_0_to_20_m_s(capsys, argv):
    one_config_error(capsys, ["demo", *argv], "--wind")


def test_demo_model_wind_and_sensing_go_to_the_sitl():
    from argparse import Namespace

    from companion.errors import ConfigError

    def args(**kw):
        return Namespace(**{"model": None, "wind": None, "sensing": None, **kw})

    assert demo.sitl_args(args(model="multirotor", wind=2.5, sensing="gps")) == [
        "--model", "multirotor", "--wind", "2.5", "--sensing", "gps"]
    assert demo.sitl_args(args()) == ["--model", "point"]
    assert demo.sitl_args(args(wind=3.0)) == ["--model", "multirotor", "--wind", "3"]
    with pytest.raises(ConfigError, match="--wind"):
        demo.sitl_args(args(model="point", wind=3.0))


@pytest.mark.parametrize(("flag", "value", "key"), [
    ("--seed", "-1", "sim.seed"),
    ("--speed-max", "1e30", "limits.speed_max_m_s"),
    ("--radius", "nan", "curve.radius_m"),
    ("--duration", "inf", "sim.duration_s"),
])
def test_sim_flags_are_validated_like_the_file(tmp_path, capsys, flag, value, key):
    one_config_error(capsys, ["sim", flag, value, "--out", str(tmp_path)], key)


def test_sim_refuses_an_unwritable_out_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    argv = ["sim", "--agents", "2", "--duration", "1", "--out", str(blocker / "run")]
    assert "cannot write" in one_config_error(capsys, argv, "--out")


def test_analyze_a_log_with_a_non_numeric_cell_is_one_flight_log_error(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "--agents", "2", "--duration", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    path = out / "agent-002.csv"
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[10] = "abc"  # x_m
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    assert main(["analyze", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"flight log error: {path}: line 6, column 11 (x_m): 'abc' is not a number"]
