"""The field day rehearsed exactly as docs/field-day.md "Rehearse the field day in SITL" writes it.

The test reads the ``$ `` commands of that section's ``console`` block and runs them one after
the other, so the manual and the test cannot drift apart. What the block's conventions mean
here (the README says the same beside the block):

- ``CMD &`` runs in the background, as job ``%1``, ``%2``, … in the order started: a
  subprocess whose PID the test keeps, with its output in ``job-<n>.out``; a ``sitl`` job is
  waited for until it prints ``sitl: ready``. ``wait %2 %3`` waits for those jobs and
  requires each to exit 0; ``kill %1`` sends SIGTERM (SIGKILL after 10 s) and requires exit
  0. At the end every job still running gets SIGTERM, then SIGKILL after a deadline.
- ``companion status`` without ``--once`` is the operator watching the live table: its comment
  ``# watch until every drone is STATE[, spacing error below P %]`` is the condition, read
  from the swarm's roster as the table reads it (:func:`companion.ground.status_table.swarm_rows`);
  once it
  holds, the command is run with ``--once`` and its table must show every drone in STATE.
- Everything else runs in the foreground and must exit 0; ``companion preflight`` must print
  no ``fail`` line; ``companion analyze`` gets ``--json`` so its summary can be compared.

What the test substitutes, and nothing else: the commands run in a scratch folder holding a
copy of the block's config with this test's own swarm name, Zenoh ``port_base`` and MAVLink
``base_port`` (ports in 23000-23999), ``.venv/bin/`` is this interpreter's own ``bin/``, and
``sitl`` gets ``--base-port`` (the copy's ``mavlink.base_port``) and ``--gcs-port 0``.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import tomli_w

from companion.config.load import load_config
from companion.ground.status_table import swarm_rows
from companion.link.swarm.session import zenoh_json5
from swarm_sitl import process
from swarm_sitl.process import stop_process
from tests.swarm_fixtures import assert_ulog_and_csv_agree

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SECTION = "### Rehearse the field day in SITL"
PORTS = (23000, 24000)  # this test's port range (the helpers' rules)
FOREGROUND_TIMEOUT_S = 60.0
WATCH_TIMEOUT_S = 90.0
JOB_WAIT_S = 90.0
STOP_GRACE_S = 10.0
WATCH_RE = re.compile(r"watch until every drone is (\w+)(?:, spacing error below ([\d.]+) %)?")


@dataclass
class Step:
    line: str          # as written in the README, after "$ "
    argv: list[str]    # without the trailing "&"
    background: bool
    comment: str


def rehearsal_steps(readme: Path = ROOT / "docs" / "field-day.md") -> list[Step]:
    """The ``$ `` lines of the first ``console`` block under :data:`SECTION`."""
    text = readme.read_text(encoding="utf-8")
    start = text.index(SECTION)
    block = re.search(r"```console\n(.*?)```", text[start:], re.S)
    assert block is not None, f"no console block under {SECTION!r}"
    steps = []
    for raw in block.group(1).splitlines():
        if not raw.startswith("$ "):
            continue  # an output line
        line = raw[2:]
        argv = shlex.split(line, comments=True)
        comment = line.split(" #", 1)[1].strip() if " #" in line else ""
        background = argv[-1] == "&"
        steps.append(Step(line, argv[:-1] if background else argv, background, comment))
    return steps


def test_the_rehearsal_block_parses_into_the_field_day_order() -> None:
    """The README block holds the whole order of operations (quick, no processes)."""
    steps = rehearsal_steps()
    tools = [" ".join(s.argv[:3]) for s in steps]
    order = ["companion keys", "sitl", "companion preflight", "companion run",
             "companion status", "companion swarm start", "companion status",
             "companion swarm land", "wait", "kill", "companion analyze"]
    pos = -1
    for want in order:
        pos = next(i for i in range(pos + 1, len(tools))
                   if tools[i].replace(".venv/bin/", "").startswith(want))
    sitl = next(s for s in steps if s.argv[0].endswith("sitl"))
    assert sitl.background and "--ulog-dir" in sitl.argv
    runs = [s for s in steps if s.argv[1:2] == ["run"]]
    assert len(runs) == 3 and all(s.background for s in runs)
    assert {s.argv[s.argv.index("--id") + 1] for s in runs} == {"1", "2", "3"}
    preflights = [s for s in steps if s.argv[1:2] == ["preflight"]]
    assert len(preflights) == 3 and not any(s.background for s in preflights)
    assert all(WATCH_RE.search(s.comment) for s in steps
               if s.argv[1:2] == ["status"] and "--once" not in s.argv)


@dataclass
class Rehearsal:
    """Runs the steps in ``cwd`` (see the module's docstring for the substitutions)."""

    cwd: Path
    config_rel: str
    mavlink_base: int
    jobs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    outputs: dict[str, str] = field(default_factory=dict)  # foreground line → its stdout
    started_runs: list[Step] = field(default_factory=list)  # the `companion run` jobs
    watcher: object | None = None

    def argv(self, step: Step) -> list[str]:
        argv = list(step.argv)
        if argv[0].startswith(".venv/bin/"):
            argv[0] = str(Path(sys.executable).parent / argv[0].removeprefix(".venv/bin/"))
        if Path(argv[0]).name == "sitl":
            argv += ["--base-port", str(self.mavlink_base), "--gcs-port", "0"]
        if argv[1:2] == ["analyze"]:
            argv.append("--json")
        return argv

    # --- background jobs -------------------------------------------------------------------
    def start_job(self, step: Step) -> None:
        n = len(self.jobs) + 1
        out = (self.cwd / f"job-{n}.out").open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.jobs.append(subprocess.Popen(self.argv(step), cwd=self.cwd, stdout=out,
                                          stderr=subprocess.STDOUT, env=env))
        out.close()
        if Path(step.argv[0]).name == "sitl":
            end = time.monotonic() + 15.0
            while "sitl: ready" not in self.job_output(n):
                assert self.jobs[-1].poll() is None, self.job_output(n)
                assert time.monotonic() < end, "sitl not ready:\n" + self.job_output(n)
                time.sleep(0.1)

    def job_output(self, n: int) -> str:
        return (self.cwd / f"job-{n}.out").read_text(errors="replace")

    def job(self, spec: str) -> tuple[int, subprocess.Popen[bytes]]:
        n = int(spec.removeprefix("%"))
        return n, self.jobs[n - 1]

    def wait_jobs(self, specs: list[str]) -> None:
        end = time.monotonic() + JOB_WAIT_S
        for spec in specs:
            n, p = self.job(spec)
            try:
                code = p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                code = None
            assert code == 0, f"job {spec} exit {code}:\n{self.job_output(n)[-3000:]}"

    def kill_jobs(self, specs: list[str]) -> None:
        for spec in specs:
            n, p = self.job(spec)
            assert stop(p) == 0, f"job {spec}:\n{self.job_output(n)[-3000:]}"

    def stop_all(self) -> None:
        if self.watcher is not None:
            self.watcher.close()  # type: ignore[attr-defined]
        for p in self.jobs:
            stop(p)

    # --- the operator watching companion status ---------------------------------------------
    def watch(self, step: Step) -> None:
        from companion.link.swarm.zenoh_link import RosterWatcher

        m = WATCH_RE.search(step.comment)
        assert m is not None, f"a live status line needs '# watch until …': {step.line}"
        state, spacing = m.group(1), float(m.group(2)) if m.group(2) else None
        cfg = load_config(self.cwd / self.config_rel)
        if self.watcher is None:
            self.watcher = RosterWatcher(zenoh_json5(cfg, None), cfg.swarm.name)
        watcher: RosterWatcher = self.watcher  # type: ignore[assignment]
        ids = {int(s.argv[s.argv.index("--id") + 1]) for s in self.started_runs}

        def holds() -> bool:
            rows = {r.agent_id: r for r in swarm_rows(
                watcher.roster_received(), watcher.live_ids(), time.monotonic())}
            if set(rows) != ids or any(rows[i].state != state for i in ids):
                return False
            return spacing is None or all(
                rows[i].spacing_error_pct is not None and rows[i].spacing_error_pct < spacing
                for i in ids)

        end = time.monotonic() + WATCH_TIMEOUT_S
        while not holds():
            failed = [i for i, p in enumerate(self.jobs, 1) if p.poll() not in (None, 0)]
            assert not failed, f"jobs {failed} failed:\n" + "\n".join(
                self.job_output(i)[-2000:] for i in failed)
            assert time.monotonic() < end, f"not every drone {step.comment!r} in time"
            time.sleep(0.25)
        table = self.run_foreground(Step(step.line, [*step.argv, "--once"], False, ""))
        for i in ids:
            assert re.search(rf"^\W*{i}\W+{state}\b", table, re.M), (i, state, table)

    # --- foreground commands -----------------------------------------------------------------
    def run_foreground(self, step: Step) -> str:
        proc = subprocess.run(self.argv(step), cwd=self.cwd, capture_output=True, text=True,
                              timeout=FOREGROUND_TIMEOUT_S)
        assert proc.returncode == 0, f"{step.line}: exit {proc.returncode}\n{proc.stdout}" \
                                     f"\n{proc.stderr}"
        self.outputs[step.line] = proc.stdout
        return proc.stdout

    def run(self, step: Step) -> None:
        head = step.argv[0]
        if head == "wait":
            self.wait_jobs(step.argv[1:])
        elif head == "kill":
            self.kill_jobs(step.argv[1:])
        elif step.background:
            if step.argv[1:2] == ["run"]:
                self.started_runs.append(step)
            self.start_job(step)
        elif step.argv[1:2] == ["status"] and "--once" not in step.argv:
            self.watch(step)
        else:
            out = self.run_foreground(step)
            if step.argv[1:2] == ["preflight"]:
                fails = [ln for ln in out.splitlines() if ln.startswith("fail")]
                assert not fails, f"{step.line}:\n{out}"


def stop(p: subprocess.Popen[bytes]) -> int | None:
    """SIGTERM ``p`` (by its PID), SIGKILL it after :data:`STOP_GRACE_S`; its exit status."""
    return stop_process(p, STOP_GRACE_S)


def own_config(steps: list[Step], cwd: Path) -> tuple[str, int]:
    """Copy the block's config into ``cwd`` with this test's swarm name and ports."""
    configs = {s.argv[s.argv.index("--config") + 1] for s in steps
               if "--config" in s.argv and s.argv[1:2] != ["analyze"]}
    assert len(configs) == 1, configs
    rel = configs.pop()
    data = tomllib.loads((ROOT / rel).read_text(encoding="utf-8"))
    mavlink_base = process.free_udp_base(3, lo=PORTS[0], hi=PORTS[1])
    data.setdefault("swarm", {})["name"] = f"fd{uuid.uuid4().hex[:10]}"
    data.setdefault("zenoh", {})["port_base"] = process.free_tcp_base(17, lo=PORTS[0], hi=PORTS[1])
    data.setdefault("mavlink", {})["base_port"] = mavlink_base
    (cwd / rel).parent.mkdir(parents=True, exist_ok=True)
    (cwd / rel).write_text(tomli_w.dumps(data), encoding="utf-8")
    return rel, mavlink_base


@pytest.mark.timeout(300)
def test_the_field_day_rehearsal_runs_as_written(tmp_path: Path) -> None:
    steps = rehearsal_steps()
    rel, base = own_config(steps, tmp_path)
    rehearsal = Rehearsal(tmp_path, rel, base)
    t0 = time.monotonic()
    try:
        for step in steps:
            rehearsal.run(step)
    finally:
        rehearsal.stop_all()
    wall_s = time.monotonic() - t0

    analyses = [json.loads(out) for line, out in rehearsal.outputs.items()
                if shlex.split(line, comments=True)[1:2] == ["analyze"]]
    assert len(analyses) == 2, rehearsal.outputs.keys()
    csv, px4 = analyses  # the companion's logs first, then PX4's ULogs, as the block runs them
    print(f"wall {wall_s:.1f} s\ncsv: {json.dumps(csv)}\nulog: {json.dumps(px4)}")
    for n in range(1, len(rehearsal.jobs) + 1):  # no autopilot action refused on the way
        failed = re.findall(r"^drone \d+: \S+ failed: .*$", rehearsal.job_output(n), re.M)
        assert not failed, failed
    assert csv["agents"] == 3
    assert csv["final_spacing_error_pct"] < 5.0
    assert_ulog_and_csv_agree(csv, px4)
