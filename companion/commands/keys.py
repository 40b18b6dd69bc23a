"""``companion keys``: the swarm's certificate authority and a certificate per drone, operator
and router, for the ``mtls`` profile."""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
from pathlib import Path

from companion.commands.args import EXIT_OK
from companion.errors import ConfigError
from companion.link.swarm.certs import write_swarm_keys
from companion.link.swarm.wire import MAX_AGENT_ID

_NAME = re.compile(r"[A-Za-z0-9_-]{1,32}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for the keys (made 0700)")
    p.add_argument("--drones", type=int, required=True, help="drones 1..N get drone-<id> keys")
    p.add_argument("--operators", nargs="+", default=["operator"], metavar="NAME",
                   help="operator certificate names (default: operator)")
    p.add_argument("--routers", nargs="+", default=[], metavar="NAME",
                   help="Zenoh router certificate names (companion router; default: none)")
    p.add_argument("--swarm", default="swarm", help="organisation name in the certificates")


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.drones <= MAX_AGENT_ID:
        raise ConfigError("--drones", f"must be 1..{MAX_AGENT_ID}, got {args.drones}")
    for flag, name in [("--operators", n) for n in args.operators] + [
            ("--routers", n) for n in args.routers]:
        if not _NAME.fullmatch(name) or name.startswith("drone-"):
            raise ConfigError(flag, f"{name!r}: 1-32 letters, digits, '_' or '-', "
                              "not starting with 'drone-'")
    check_not_committable(args.out)
    written = write_swarm_keys(args.out, args.swarm, range(1, args.drones + 1), args.operators,
                               args.routers)
    print(f"wrote {len(written)} files to {args.out}/: ca.pem (every drone and operator), "
          f"ca.key (keep it on this computer only), drone-1..{args.drones}, "
          f"{', '.join(args.operators + args.routers)} (.pem + .key each)")
    return EXIT_OK


def check_not_committable(out: Path) -> None:
    """Refuse ``out`` inside a git work tree unless git ignores it: ``ca.key`` and every
    drone's key would otherwise be one ``git add`` away from a commit (and a push)."""
    git = shutil.which("git")
    probe = out.absolute()
    while not probe.is_dir() and probe != probe.parent:
        probe = probe.parent  # the nearest folder that exists: out may not yet
    if git is None:
        return  # no git here: no work tree to commit the keys to by mistake
    top = _git(git, probe, "rev-parse", "--show-toplevel")
    if top.returncode != 0:
        return  # not in a work tree
    if _git(git, probe, "check-ignore", "-q", str(out.absolute() / "ca.key")).returncode == 0:
        return
    root = Path(top.stdout.strip())
    try:
        rel = f"{out.absolute().relative_to(root)}/"
    except ValueError:
        rel = f"{out.name}/"
    raise ConfigError("--out", f"{out} is in the git work tree {root} and git does not ignore "
                      f"it: the keys would be one 'git add' from a commit; add '{rel}' to "
                      f"{root / '.gitignore'}, or write them outside it")


def _git(git: str, cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([git, "-C", str(cwd), *args], capture_output=True, text=True,
                          timeout=30, check=False)
