"""``companion service install``: the rendered systemd unit, its command line, the CLI, and
``companion --version``."""

from __future__ import annotations

import getpass
import shutil
import stat
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from companion.cli import main
from companion.config.load import DEFAULT_CONFIG, parse_config
from companion.shell.systemd_unit import companion_command, make_spec, render_unit, systemd_quote
from tests.unit_file import environment, exec_argv, parse_unit

#: A user of this computer (the unit's User= must exist where it is installed).
ME = getpass.getuser()


def rendered(tmp_path: Path, config: Path = DEFAULT_CONFIG, drone_id: int = 3,
             flight: dict | None = None) -> dict[str, dict[str, list[str]]]:
    cfg = parse_config({"flight": flight or {}}, drone_id)
    return parse_unit(render_unit(make_spec(cfg, drone_id, config, ME, tmp_path)))


def one(unit: dict[str, dict[str, list[str]]], section: str, key: str) -> str:
    values = unit[section][key]
    assert len(values) == 1, (key, values)
    return values[0]


def test_the_unit_runs_this_companion_for_one_drone_and_never_autostarts(tmp_path):
    unit = rendered(tmp_path)
    argv = exec_argv(one(unit, "Service", "ExecStart"))
    assert argv == [*companion_command(), "run", "--config", str(DEFAULT_CONFIG.absolute()),
                    "--id", "3"]
    assert "--autostart" not in argv and Path(argv[0]).is_absolute()
    assert one(unit, "Service", "User") == ME
    assert one(unit, "Service", "WorkingDirectory") == str(tmp_path)
    assert environment(unit["Service"]["Environment"]) == {"PYTHONUNBUFFERED": "1"}
    assert one(unit, "Install", "WantedBy") == "multi-user.target"
    assert "drone 3" in one(unit, "Unit", "Description")


def test_the_unit_notifies_restarts_within_a_limit_and_logs_to_the_journal(tmp_path):
    unit = rendered(tmp_path)
    svc = {k: v[0] for k, v in unit["Service"].items()}
    assert svc["Type"] == "notify" and svc["NotifyAccess"] == "main"
    assert int(svc["WatchdogSec"]) > 0
    assert svc["Restart"] == "on-failure" and svc["RestartPreventExitStatus"] == "2"
    assert int(one(unit, "Unit", "StartLimitIntervalSec")) > 0
    assert int(one(unit, "Unit", "StartLimitBurst")) > 0
    assert svc["StandardOutput"] == svc["StandardError"] == "journal"
    assert svc["SyslogIdentifier"] == "companion-3"
    # a killed companion's mavsdk-component-metadata-* directory goes with the service's /tmp
    assert svc["PrivateTmp"] == "yes" and svc["NoNewPrivileges"] == "yes"


def test_the_timeouts_leave_room_for_connect_preflight_and_the_landing(tmp_path):
    unit = rendered(tmp_path, flight={"shutdown_timeout_s": 120.0})
    assert int(one(unit, "Service", "TimeoutStopSec")) > 120 + 3  # + the final land
    assert int(one(unit, "Service", "TimeoutStartSec")) > 20 + 20  # connect + preflight


@pytest.mark.parametrize("name", ["my swarm.toml", "100%.toml", "$HOME.toml", 'a"b\\c.toml'])
def test_odd_paths_reach_the_command_line_unchanged(tmp_path, name):
    config = tmp_path / name
    argv = exec_argv(one(rendered(tmp_path, config), "Service", "ExecStart"))
    assert argv[argv.index("--config") + 1] == str(config)
    assert systemd_quote("plain/path.toml") == "plain/path.toml"


def run_cli(*args: str) -> int:
    return main(["service", "install", *args])


def test_install_writes_the_printed_unit_readable_by_all(tmp_path, capsys):
    base = ("--id", "2", "--config", str(DEFAULT_CONFIG), "--user", ME, "--workdir",
            str(tmp_path))
    assert run_cli(*base, "--print") == 0
    printed = capsys.readouterr().out
    assert run_cli(*base, "--unit-dir", str(tmp_path)) == 0
    path = tmp_path / "companion@2.service"
    assert path.read_text() == printed
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert "systemctl enable --now companion@2.service" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["companion@2.service"]


@pytest.mark.parametrize("flag, value, key", [
    ("--user", "pi\nExecStartPre=/bin/evil", "--user"),
    ("--user", "two words", "--user"),
    ("--workdir", "/no/such/folder", "--workdir"),
    ("--unit-dir", "/no/such/folder", "--unit-dir"),
    ("--id", "0", "--id"),
    ("--user", "nobody-here-x", "--user"),
])
def test_bad_input_is_a_config_error_naming_the_flag(tmp_path, capsys, flag, value, key):
    args = {"--id": "2", "--config": str(DEFAULT_CONFIG), "--user": ME,
            "--workdir": str(tmp_path), "--unit-dir": str(tmp_path), flag: value}
    assert run_cli(*[w for kv in args.items() for w in kv]) == 2
    assert f"config error: {key}: " in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_a_bad_config_is_refused_before_any_unit_is_written(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[control]\nk_v = 3.0\n")
    assert run_cli("--id", "1", "--config", str(bad), "--unit-dir", str(tmp_path)) == 2
    assert "config error: control.k_v" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["bad.toml"]


def test_the_default_user_is_the_one_who_ran_sudo(tmp_path, monkeypatch):
    monkeypatch.setenv("SUDO_USER", "root")
    cfg = parse_config({}, 1)
    assert make_spec(cfg, 1, DEFAULT_CONFIG, None, tmp_path).user == "root"


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"companion {version('swarm-companion')}\n"


def test_the_companion_command_is_the_one_beside_this_python():
    command = companion_command()
    assert Path(command[0]).parent == Path(sys.executable).absolute().parent


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_itself_finds_nothing_to_say_about_the_unit(tmp_path):
    assert run_cli("--id", "4", "--config", str(DEFAULT_CONFIG), "--user", "root",
                   "--workdir", str(tmp_path), "--unit-dir", str(tmp_path)) == 0
    unit = tmp_path / "companion@4.service"
    done = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and unit.name not in done.stdout + done.stderr, done.stderr


def test_the_lines_say_what_is_missing_and_how_to_fix_it(tmp_path, capsys):
    base = ["--id", "2", "--workdir", str(tmp_path)]
    assert run_cli(*base, "--config", str(DEFAULT_CONFIG), "--user", "nobody-here-x",
                   "--print") == 2
    assert capsys.readouterr().err == ("config error: --user: no user 'nobody-here-x' on this "
                                       "computer (make it: sudo adduser nobody-here-x; or name "
                                       "who runs the companion with --user)\n")
    assert run_cli(*base, "--config", str(DEFAULT_CONFIG), "--unit-dir",
                   str(tmp_path / "none")) == 2
    err = capsys.readouterr().err
    assert "is not a folder (is systemd installed here?" in err and "sudo" not in err
    secure = tmp_path / "secure.toml"
    secure.write_text('[security]\nprofile = "mtls"\nkeys_dir = "no-keys"\n')
    assert run_cli(*base, "--config", str(secure), "--unit-dir", str(tmp_path)) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("config error: security.keys_dir: ")
    assert "lacks ca.pem, drone-2.pem, drone-2.key" in err[0]
    assert not (tmp_path / "companion@2.service").exists()
