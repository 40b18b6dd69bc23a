"""``companion keys``: a CA, one certificate per drone and operator, private keys private."""

from __future__ import annotations

import shutil
import stat
import subprocess

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from companion.cli import main
from companion.link.swarm.certs import common_name


def test_keys_for_a_swarm(tmp_path, capsys):
    out = tmp_path / "keys"
    assert main(["keys", "--out", str(out), "--drones", "3", "--operators", "alice", "bob"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["ca.pem", "ca.key", *(f"drone-{i}.{e}" for i in (1, 2, 3)
                                                  for e in ("pem", "key")),
                            "alice.pem", "alice.key", "bob.pem", "bob.key"])
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for p in out.iterdir():
        want = 0o600 if p.suffix == ".key" else 0o644
        assert stat.S_IMODE(p.stat().st_mode) == want, p.name
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    for cn in ("drone-1", "drone-3", "alice"):
        pem = (out / f"{cn}.pem").read_bytes()
        assert common_name(pem) == cn
        leaf = x509.load_pem_x509_certificate(pem)
        leaf.verify_directly_issued_by(ca)  # signed by the swarm's CA
        assert isinstance(leaf.public_key(), ec.EllipticCurvePublicKey)
    assert "ca.key" in capsys.readouterr().out


def test_bad_operator_names_and_counts_are_config_errors(tmp_path, capsys):
    assert main(["keys", "--out", str(tmp_path), "--drones", "0"]) == 2
    assert main(["keys", "--out", str(tmp_path), "--drones", "2", "--operators", "drone-1"]) == 2
    assert main(["keys", "--out", str(tmp_path), "--drones", "2", "--operators", "a b"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(e.startswith("config error: --") for e in err)


@pytest.mark.skipif(shutil.which("git") is None, reason="no git here")
def test_keys_are_not_written_into_a_git_work_tree_unless_it_ignores_them(tmp_path, capsys):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True, timeout=30)
    out = tmp_path / "configs" / "keys-field"
    assert main(["keys", "--out", str(out), "--drones", "2"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"config error: --out: {out} is in the git work tree {tmp_path} and git "
                   "does not ignore it: the keys would be one 'git add' from a commit; add "
                   f"'configs/keys-field/' to {tmp_path / '.gitignore'}, or write them "
                   "outside it"], err
    assert not out.exists()
    (tmp_path / ".gitignore").write_text("configs/keys-*/\n")
    assert main(["keys", "--out", str(out), "--drones", "2"]) == 0
    assert (out / "ca.key").is_file()
