"""The preflight checklist as a pure function of facts (every line's pass / warn / fail), and
the shell that runs it before arming (the geofence upload, PX4's reason in a refusal)."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import pytest

from companion.checklist import lines as pf
from companion.checklist.facts import (
    FENCE_UPLOAD_ATTEMPTS,
    PX4_FENCE_MARGIN_M,
    log_dir_facts,
    plan_fence,
    upload_fence,
)
from companion.checklist.lines import Verdict
from companion.checklist.verdicts import evaluate, exit_code, summary
from companion.config.load import parse_config
from companion.config.schema import SwarmConfig
from companion.link.autopilot.protocol import (
    NO_GLOBAL_ORIGIN,
    AutopilotRefused,
    AutopilotStatus,
    Geofence,
    GlobalOrigin,
    LinkInfo,
    PositionSample,
)
from companion.testing.fake_autopilot import PX4_DEFAULTS, FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm

PASS, WARN, FAIL = Verdict.PASS, Verdict.WARN, Verdict.FAIL
ORIGIN = GlobalOrigin(47.397742, 8.545594, 488.0)
LINES = ["config.gains", "config.fence", "config.altitude", "config.separation", "config.join",
         "mavlink.link", "px4.health", "px4.battery", "px4.gps", "px4.positioning", "px4.ekf",
         "px4.COM_OF_LOSS_T", "px4.COM_OBL_RC_ACT", "px4.MPC_XY_VEL_MAX", "px4.MPC_Z_VEL_MAX_UP",
         "px4.MPC_Z_VEL_MAX_DN", "px4.MPC_ACC_HOR_MAX", "px4.GF_ACTION", "px4.geofence",
         "swarm.zenoh", "swarm.clock", "log.dir"]


def cfg_of(**tables: dict) -> SwarmConfig:
    return parse_config({"swarm": {"drones": [1, 2, 3]}, **tables})


def good(**changes: object) -> pf.PreflightFacts:
    """Facts of a drone that may fly: every line passes."""
    facts = pf.PreflightFacts(
        now_s=10.0,
        sample=PositionSample((-5.0, 0.0, 0.0), (0.0, 0.0, 0.0), 9.95),
        status=AutopilotStatus(True, armable=True, local_position_ok=True,
                               global_origin_ok=True, battery_pct=90.0, gps_fix=6,
                               eph_m=0.018, epv_m=0.022),
        link=LinkInfo("udpin://127.0.0.1:14540", 1, "127.0.0.1:50000"),
        params={**PX4_DEFAULTS, "MPC_Z_VEL_MAX_DN": 3.0},
        swarm=pf.SwarmFacts(None, frozenset({1, 2, 3}), {2: 0.01, 3: -0.02}),
        log=pf.LogDirFacts("runs/flight", None, 50_000_000_000),
        fence=pf.FenceFacts(Geofence(ORIGIN, 51.0, 31.0)),
    )
    return dataclasses.replace(facts, **changes)  # type: ignore[arg-type]


def line(lines: list[pf.Line], name: str) -> pf.Line:
    (found,) = [ln for ln in lines if ln.name == name]
    return found


def status(**changes: object) -> AutopilotStatus:
    return dataclasses.replace(good().status, **changes)  # type: ignore[arg-type]


def params(**changes: float) -> dict[str, float]:
    return {**good().params, **changes}


def test_a_good_drone_passes_every_line_in_order():
    lines = evaluate(cfg_of(), 1, good())
    assert [ln.name for ln in lines] == LINES
    assert all(ln.verdict is PASS for ln in lines), [str(ln) for ln in lines if ln.verdict
                                                      is not PASS]
    assert exit_code(lines) == 0 and summary(lines) == f"{len(LINES)} pass, 0 warn, 0 fail"
    assert str(line(lines, "px4.battery")) == "pass px4.battery: 90 %"


def test_the_command_only_reads_the_fence_line_is_absent():
    lines = evaluate(cfg_of(), 1, good(fence=None))
    assert "px4.geofence" not in [ln.name for ln in lines]


FACT_CASES = [  # (what changed, line, verdict, words in the line)
    (dict(status=status(connected=False)), "mavlink.link", FAIL, "not connected"),
    (dict(link=LinkInfo("udpin://x", 1, "a:1", 7)), "mavlink.link", WARN, "7 datagrams"),
    (dict(status=status(armable=False), health_reasons=("Preflight Fail: Accel uncalibrated",)),
     "px4.health", FAIL, "Preflight Fail: Accel uncalibrated"),
    (dict(status=status(battery_pct=49.0)), "px4.battery", WARN, "49 %, below 50 %"),
    (dict(status=status(battery_pct=24.0)), "px4.battery", FAIL, "24 %, below 25 %"),
    (dict(status=status(battery_pct=math.nan)), "px4.battery", WARN, "not reported"),
    (dict(status=status(gps_fix=0)), "px4.gps", PASS, "not needed with frame.mode = local"),
    (dict(status=status(eph_m=1.0, epv_m=1.2)), "px4.positioning", FAIL,
     "spacing 2.44 m needs eph, epv ≤ 0.240 m: RTK fixed; the autopilot reports eph 1.000 m"),
    (dict(status=status(eph_m=0.018, epv_m=0.3)), "px4.positioning", FAIL, "epv 0.300 m"),
    (dict(status=status(eph_m=math.nan, epv_m=math.nan)), "px4.positioning", WARN,
     "reports no accuracy"),
    (dict(status=status(local_position_ok=False)), "px4.ekf", FAIL, "no valid local position"),
    (dict(sample=None), "px4.ekf", FAIL, "no position received"),
    (dict(sample=PositionSample((0, 0, 0), (0, 0, 0), 5.0)), "px4.ekf", FAIL, "stale"),
    (dict(sample=PositionSample((60, 0, 0), (0, 0, 0), 9.95)), "px4.ekf", FAIL, "outside"),
    (dict(sample=PositionSample((math.nan, 0, 0), (0, 0, 0), 9.95)), "px4.ekf", FAIL,
     "not finite"),
    (dict(params=params(COM_OF_LOSS_T=5.0)), "px4.COM_OF_LOSS_T", WARN, "15.0 m at"),
    (dict(params=params(COM_OBL_RC_ACT=4.0)), "px4.COM_OBL_RC_ACT", PASS, "4 (Land)"),
    (dict(params=params(COM_OBL_RC_ACT=0.0)), "px4.COM_OBL_RC_ACT", WARN, "0 (Position mode)"),
    (dict(params=params(COM_OBL_RC_ACT=3.0)), "px4.COM_OBL_RC_ACT", WARN, "3 (Return)"),
    (dict(params={}), "px4.COM_OBL_RC_ACT", WARN, "not read"),
    (dict(params=params(MPC_XY_VEL_MAX=2.0)), "px4.MPC_XY_VEL_MAX", WARN, "may clip"),
    (dict(params=params(MPC_XY_VEL_MAX=0.3)), "px4.MPC_XY_VEL_MAX", FAIL, "formation needs"),
    (dict(params=params(MPC_Z_VEL_MAX_UP=1.5)), "px4.MPC_Z_VEL_MAX_UP", WARN, "may clip"),
    (dict(params=params(MPC_Z_VEL_MAX_DN=0.3)), "px4.MPC_Z_VEL_MAX_DN", FAIL,
     "formation needs"),
    (dict(params=params(MPC_ACC_HOR_MAX=3.0)), "px4.MPC_ACC_HOR_MAX", WARN, "may clip"),
    (dict(params=params(MPC_ACC_HOR_MAX=0.05)), "px4.MPC_ACC_HOR_MAX", FAIL,
     "formation needs"),
    (dict(params=params(GF_ACTION=0.0)), "px4.GF_ACTION", WARN, "0 (none)"),
    (dict(params=params(GF_ACTION=1.0)), "px4.GF_ACTION", WARN, "warning only"),
    (dict(params=params(GF_ACTION=4.0)), "px4.GF_ACTION", WARN, "terminate"),
    (dict(params=params(GF_ACTION=5.0)), "px4.GF_ACTION", PASS, "5 (land)"),
    (dict(fence=pf.FenceFacts(None, "geofence upload refused")), "px4.geofence", FAIL,
     "refused"),
    (dict(fence=pf.FenceFacts(Geofence(None, 51.0, 31.0), "no GPS global origin")),
     "px4.geofence", WARN, "no circle"),
    (dict(swarm=pf.SwarmFacts("no route")), "swarm.zenoh", FAIL, "no route"),
    (dict(swarm=pf.SwarmFacts(None, frozenset({1, 2}))), "swarm.zenoh", WARN, "not live: 3"),
    (dict(swarm=pf.SwarmFacts(None, frozenset({1, 2, 3}), {2: 3.0, 3: 3.1})), "swarm.clock", WARN,
     "this clock is -3.0 s off"),
    (dict(swarm=pf.SwarmFacts(None, frozenset({1, 2, 3}), {2: 0.0, 3: 0.1, 4: 9.0})),
     "swarm.clock", WARN, "4 +8.9 s"),
    (dict(swarm=pf.SwarmFacts(None, frozenset({1}), {})), "swarm.clock", PASS, "nothing to"),
    (dict(log=pf.LogDirFacts("runs/x", "runs/x is not writable")), "log.dir", FAIL,
     "not writable"),
    (dict(log=pf.LogDirFacts("runs/x", None, 50_000_000)), "log.dir", FAIL, "below 100 MB"),
    (dict(log=pf.LogDirFacts("runs/x", None, 500_000_000)), "log.dir", WARN, "below 1 GB"),
    (dict(log=pf.LogDirFacts("")), "log.dir", PASS, "not on a disk"),
]


@pytest.mark.parametrize(("changes", "name", "verdict", "words"), FACT_CASES,
                         ids=[f"{c[1]}-{c[2].value}-{i}" for i, c in enumerate(FACT_CASES)])
def test_each_line_judges_its_fact(changes, name, verdict, words):
    lines = evaluate(cfg_of(), 1, good(**changes))
    got = line(lines, name)
    assert got.verdict is verdict and words in got.text, str(got)
    assert exit_code(lines) == (1 if verdict is FAIL else 0)


def test_geodetic_needs_a_gps_fix_and_an_origin():
    geo = cfg_of(frame={"mode": "geodetic", "origin": [47.397742, 8.545594, 488.0]})
    lines = evaluate(geo, 1, good(status=status(gps_fix=2, global_origin_ok=False)))
    assert line(lines, "px4.gps").verdict is FAIL
    ekf = line(lines, "px4.ekf")
    assert ekf.verdict is FAIL and NO_GLOBAL_ORIGIN in ekf.text
    assert line(evaluate(geo, 1, good()), "px4.ekf").text.endswith("GPS global origin valid")


def unchecked(cfg: SwarmConfig, table: str, **values: object) -> SwarmConfig:
    """``cfg`` with values the loader would refuse (preflight re-runs the load checks)."""
    section = getattr(cfg, table).model_copy(update=values)
    return cfg.model_copy(update={table: section})


@pytest.mark.parametrize(("cfg", "name", "words"), [
    (unchecked(cfg_of(), "control", k_v=3.0), "config.gains", "overdamped"),
    (unchecked(cfg_of(), "limits", geofence_radius_m=1.0), "config.fence", "beyond"),
    (unchecked(cfg_of(), "curve", centre_ned_m=(0.0, 0.0, -1.0)), "config.altitude",
     "lowest point"),
    (unchecked(cfg_of(), "limits", geofence_max_altitude_m=4.0), "config.altitude",
     "highest point"),
    (unchecked(cfg_of(swarm={"drones": [1, 2, 3, 4, 5]}), "safety", min_separation_m=2.0),
     "config.separation", "5 drones evenly spaced"),
])
def test_config_lines_fail_what_the_loader_refuses(cfg, name, words):
    got = line(evaluate(cfg, 1, good()), name)
    assert got.verdict is FAIL and words in got.text, str(got)


def test_the_fence_for_px4_is_the_companions_plus_a_margin_above_home():
    cfg = cfg_of()
    on_a_hill = PositionSample((-5.0, 0.0, -2.0), (0.0, 0.0, 0.0), 0.0)  # home 2 m up
    g = plan_fence(cfg, ORIGIN, on_a_hill)
    assert g.centre == ORIGIN and g.radius_m == 50.0 + PX4_FENCE_MARGIN_M
    assert g.max_above_home_m == pytest.approx(30.0 + PX4_FENCE_MARGIN_M - 2.0)
    assert plan_fence(cfg, None, None).max_above_home_m == 31.0


def test_the_fence_centre_is_the_swarm_origin_in_either_frame_mode():
    geo = cfg_of(frame={"mode": "geodetic", "origin": [47.4, 8.5, 400.0]})
    ap = FakeAutopilot(origin=ORIGIN)  # the vehicle's own EKF origin: not the swarm's
    asyncio.run(ap.connect(1.0))
    got = asyncio.run(upload_fence(geo, ap))
    assert got.error is None and got.uploaded is not None
    assert got.uploaded.centre == GlobalOrigin(47.4, 8.5, 400.0)
    local = asyncio.run(upload_fence(cfg_of(), ap))  # local: the vehicle's origin is the swarm's
    assert local.uploaded is not None and local.uploaded.centre == ORIGIN
    ap.origin = None  # motion capture, no GPS: only the ceiling
    none = asyncio.run(upload_fence(cfg_of(), ap))
    assert none.uploaded is not None and none.uploaded.centre is None
    assert "only the ceiling" in str(none.error) and len(ap.fences) == 3


def test_a_fence_upload_that_times_out_is_tried_again_before_preflight_fails_it():
    class Flaky(FakeAutopilot):
        failures = 2

        async def upload_geofence(self, fence) -> None:
            if self.failures:
                self.failures -= 1
                raise AutopilotRefused("geofence upload refused by the autopilot: TIMEOUT")
            await super().upload_geofence(fence)

    ap = Flaky(origin=ORIGIN)
    asyncio.run(ap.connect(1.0))
    got = asyncio.run(upload_fence(cfg_of(), ap))
    assert got.error is None and len(ap.fences) == 1  # the third attempt
    ap.failures = FENCE_UPLOAD_ATTEMPTS
    failed = asyncio.run(upload_fence(cfg_of(), ap))
    assert failed.uploaded is None and f"({FENCE_UPLOAD_ATTEMPTS} attempts)" in str(failed.error)


def test_log_dir_facts_of_a_folder_still_to_be_made(tmp_path):
    facts = log_dir_facts(tmp_path / "runs" / "flight")
    assert facts.error is None and facts.free_bytes is not None and facts.free_bytes > 0
    (tmp_path / "file").write_text("x")
    assert "not a folder" in str(log_dir_facts(tmp_path / "file" / "logs").error)
    assert log_dir_facts(None) == pf.LogDirFacts("")


# --- the shell: companion run's preflight ----------------------------------------------------
def fly_preflight(ap: FakeAutopilot, cfg: SwarmConfig | None = None) -> tuple[list[str], int]:
    s = FakeSwarm(cfg or parse_config({"curve": {"type": "circle", "radius_m": 2.0}}), 1,
                  autostart=False, autopilot=lambda i, home: ap)

    async def scenario(s: FakeSwarm) -> None:
        await s.until(lambda: any(x.startswith("ready") for x in s.drones[1].lines)
                      or s.all_exited(), 40.0)
        if not s.all_exited():
            s.command("stop")
        assert await s.until(s.all_exited, 10.0)

    s.play(scenario)
    code = s.exit_codes()[0]
    assert code is not None
    return s.drones[1].lines, code


def test_the_shell_uploads_the_fence_before_it_is_ready():
    ap = FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), origin=ORIGIN)
    lines, code = fly_preflight(ap)
    assert code == 0 and not ap.armed
    (fence,) = ap.fences
    assert fence == Geofence(ORIGIN, 51.0, 31.0) and ap.param_values["GF_MAX_VER_DIST"] == 31.0
    said = [x for x in lines if x.startswith("preflight:")]
    assert ("preflight: pass px4.geofence: uploaded: circle 51 m around 47.3977420, "
                       "8.5455940, ceiling 31.0 m above home (GF_MAX_VER_DIST)") in said
    assert said[-1].endswith("0 fail") and lines.index(said[-1]) < lines.index(
        "ready: waiting for 'start'")


def test_a_failing_line_refuses_to_arm_with_px4s_reason():
    ap = FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), armable=False,
                       reasons=["Preflight Fail: Accel uncalibrated"])
    lines, code = fly_preflight(ap)
    assert code == 1 and ap.calls == [] and not ap.armed
    assert ("preflight: fail px4.health: autopilot reports not armable (health checks): "
            "Preflight Fail: Accel uncalibrated") in lines


@pytest.mark.parametrize(("ap", "words"), [
    (FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), battery_pct=20.0), "px4.battery: 20 %"),
    (FakeAutopilot(home_ned_m=(-5.0, 0.0, 0.0), refuse={"geofence"}), "px4.geofence: not "),
])
def test_low_battery_or_a_refused_fence_refuses_to_arm(ap, words):
    lines, code = fly_preflight(ap)
    assert code == 1 and not ap.armed
    assert any(words in x and "fail" in x for x in lines), lines


def test_the_join_line_says_whether_the_take_off_is_deconflicted():
    none = line(evaluate(parse_config({}), 1, good()), "config.join")
    assert none.verdict is PASS and "formation law" in none.text, str(none)
    ten = line(evaluate(cfg_of(swarm={"drones": list(range(1, 11))},
                               curve={"radius_m": 2.0}), 1, good()), "config.join")
    assert ten.verdict is PASS and "deconflicted: 10 join layers" in ten.text, str(ten)
    twenty = cfg_of(swarm={"drones": list(range(1, 21))}, curve={"type": "circle", "radius_m": 8.0})
    got = line(evaluate(twenty, 1, good()), "config.join")
    assert got.verdict is WARN and "not deconflicted: 20 join layers" in got.text, str(got)
    assert "limits.geofence_max_altitude_m" in got.text
    higher = cfg_of(swarm={"drones": list(range(1, 21))}, curve={"type": "circle", "radius_m": 8.0},
                    limits={"geofence_max_altitude_m": 40.0})
    assert line(evaluate(higher, 1, good()), "config.join").verdict is PASS


@pytest.mark.parametrize(("bound", "act", "verdict"), [
    ("land", 5.0, FAIL), ("hold", 4.0, FAIL), ("land", 4.0, PASS), ("hold", 5.0, PASS),
    (None, 5.0, PASS), (None, 4.0, PASS)])
def test_a_vehicle_that_contradicts_safety_orphan_action_fails_preflight_naming_it(
        bound, act, verdict):
    cfg = cfg_of(safety={} if bound is None else {"orphan_action": bound})
    got = line(evaluate(cfg, 1, good(params=params(COM_OBL_RC_ACT=act))), "px4.COM_OBL_RC_ACT")
    assert got.verdict is verdict, got
    if verdict is FAIL:
        assert f'contradicts safety.orphan_action = "{bound}"' in str(got)
