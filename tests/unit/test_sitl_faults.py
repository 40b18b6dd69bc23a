"""Fault syntax, scheduling and combination; config parsing."""

from __future__ import annotations

import math
import random
import statistics

import pytest

from swarm_sitl import faults
from swarm_sitl import fleet_config as config
from swarm_sitl.faults import Fault, FaultSyntaxError


def test_parse_cli_fault() -> None:
    f = faults.parse("vehicle=2 at=20 link=cut for=3")
    assert f == Fault(vehicle=2, at_s=20.0, effect="link", value="cut", duration_s=3.0)
    assert not f.active(19.99) and f.active(20.0) and f.active(22.9) and not f.active(23.0)
    assert f.applies_to(2) and not f.applies_to(1)
    assert faults.parse("vehicle=all drop=0.5").vehicle == 0
    assert faults.parse("vehicle=1 jump=1,-2,0.5 at=3").value == (1.0, -2.0, 0.5)


@pytest.mark.parametrize("bad", [
    "at=3 link=cut", "vehicle=0 link=cut", "vehicle=1 link=melt", "vehicle=1 drop=2",
    "vehicle=1", "vehicle=1 link=cut drop=0.1", "vehicle=1 at=-1 link=cut", "vehicle=1 jump=1,2",
    "vehicle=1 latency=nan", "vehicle=1 colour=red link=cut", "vehicle=1 for=0 link=cut",
    "vehicle", "vehicle=1.5 link=cut", "vehicle=1 eph=0", "vehicle=1 eph=-2", "vehicle=1 eph=x",
])
def test_bad_faults_raise_syntax_error(bad: str) -> None:
    with pytest.raises(FaultSyntaxError):
        faults.parse(bad)


def test_combine_and_transitions() -> None:
    fs = [faults.parse("vehicle=1 at=1 for=2 drop=0.5"),
          faults.parse("vehicle=all at=2 for=2 drop=0.5"),
          faults.parse("vehicle=1 at=2 jump=1,0,0"), faults.parse("vehicle=1 at=2 jump=0,1,0"),
          faults.parse("vehicle=2 at=0 telemetry=stop for=1")]
    a = faults.combine(fs, 1, 2.5)
    assert a.drop == pytest.approx(0.75) and a.jump == (1.0, 1.0, 0.0)
    assert not a.telemetry_stopped
    assert faults.combine(fs, 2, 0.5).telemetry_stopped
    assert not faults.combine(fs, 2, 1.0).telemetry_stopped
    assert faults.combine(fs, 1, 0.5) == faults.ActiveFaults()
    assert faults.transitions(fs) == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_an_eph_fault_degrades_the_reported_accuracy_while_it_lasts() -> None:
    fs = [faults.parse("vehicle=2 at=20 for=30 eph=2.5"), faults.parse("vehicle=2 at=30 eph=1")]
    assert faults.combine(fs, 2, 19.0).eph_m is None
    assert faults.combine(fs, 2, 35.0).eph_m == 2.5  # the worse of two
    assert faults.combine(fs, 2, 60.0).eph_m == 1.0 and faults.combine(fs, 1, 35.0).eph_m is None
    rtk = (6, 0.018, 0.022)
    assert faults.accuracy(faults.combine(fs, 2, 10.0), *rtk) == rtk
    assert faults.accuracy(faults.combine(fs, 2, 25.0), *rtk) == (3, 2.5, 2.5 * faults.EPV_PER_EPH)


def test_under_an_eph_fault_the_estimate_wanders_as_much_as_it_reports_then_fades() -> None:
    rng = random.Random(5)
    degraded, plain = faults.ActiveFaults(eph_m=2.0), faults.ActiveFaults()
    zero = (0.0, 0.0, 0.0)
    assert faults.accuracy_error(zero, plain, 0.02, rng.gauss) == zero  # no fault: no draws
    err, samples = zero, []
    for _ in range(100_000):  # 2 000 s, 400 time constants
        err = faults.accuracy_error(err, degraded, 0.02, rng.gauss)
        samples.append(err)
    horizontal = math.sqrt(statistics.fmean(n * n + e * e for n, e, _ in samples))
    assert horizontal == pytest.approx(2.0, rel=0.15)  # eph: the horizontal error's σ
    down = math.sqrt(statistics.fmean(d * d for _, _, d in samples))
    assert down == pytest.approx(2.0 * faults.EPV_PER_EPH, rel=0.15)
    for _ in range(int(10 * faults.ACCURACY_ERROR_TAU_S / 0.02)):  # the fault over: it fades
        err = faults.accuracy_error(err, plain, 0.02, rng.gauss)
    assert err == zero


def test_default_spawn_grid_never_overlaps() -> None:
    pts = config.default_spawn(12)
    assert pts[:5] == [(-5.0, -5.0), (-5.0, -2.5), (-5.0, 0.0), (-5.0, 2.5), (-5.0, 5.0)]
    assert pts[10:] == [(-10.0, -1.25), (-10.0, 1.25)]
    assert config.default_spawn(3) == [(-5.0, -2.5), (-5.0, 0.0), (-5.0, 2.5)]
    assert len(set(pts)) == 12


def test_cli_and_toml(tmp_path) -> None:
    toml = tmp_path / "fleet.toml"
    toml.write_text(
        'count = 2\nspawn = [[0.0, 0.0], [0.0, 3.0]]\noffboard_loss = "land"\n'
        '[params]\nMIS_TAKEOFF_ALT = 4.0\n'
        '[[fault]]\nvehicle = 2\nat = 5\nfor = 1\nlink = "freeze"\n'
    )
    cfg = config.from_args(["--config", str(toml), "--base-port", "30000", "--gcs-port", "0",
                            "--fault", "vehicle=1 at=1 latency=100", "--home", "1,2,3"])
    assert cfg.count == 2 and cfg.base_port == 30000 and cfg.gcs_port == 0
    assert cfg.spawn_points() == [(0.0, 0.0), (0.0, 3.0)]
    assert cfg.offboard_loss == "land" and dict(cfg.params)["MIS_TAKEOFF_ALT"] == 4.0
    assert [f.effect for f in cfg.faults] == ["link", "latency"]
    assert cfg.home == (1.0, 2.0, 3.0)


@pytest.mark.parametrize("argv", [
    ["--count", "2", "--spawn", "0,0;0.5,0"],  # overlapping
    ["--count", "3", "--spawn", "0,0;5,0"],  # too few points
    ["--count", "2", "--fault", "vehicle=3 link=cut"],  # no such vehicle
    ["--base-port", "14540", "--gcs-port", "14541"],  # collides with vehicle 2
    ["--home", "100,0,0"],
])
def test_bad_config_is_refused(argv: list[str]) -> None:
    with pytest.raises(config.ConfigError):
        config.from_args(argv)


def test_every_config_problem_is_reported_one_line_each_naming_the_key() -> None:
    argv = ["--count", "2", "--spawn", "0,0;0.1,0", "--gcs-port", "70000", "--physics-hz", "5",
            "--gust", "-1", "--home", "1,2", "--param", "MIS_TAKEOFF_ALT", "--fault",
            "vehicle=3 link=cut", "--fault", "vehicle=1 link=melt"]
    with pytest.raises(config.ConfigError) as info:
        config.from_args(argv)
    err = info.value
    assert type(err) is config.ConfigError  # the SITL's own error: it never imports companion
    keys = ["--home", "--fault", "--param", "gcs_port", "physics_hz", "truth_hz", "spawn",
            "fault", "wind_m_s2"]
    assert sorted(k for k, _ in err.problems) == sorted(keys)
    lines = str(err).splitlines()
    assert len(lines) == len(keys)
    assert all(line.startswith(f"{k}: ") for line, (k, _) in zip(lines, err.problems, strict=True))
    assert any(line.startswith("spawn: ") and "closer than" in line for line in lines)


def test_toml_problems_are_all_reported(tmp_path) -> None:
    toml = tmp_path / "fleet.toml"
    toml.write_text('count = "3"\ncolour = "red"\nhome = [1.0]\nphysics_hz = 100\n')
    with pytest.raises(config.ConfigError) as info:
        config.from_toml(toml)
    assert sorted(k for k, _ in info.value.problems) == ["colour", "count", "home"]


def test_cli_prints_each_problem_and_exits_2(capsys) -> None:
    from swarm_sitl.__main__ import main

    assert main(["--count", "0", "--physics-hz", "5", "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "sitl: error: count: must be 1..250, got 0"
    assert [line.split(":")[2].strip() for line in err] == ["count", "physics_hz", "truth_hz"]
