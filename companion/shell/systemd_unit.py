"""``companion service install``: the systemd unit that runs one drone's companion at boot.

The unit is rendered from the package's template (``companion/defaults/companion@.service``)
for one drone id, as ``companion@<id>.service``: ``Type=notify`` with a watchdog (the companion
speaks the protocol itself, :mod:`companion.shell.sdnotify`), ``Restart=on-failure`` within a start
limit, logs to the journal, and ``ExecStart`` = this installation's ``companion run --config
FILE --id N`` — never ``--autostart``: the drone waits on the ground, disarmed, for the
operator's ``start``. The start and stop timeouts come from the config (connect and preflight
time; the landing a SIGTERM starts), so systemd never kills a companion that is landing.
"""

from __future__ import annotations

import contextlib
import errno
import getpass
import math
import os
import pwd
import re
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from companion import __version__
from companion.config.schema import SwarmConfig
from companion.errors import ConfigError
from companion.shell.app import CONNECT_SLACK_S, RUN_CHECKLIST_WAIT_S

TEMPLATE = "companion@.service"
DEFAULT_UNIT_DIR = Path("/etc/systemd/system")
WATCHDOG_S = 10
RESTART_S = 5
START_LIMIT_INTERVAL_S = 600
START_LIMIT_BURST = 5
#: Beyond connect + preflight (start) and the shutdown landing (stop): closing the links.
TIMEOUT_SLACK_S = 20
#: What a unit-file value must not hold (a newline would start a new directive).
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_USER = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,31}$")
_PLAIN_ARG = re.compile(r"^[A-Za-z0-9_@%+=:,./$-]+$")


@dataclass(frozen=True)
class UnitSpec:
    """What one drone's unit says: who runs what, where."""

    drone_id: int
    config: Path
    user: str
    workdir: Path
    command: tuple[str, ...]  # the companion executable (or python -m companion)
    timeout_start_s: int
    timeout_stop_s: int

    @property
    def unit(self) -> str:
        return unit_name(self.drone_id)

    def argv(self) -> list[str]:
        """The service's command line: ``companion run --config FILE --id N``."""
        return [*self.command, "run", "--config", str(self.config), "--id", str(self.drone_id)]


def unit_name(drone_id: int) -> str:
    return f"companion@{drone_id}.service"


def companion_command() -> tuple[str, ...]:
    """This installation's ``companion`` (beside the running Python, i.e. in its venv), else
    ``python -m companion``; absolute, symlinks kept (a venv's python is one)."""
    bindir = Path(sys.executable).absolute().parent
    script = bindir / "companion"
    if script.is_file() and os.access(script, os.X_OK):
        return (str(script),)
    return (str(Path(sys.executable).absolute()), "-m", "companion")


def default_user() -> str:
    """The user who ran ``sudo companion service install``, else the current one."""
    return os.environ.get("SUDO_USER") or getpass.getuser()


def make_spec(cfg: SwarmConfig, drone_id: int, config: Path, user: str | None,
              workdir: Path | None) -> UnitSpec:
    """Check the inputs (``ConfigError`` naming the flag) and derive the timeouts from ``cfg``."""
    user = user or default_user()
    if not _USER.fullmatch(user):
        raise ConfigError("--user", f"not a user name: {user!r}")
    try:
        pwd.getpwnam(user)
    except KeyError:
        raise ConfigError("--user", f"no user {user!r} on this computer (make it: sudo adduser "
                          f"{user}; or name who runs the companion with --user)") from None
    folder = (workdir or Path.cwd()).absolute()
    if not folder.is_dir():
        raise ConfigError("--workdir", f"{folder} is not a folder")
    for flag, path in (("--config", config), ("--workdir", folder)):
        if _CONTROL.search(str(path)):
            raise ConfigError(flag, f"control characters in the path {str(path)!r}")
    start_s = cfg.mavlink.connect_timeout_s + CONNECT_SLACK_S + RUN_CHECKLIST_WAIT_S
    return UnitSpec(drone_id=drone_id, config=config.absolute(), user=user, workdir=folder,
                    command=companion_command(),
                    timeout_start_s=math.ceil(start_s) + TIMEOUT_SLACK_S,
                    timeout_stop_s=math.ceil(cfg.flight.shutdown_timeout_s) + TIMEOUT_SLACK_S)


def systemd_quote(arg: str) -> str:
    """One ``ExecStart=`` word: ``%`` and ``$`` doubled (no specifier, no variable), and
    double-quoted with ``\\`` escapes unless it is plain."""
    text = arg.replace("%", "%%").replace("$", "$$")
    if _PLAIN_ARG.fullmatch(text):
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def render_unit(spec: UnitSpec) -> str:
    """The unit file's text for ``spec``, from the package's template."""
    template = resources.files("companion.defaults").joinpath(TEMPLATE).read_text("utf-8")
    return template.format(
        unit=spec.unit, drone_id=spec.drone_id, version=__version__, user=spec.user,
        workdir=str(spec.workdir).replace("%", "%%"),
        exec_start=" ".join(systemd_quote(a) for a in spec.argv()),
        watchdog_s=WATCHDOG_S, restart_s=RESTART_S, syslog_id=f"companion-{spec.drone_id}",
        start_limit_interval_s=START_LIMIT_INTERVAL_S, start_limit_burst=START_LIMIT_BURST,
        timeout_start_s=spec.timeout_start_s, timeout_stop_s=spec.timeout_stop_s)


def write_unit(text: str, unit_dir: Path, drone_id: int) -> Path:
    """Write ``unit_dir/companion@<id>.service`` (0644) in one step (a temporary file renamed
    over it), so systemd never reads half a unit."""
    path = unit_dir / unit_name(drone_id)
    if not unit_dir.is_dir():
        raise ConfigError("--unit-dir", f"{unit_dir} is not a folder (is systemd installed "
                          "here? name its unit folder with --unit-dir, or --print the unit)")
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(dir=unit_dir, prefix=f".{path.name}.")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        hint = (" (run it with sudo, or --print the unit)"
                if exc.errno in (errno.EACCES, errno.EPERM) else "")
        raise ConfigError("--unit-dir", f"cannot write {path}: {exc.strerror or exc}{hint}"
                          ) from None
    return path
