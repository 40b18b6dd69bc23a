"""A flight log that fails mid-flight (disk full) never ends the flight: the real shell in
closed loop (:class:`FakeSwarm`) flies on, lands, says so once and exits 3."""

from __future__ import annotations

from companion.config.load import parse_config
from companion.flight.machine import State
from companion.logs.flight_log import FlightLogWriter, log_meta
from companion.shell.app import EXIT_LOG_INCOMPLETE
from companion.testing.fake_swarm import FakeSwarm
from companion.testing.full_disk import FullDisk, put_on

CFG = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                    "limits": {"join_speed_m_s": 2.0}})


def fly_and_land(s: FakeSwarm, break_log) -> None:
    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        break_log()
        await s.wait(10.0)
        assert s.all_in(State.FORMATION)  # still flying the formation, log or no log
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)


def warnings(lines: list[str]) -> list[str]:
    return [x for x in lines if x.startswith("flight log stopped")]


def test_a_sink_that_fails_mid_flight_lands_normally_and_exits_3():
    s = FakeSwarm(CFG, 1)
    d = s.drones[1]
    fly_and_land(s, lambda: setattr(d.log, "failed", "cannot write agent-001.csv: disk full"))
    assert s.exit_codes() == [EXIT_LOG_INCOMPLETE]
    assert d.state is State.DONE and not d.autopilot.armed and d.log.closed
    assert warnings(d.lines) == ["flight log stopped, flying on: cannot write "
                                 "agent-001.csv: disk full"]
    assert d.lines[-2].endswith("exit 3")  # "done in state done, exit 3", then the link line


def test_the_real_writer_on_a_disk_that_fills_up_mid_flight(tmp_path):
    s = FakeSwarm(CFG, 1)
    d = s.drones[1]
    writer = FlightLogWriter(tmp_path / "agent-001.csv", {**log_meta(CFG, "companion")})
    disk = put_on(writer, FullDisk())
    d.app.log = writer
    fly_and_land(s, lambda: setattr(disk, "full", True))
    assert s.exit_codes() == [3]
    assert len(warnings(d.lines)) == 1 and "No space left on device" in warnings(d.lines)[0]
    assert writer.rows > 0 and writer.failed is not None


def test_a_log_that_never_fails_exits_0():
    s = FakeSwarm(CFG, 1)
    fly_and_land(s, lambda: None)
    assert s.exit_codes() == [0] and not warnings(s.drones[1].lines)
