"""An attacker beside a real swarm: SITL + companions over UDP and Zenoh, on loopback.

Secure profile (mutual TLS + access control, keys from ``companion keys``): a stranger's
session (no certificate) and a session holding drone 2's real certificate forge ``start``,
``land``, states and roster entries; the drones must stay on the ground, then stay in
formation, the operator's replayed command must be refused and a flood must not delay a
``land``. Insecure profile: a flood of fake neighbours must not shove a drone beyond its speed
limit plus the guard's cap. Every safety claim is read from the SITL's ground-truth log.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from companion.commands.demo import secure_demo_config
from companion.config.load import load_config
from companion.flight.machine import State
from companion.link.swarm.key_exprs import SwarmKeys
from companion.link.swarm.session import zenoh_json5
from companion.link.swarm.wire import (
    AgentState,
    OperatorCommand,
    decode_state,
    encode_command,
    encode_state,
    operator_id,
)
from companion.link.swarm.zenoh_config import loopback_config
from companion.link.swarm.zenoh_link import next_counter, send_command
from tests.swarm_fixtures import swarm_run, truth_rows, write_config

pytestmark = pytest.mark.slow


def base_config(tmp_path: Path) -> Path:
    return write_config(tmp_path, '[flight]\nshutdown_timeout_s = 40.0\n'
                        '[security]\noperators = ["operator", "flooder"]\n', name="base.toml")


def wait_for(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def keep_forging(stop: threading.Event, session: zenoh.Session, keys: SwarmKeys,
                 make: Callable[[], list[tuple[str, bytes]]]) -> threading.Thread:
    def loop() -> None:
        while not stop.is_set():
            for key, payload in make():
                session.put(key, payload)
            time.sleep(0.02)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def forged(keys: SwarmKeys, command: str) -> list[tuple[str, bytes]]:
    cmd = OperatorCommand(command, None, next_counter(), time.time(), operator_id("operator"))
    near = AgentState(agent_id=3, seq=1, time_s=time.time(), phase_rad=0.0, phase_rate_rad_s=0.2,
                      flight_state=int(State.FORMATION), n_live=3, pos_error_m=0.0,
                      pos_ned_m=(0.0, 0.0, -5.0))
    return [(keys.cmd(None), encode_command(cmd)), (keys.cmd(1), encode_command(cmd)),
            (keys.state(3), encode_state(near)), (keys.roster(3), encode_state(near))]


def attacker_sessions(cfg_path: Path) -> list[zenoh.Session]:
    """A stranger (plain TCP, no certificate) and a session with drone 2's real certificate."""
    cfg = load_config(cfg_path)
    stranger = loopback_config(None, cfg.zenoh.port_base)
    insider = json.loads(zenoh_json5(cfg, None))  # the operator's tool config, with drone 2's
    tls = insider["transport"]["link"]["tls"]     # certificate instead
    keys_dir = Path(tls["root_ca_certificate"]).parent
    for end in ("listen", "connect"):
        tls[f"{end}_private_key"] = str(keys_dir / "drone-2.key")
        tls[f"{end}_certificate"] = str(keys_dir / "drone-2.pem")
    del insider["access_control"]  # an attacker obeys no rules of ours
    return [zenoh.open(zenoh.Config.from_json5(stranger)),
            zenoh.open(zenoh.Config.from_json5(json.dumps(insider)))]


@pytest.mark.timeout(300)  # it waits up to 60 s for READY and 120 s for formation
def test_secure_swarm_ignores_strangers_and_impostors(tmp_path):
    cfg_path = secure_demo_config(base_config(tmp_path), 3, tmp_path / "run")
    run = swarm_run(cfg_path, 3, tmp_path / "run", autostart=False)
    sessions: list[zenoh.Session] = []
    stop = threading.Event()
    keys = SwarmKeys(run.cfg.swarm.name)
    op_json5 = zenoh_json5(run.cfg, None)
    try:
        run.start()
        assert run.sitl is not None
        ready_mono = run.sitl.ready_monotonic
        assert run.wait_until(lambda: run.all_in(State.READY), 60.0), run.progress_line()
        sessions = attacker_sessions(cfg_path)
        assert list(sessions[0].info.peers_zid()) == []  # the stranger got no link at all
        assert wait_for(lambda: len(list(sessions[1].info.peers_zid())) == 3)  # drone 2's key
        # does connect: what stops it below is the access control, not the TLS
        for s in sessions:
            keep_forging(stop, s, keys, lambda: forged(keys, "start"))
        time.sleep(4.0)
        assert run.all_in(State.READY)  # a forged start: nobody moved
        legit_start_s = time.monotonic() - ready_mono
        assert run.command("start")
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()

        stop.set()
        time.sleep(0.1)
        stop.clear()
        for s in sessions:
            keep_forging(stop, s, keys, lambda: forged(keys, "land"))
        time.sleep(4.0)
        assert run.all_in(State.FORMATION)  # forged lands ignored
        roster = run.roster()
        assert roster[3].seq != 1  # drone 3's entry is drone 3's, not the forgery

        # the operator's own 'start', captured and sent again: refused and counted
        refused_before = roster[1].cmd_rejected
        old = OperatorCommand("start", None, 1, time.time(), operator_id("operator"))
        send_command(op_json5, run.cfg.swarm.name, old)
        assert run.wait_until(lambda: run.roster()[1].cmd_rejected > refused_before, 5.0)

        # a misbehaving second operator floods 'start' (taken, and ignored in formation) while
        # the operator sends 'land': everyone starts leaving within a second and a half
        flood_cfg = run.cfg.model_copy(update={"security": run.cfg.security.model_copy(
            update={"operator": "flooder"})})
        flooder = zenoh.open(zenoh.Config.from_json5(zenoh_json5(flood_cfg, None)))
        sessions.append(flooder)
        flood = threading.Thread(target=lambda: [flooder.put(keys.cmd(None), encode_command(
            OperatorCommand("start", None, next_counter(), time.time(), operator_id("flooder"))))
            for _ in range(2000)])
        flood.start()
        t_land = time.monotonic()
        assert run.command("land")
        assert run.wait_until(lambda: all(s in (State.LEAVING, State.LANDING, State.DONE)
                                          for s in run.states().values()), 10.0)
        land_delay_s = time.monotonic() - t_land
        flood.join()
        assert land_delay_s < 1.5, land_delay_s
        codes = run.wait_exit(90.0)
    finally:
        stop.set()
        for s in sessions:
            s.close()
        run.stop()
    assert codes == {1: 0, 2: 0, 3: 0}
    rows = truth_rows(run)
    assert not any(r["armed"] == "1" and float(r["t_s"]) < legit_start_s - 0.5 for r in rows)
    assert run.sitl_exit["min_separation_flying_m"] > 0.5, run.sitl_exit


@pytest.mark.timeout(240)
def test_insecure_guard_stays_bounded_under_a_flood_of_fake_neighbours(tmp_path):
    run = swarm_run(base_config(tmp_path), 2, tmp_path / "run")
    stop = threading.Event()
    keys = SwarmKeys(run.cfg.swarm.name)
    session = None
    try:
        run.start()
        assert run.sitl is not None
        ready_mono = run.sitl.ready_monotonic
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 120.0), run.progress_line()
        time.sleep(3.0)
        session = zenoh.open(zenoh.Config.from_json5(zenoh_json5(run.cfg, None)))
        tokens = [session.liveliness().declare_token(keys.alive(i)) for i in range(100, 120)]
        seen: dict[str, AgentState] = {}
        sub = session.declare_subscriber(keys.roster(1), lambda s: seen.update(
            me=decode_state(s.payload.to_bytes())))

        def fakes() -> list[tuple[str, bytes]]:
            me = seen.get("me")
            if me is None:
                return []
            n, e, d = me.pos_ned_m
            return [(keys.roster(i), encode_state(AgentState(
                agent_id=i, seq=1, time_s=time.time(), phase_rad=0.0, phase_rate_rad_s=0.2,
                flight_state=int(State.FORMATION), n_live=2, pos_error_m=0.0,
                pos_ned_m=(n + 0.05, e + 0.001 * i, d)))) for i in range(100, 120)]

        t0 = time.monotonic() - ready_mono
        keep_forging(stop, session, keys, fakes)
        time.sleep(5.0)
        stop.set()
        t1 = time.monotonic() - ready_mono
        assert run.states()[1] is not State.FAILSAFE
        del tokens, sub
        assert run.command("land")
        codes = run.wait_exit(90.0)
    finally:
        stop.set()
        if session is not None:
            session.close()
        run.stop()
    assert codes == {1: 0, 2: 0}
    lim = run.cfg.limits.speed_max_m_s + run.cfg.safety.avoid_speed_m_s
    speeds = [math.sqrt(sum(float(r[k]) ** 2 for k in ("vn_m_s", "ve_m_s", "vd_m_s")))
              for r in truth_rows(run) if r["sysid"] == "1" and t0 <= float(r["t_s"]) <= t1]
    assert speeds and max(speeds) <= lim + 0.5, max(speeds)
