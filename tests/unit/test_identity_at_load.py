"""A drone's identity and the Zenoh files are checked at load, before anything connects: the
certificate names the drone, is signed by ca.pem, matches its key and is valid by this
computer's clock; the router's certificate is a router's; every Zenoh file parses. Each mistake
is one ``config error: KEY: …`` line and exit 2 (in-process, ``companion.cli.main``)."""

from __future__ import annotations

import datetime as dt
import logging
import shutil
from pathlib import Path

import pytest

from companion.cli import main
from companion.commands import preflight as preflight_cmd
from companion.commands import run as run_cmd
from companion.config.load import load_config
from companion.errors import ConfigError
from companion.link.swarm import certs
from companion.link.swarm.certs import BACKDATE_DAYS, identity_problem, write_swarm_keys
from companion.link.swarm.session import check_sessions, router_json5, secure_session

NOW = dt.datetime.now(dt.timezone.utc)


def never(*args: object, **kwargs: object) -> None:
    raise AssertionError("a wrong identity must be refused before anything connects")


@pytest.fixture(autouse=True)
def nothing_connects(monkeypatch):
    monkeypatch.setattr(run_cmd, "main_run", never)
    monkeypatch.setattr(preflight_cmd, "main_preflight", never)


def secure_swarm(tmp_path: Path, extra: str = "", routers: tuple[str, ...] = ()) -> Path:
    write_swarm_keys(tmp_path / "keys", "t", [1, 2, 3], ["operator"], routers)
    path = tmp_path / "swarm.toml"
    path.write_text('[swarm]\nname = "t"\ndrones = [1, 2, 3]\n[security]\nprofile = "mtls"\n'
                    f'keys_dir = "keys"\n{extra}', encoding="utf-8")
    return path


def one_line(capsys, argv: list[str], key: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"config error: {key}: "), err
    return err[0]


@pytest.mark.parametrize("verb", ["run", "preflight"])
def test_a_drone_given_another_drones_certificate_is_refused(tmp_path, capsys, verb):
    cfg = secure_swarm(tmp_path)
    keys = tmp_path / "keys"
    for ext in ("pem", "key"):
        shutil.copy(keys / f"drone-2.{ext}", keys / f"drone-3.{ext}")
    line = one_line(capsys, [verb, "--config", str(cfg), "--id", "3"], "security.keys_dir")
    assert "drone-3.pem is the certificate of drone-2, not of drone-3" in line


def test_a_certificate_of_another_ca_and_a_key_of_another_pair_are_refused(tmp_path, capsys):
    cfg = secure_swarm(tmp_path)
    keys = tmp_path / "keys"
    write_swarm_keys(tmp_path / "other", "t", [1, 2, 3], ["operator"])
    shutil.copy(tmp_path / "other" / "drone-1.pem", keys / "drone-1.pem")
    line = one_line(capsys, ["run", "--config", str(cfg), "--id", "1"], "security.keys_dir")
    assert "drone-1.pem is not signed by ca.pem" in line
    shutil.copy(tmp_path / "other" / "ca.pem", keys / "ca.pem")
    line = one_line(capsys, ["run", "--config", str(cfg), "--id", "1"], "security.keys_dir")
    assert "drone-1.key is not the key of drone-1.pem" in line


def test_a_clock_behind_the_certificate_is_named(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(certs, "BACKDATE_DAYS", -1)  # keys valid from tomorrow: a clock behind
    cfg = secure_swarm(tmp_path)
    line = one_line(capsys, ["run", "--config", str(cfg), "--id", "2"], "security.keys_dir")
    assert "is not valid yet by this computer's clock: the clock says" in line
    assert "set the clock" in line


def test_keys_are_dated_back_for_a_board_without_a_real_time_clock(tmp_path):
    write_swarm_keys(tmp_path, "t", [1], [])
    assert BACKDATE_DAYS >= 365
    behind = NOW - dt.timedelta(days=BACKDATE_DAYS - 1)
    assert identity_problem(tmp_path, "drone-1", behind, "drone") is None
    too_far = identity_problem(tmp_path, "drone-1", NOW - dt.timedelta(days=BACKDATE_DAYS + 1))
    assert too_far is not None and "not valid yet" in too_far
    late = identity_problem(tmp_path, "drone-1", NOW + dt.timedelta(days=certs.VALID_DAYS + 1))
    assert late is not None and "expired" in late


def test_the_router_must_have_a_router_certificate(tmp_path, capsys):
    cfg = secure_swarm(tmp_path, 'router = "operator"\n')
    line = one_line(capsys, ["run", "--config", str(cfg), "--id", "1"], "security.router")
    assert "'operator' is an operator's certificate" in line
    # an operator's certificate under a router's name is not a router's either
    cfg = secure_swarm(tmp_path, 'router = "ground"\n'
                       '[zenoh]\nrouter_config_file = "router.json5"\n')
    (tmp_path / "router.json5").write_text(
        '{mode: "router", listen: {endpoints: ["tls/127.0.0.1:0"]}}', encoding="utf-8")
    write_swarm_keys(tmp_path / "ops", "t", [], ["ground"])
    for ext in ("pem", "key"):
        shutil.copy(tmp_path / "ops" / f"ground.{ext}", tmp_path / "keys" / f"ground.{ext}")
    with pytest.raises(ConfigError, match=r"ground\.pem is an operator certificate, not a"):
        router_json5(load_config(cfg))
    write_swarm_keys(tmp_path / "keys", "t", [1], ["operator"], ["ground"])
    assert '"router"' in router_json5(load_config(cfg))


def test_a_readable_private_key_is_used_with_a_warning(tmp_path, caplog):
    cfg = load_config(secure_swarm(tmp_path), 1)
    (tmp_path / "keys" / "drone-1.key").chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="companion"):
        assert secure_session(cfg, 1, verify_names=True) is not None
        assert secure_session(cfg, 1, verify_names=True) is not None
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1, warned
    assert "drone-1.key (mode 0644) is readable by others than its owner: chmod 600" in warned[0]
    assert secure_session(load_config(secure_swarm(tmp_path / "b"), 2), 2, True) is not None


@pytest.mark.parametrize(("text", "why"), [
    ('{mode: "peer",,}', "line 1, column 15: expected identifier or string"),
    ('{mode: "peeer"}', "unknown variant `peeer`"),
])
def test_an_invalid_zenoh_file_is_one_line_at_load_under_any_profile(tmp_path, capsys, text, why):
    (tmp_path / "z.json5").write_text(text, encoding="utf-8")
    path = tmp_path / "swarm.toml"
    path.write_text('[zenoh]\nconfig_file = "z.json5"\n', encoding="utf-8")
    for verb in ("run", "preflight"):
        line = one_line(capsys, [verb, "--config", str(path), "--id", "1"], "zenoh.config_file")
        assert f"not a valid Zenoh config: {why}" in line
    path.write_text('[zenoh]\nrouter_config_file = "z.json5"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"zenoh\.router_config_file: not a valid Zenoh"):
        check_sessions(load_config(path), 1, listen_free=False)  # (no port probe in a unit test)


def test_an_unmarked_certificate_serves_a_drone_or_an_operator_but_not_a_router(tmp_path):
    """Keys made before certificates carried their role: their names still say a drone's or
    an operator's; a router's must carry the mark (an operator's could forward anything)."""
    ca_key, ca = certs.make_ca("t")
    for cn in ("drone-1", "operator", "ground"):
        key, cert = certs.make_leaf(cn, "t", ca_key, ca, role="")
        certs._write(tmp_path / f"{cn}.pem", certs._pem_cert(cert), 0o644)
        certs._write(tmp_path / f"{cn}.key", certs._pem_key(key), 0o600)
    certs._write(tmp_path / "ca.pem", certs._pem_cert(ca), 0o644)
    assert identity_problem(tmp_path, "drone-1", NOW, "drone") is None
    assert identity_problem(tmp_path, "operator", NOW, "operator") is None
    assert identity_problem(tmp_path, "ground", NOW, "router") == (
        "ground.pem is an unmarked certificate, not a router's (make one with 'companion keys "
        "--routers ground')")
